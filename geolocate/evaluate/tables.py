"""Summaries as rows of (measure, value) text, shared by the CLI, the demo and the report."""

from geolocate.evaluate.metrics import Summary


def pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _num(value: float | None, unit: str, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}{unit}"


def summary_rows(s: Summary) -> list[tuple[str, str]]:
    rows = [("queries", f"{s.n_queries}" + (f" ({s.n_failed} failed)" if s.n_failed else ""))]
    rows += [(f"within {s.within_m:g} m @{k}", pct(v)) for k, v in s.recall.items()]
    if s.precision:
        rows.append(("queries with known matches", str(s.n_with_matches)))
        rows += [(f"precision@{k}", pct(v)) for k, v in s.precision.items()]
    rows += [
        ("queries with an estimate", str(s.n_estimated)),
        ("error median", _num(s.error_median_m, " m")),
        ("error 90th percentile", _num(s.error_p90_m, " m")),
        (f"answered (confidence >= {s.min_confidence:g})", pct(s.answered)),
        (f"answers within {s.within_m:g} m", pct(s.answered_precision)),
        ("latency p50", _num(s.latency_p50_s, " s", 2)),
        ("latency p95", _num(s.latency_p95_s, " s", 2)),
        ("throughput", _num(s.throughput_qps, " queries/s", 2)),
    ]
    return rows


def ablation_rows(
    ablation: dict[str, dict[str, dict[str, float] | None]], ks: list[int]
) -> list[list[str]]:
    """One row per stage: recall@k for each k, then precision@1 where known."""
    out = []
    for stage, values in ablation.items():
        recall = values.get("recall") or {}
        precision = values.get("precision") or {}
        row = [stage] + [pct(recall.get(str(k))) for k in ks]
        row.append(pct(precision.get(str(ks[0]))) if precision else "-")
        out.append(row)
    return out
