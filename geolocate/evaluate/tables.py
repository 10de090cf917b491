"""Summaries as rows of (measure, value) text, shared by the CLI, the demo and the report.

Every share is shown with its 95% Wilson interval, as ``32.0% [20.8, 45.8]``.
"""

from typing import TYPE_CHECKING

from geolocate.evaluate import forecast
from geolocate.evaluate.intervals import Interval, share_interval
from geolocate.evaluate.metrics import Summary

if TYPE_CHECKING:
    from geolocate.evaluate.schemes import SchemesReport

INTERVAL_NOTE = "[low, high]: 95% Wilson interval of the share over its queries"


def pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def pct_ci(value: float | None, interval: Interval | None) -> str:
    """``32.0% [20.8, 45.8]``; the bare share when there is no interval."""
    if value is None or interval is None:
        return pct(value)
    return f"{pct(value)} [{100 * interval.low:.1f}, {100 * interval.high:.1f}]"


def _num(value: float | None, unit: str, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}{unit}"


def side_by_side(summaries: list[Summary]) -> list[tuple[str, list[str]]]:
    """(measure, one value per summary) for runs shown in columns; '-' where one lacks it."""
    per_run = [dict(summary_rows(s)) for s in summaries]
    measures = dict.fromkeys(m for one in per_run for m in one)
    return [(m, [one.get(m, "-") for one in per_run]) for m in measures]


def recall_label(within_m: float, k: int) -> str:
    return f"within {within_m:g} m @{k}"


def precision_label(k: int) -> str:
    return f"precision@{k}"


def answered_label(min_confidence: float) -> str:
    return f"answered (confidence >= {min_confidence:g})"


def answered_precision_label(within_m: float) -> str:
    return f"answers within {within_m:g} m"


ERROR_MEDIAN = "error median"
ERROR_P90 = "error 90th percentile"


def summary_rows(s: Summary) -> list[tuple[str, str]]:
    rows = [("queries", f"{s.n_queries}" + (f" ({s.n_failed} failed)" if s.n_failed else ""))]
    rows += [
        (recall_label(s.within_m, k), pct_ci(v, s.recall_interval(k))) for k, v in s.recall.items()
    ]
    if s.precision:
        rows.append(("queries with known matches", str(s.n_with_matches)))
        rows += [
            (precision_label(k), pct_ci(v, s.precision_interval(k))) for k, v in s.precision.items()
        ]
    rows += [
        ("queries with an estimate", str(s.n_estimated)),
        (ERROR_MEDIAN, _num(s.error_median_m, " m")),
        (ERROR_P90, _num(s.error_p90_m, " m")),
        (answered_label(s.min_confidence), pct_ci(s.answered, s.answered_interval())),
        (
            answered_precision_label(s.within_m),
            pct_ci(s.answered_precision, s.answered_precision_interval()),
        ),
        *forecast.rows(s.extra, s.n_queries),
        ("latency p50", _num(s.latency_p50_s, " s", 2)),
        ("latency p95", _num(s.latency_p95_s, " s", 2)),
        ("throughput", _num(s.throughput_qps, " queries/s", 2)),
    ]
    return rows


def ablation_rows(
    ablation: dict[str, dict[str, dict[str, float] | None]],
    ks: list[int],
    summary: Summary | None = None,
) -> list[list[str]]:
    """One row per stage: recall@k for each k, then precision@1 where known.

    With the run's ``summary`` (its query counts) each share carries its interval.
    """
    n_all = summary.n_queries if summary else 0
    n_known = summary.n_with_matches if summary else 0
    out = []
    for stage, values in ablation.items():
        recall = values.get("recall") or {}
        precision = values.get("precision") or {}
        row = [stage]
        for k in ks:
            v = recall.get(str(k))
            row.append(pct_ci(v, None if v is None else share_interval(v, n_all)))
        if precision:
            v = precision.get(str(ks[0]))
            row.append(pct_ci(v, None if v is None else share_interval(v, n_known)))
        else:
            row.append("-")
        out.append(row)
    return out


def comparison_rows(report: "SchemesReport") -> list[tuple[str, list[str]]]:
    """(measure, one value per scheme): the cell sets, then the summary rows."""
    runs = report.runs
    st = [r.set.stats for r in runs]
    rows: list[tuple[str, list[str]]] = [
        ("run", [str(r.job.run_id) for r in runs]),
        ("cell set", [s.get("set_label") or f"{s['cell_set_id']} ({s['purpose']})" for s in st]),
        ("cells", [f"{s['n_cells']:,}" for s in st]),
        (
            "radius range",
            [
                "-"
                if s["min_radius_m"] is None  # a partition set has no geography
                else f"{s['min_radius_m']:,.0f} m"
                if round(s["min_radius_m"]) == round(s["max_radius_m"])
                else f"{s['min_radius_m']:,.0f} .. {s['max_radius_m']:,.0f} m"
                for s in st
            ],
        ),
        ("total indexed features", [f"{s['indexed_features']:,}" for s in st]),
        ("index bytes", [_bytes(s["index_bytes"]) for s in st]),
        (
            "features per image (overlap)",
            [
                "-" if s["features_per_image"] is None else f"{s['features_per_image']:.2f}"
                for s in st
            ],
        ),
    ]
    return rows + side_by_side([r.job.evaluation.summary for r in runs])


def _bytes(n: int) -> str:
    return f"{n / 2**20:,.1f} MiB" if n >= 2**20 else f"{n / 2**10:,.1f} KiB"
