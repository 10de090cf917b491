"""Tables and plots of bench/schemes.py: markdown for the README, JSON, PNGs.

Kept apart from the steps so each file reads on its own; nothing here evaluates anything,
it only reads the stored runs and cell sets.
"""

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.cells.plots import write_size_histograms
from geolocate.evaluate import paired, plots, runs
from geolocate.evaluate.baselines import set_stats
from geolocate.evaluate.fixed_match import load_positions
from geolocate.evaluate.intervals import paired_bootstrap
from geolocate.evaluate.tables import INTERVAL_NOTE, summary_rows

MAX_K = 50


class Spec(Protocol):
    name: str
    scheme: str
    set_id: int
    prior_m: float | None


class Timed(Protocol):
    seconds: dict[str, float]
    reused: dict[str, bool]


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _bytes(n: int) -> str:
    return f"{n / 2**20:,.1f} MiB"


def set_table(engine: Engine, collection: str, specs: Sequence[Spec]) -> tuple[str, dict[str, Any]]:
    seen: dict[str, Spec] = {}
    for s in specs:
        seen.setdefault(s.name, s)
    with engine.connect() as conn:
        col = collections.require(conn, collection)
        n_features = load_positions(conn, col.id).n_features
        stats = {name: set_stats(conn, s.set_id, n_features) for name, s in seen.items()}
    rows = []
    for name, st in stats.items():
        lo, hi = st["min_radius_m"], st["max_radius_m"]
        radius = f"{lo:,.0f} m" if round(lo) == round(hi) else f"{lo:,.0f} .. {hi:,.0f} m"
        rows.append(
            [
                name,
                f"{st['cell_set_id']}",
                f"{st['n_cells']:,}",
                radius,
                f"{st['indexed_features']:,}",
                _bytes(st["index_bytes"]),
                f"{st['features_per_image']:.2f}",
            ]
        )
    header = ["cells", "set", "count", "radius", "indexed features", "index", "features/image"]
    return md_table(header, rows), stats


def recall_difference_plot(
    sides: list[paired.Side], within_m: float, path: Path, title: str
) -> Path:
    """Paired difference in recall within X m @k of each run against the first, with bands."""
    plt = plots._pyplot()
    ks = np.arange(1, MAX_K + 1)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    base = sides[0]
    for other in sides[1:]:
        ib, io = paired.pair_indices(base.outcomes, other.outcomes)
        if not len(ib):
            continue
        first_b = _first_ranks(base, within_m)[ib]
        first_o = _first_ranks(other, within_m)[io]
        est, low, high = [], [], []
        for k in ks:
            d = paired_bootstrap(first_o <= k, first_b <= k)
            est.append(100 * d.estimate)
            low.append(100 * d.low)
            high.append(100 * d.high)
        (line,) = ax.plot(ks, est, marker="o", markersize=3, label=f"{other.name} - {base.name}")
        ax.fill_between(ks, low, high, color=line.get_color(), alpha=0.18, linewidth=0)
    ax.axhline(0, color="black", linewidth=0.8)
    plots.k_axis(ax, MAX_K)
    ax.set_xlabel("top k images considered")
    ax.set_ylabel(f"difference in % within {within_m:g} m (points)")
    ax.grid(alpha=0.3)
    ax.legend(title="shaded: 95% paired interval", fontsize="small", title_fontsize="small")
    ax.set_title(title)
    return plots._save(plt, fig, path)


def _first_ranks(side: paired.Side, within_m: float) -> np.ndarray:
    """Per query, the rank of its first result within ``within_m`` (inf: none)."""
    return np.array([o.first_within(within_m) or np.inf for o in side.outcomes], dtype=float)


def write_outputs(
    engine: Engine,
    out: Path,
    specs: Sequence[Spec],
    labels: list[str],
    run_ids: dict[str, int],
    conditions: dict[str, Any],
) -> tuple[str, dict[str, Any], list[Path]]:
    """The markdown, the JSON document and the plots written."""
    with engine.connect() as conn:
        loaded = {label: runs.load(conn, run_ids[label]) for label in labels}
    sets_md, set_stats = set_table(engine, conditions["collection"], specs)
    parts = [f"Cell sets (collection `{conditions['collection']}`):", "", sets_md]
    doc: dict[str, Any] = {"conditions": conditions, "sets": set_stats, "runs": {}}
    files: list[Path] = []
    for prior in dict.fromkeys(s.prior_m for s in specs):
        group = [(s, lab) for s, lab in zip(specs, labels, strict=True) if s.prior_m == prior]
        slug = "no-prior" if prior is None else f"prior-{prior:g}m"
        heading = "no prior" if prior is None else f"a simulated GPS prior of {prior:g} m"
        sides = [paired.Side(s.name, loaded[lab].outcomes, loaded[lab].summary) for s, lab in group]
        comparisons = paired.compare_all(sides)
        rows = [dict(summary_rows(side.summary)) for side in sides]
        measures = list(dict.fromkeys(m for r in rows for m in r))
        parts += [
            "",
            f"Measures with {heading} (runs {', '.join(str(loaded[lab].id) for _, lab in group)};"
            f" {INTERVAL_NOTE}):",
            "",
            md_table(
                ["measure", *[s.name for s in sides]],
                [[m, *[r.get(m, "-") for r in rows]] for m in measures],
            ),
        ]
        titles, cells, notes = paired.difference_columns(comparisons)
        parts += [
            "",
            f"Paired differences against {sides[0].name}, {heading}:",
            "",
            md_table(
                ["measure", *[t.replace(" [95% paired interval]", "") for t in titles]],
                [[m, *cells[m]] for m in measures if m in cells],
            ),
            "",
            *[f"- {n}" for n in notes],
        ]
        for (s, lab), comparison in zip(group, [None, *comparisons], strict=True):
            doc["runs"][lab] = {
                "run": loaded[lab].id,
                "name": s.name,
                "scheme": s.scheme,
                "cell_set_id": s.set_id,
                "prior_m": prior,
                "summary": loaded[lab].summary.as_dict(),
                "difference": comparison.as_dict() if comparison else None,
            }
        outcomes = {side.name: side.outcomes for side in sides}
        within = sides[0].summary.within_m
        files += plots.write_plots(outcomes, within, MAX_K, out / slug)
        files.append(
            recall_difference_plot(
                sides, within, out / slug / "recall_difference.png", f"paired difference, {heading}"
            )
        )
    histogram_sets = {s.name: s.set_id for s in specs if s.prior_m is None and s.scheme != "single"}
    files.append(
        write_size_histograms(
            engine, histogram_sets, out / "cell_sizes.png", "images per cell (the paper's Fig. 4)"
        )
    )
    return "\n".join(parts) + "\n", doc, files


def write_results(
    out: Path,
    markdown: str,
    doc: dict[str, Any],
    steps: Timed,
    say: Callable[[str], None],
) -> Path:
    conditions = doc["conditions"]
    head = [
        "Conditions: "
        + ", ".join(
            f"{k} {v}"
            for k, v in conditions.items()
            if k in ("images", "ingested", "queries", "seed", "density_contrast", "n_max",
                     "prior_m", "workers", "cores", "code_version")
        )
        + f"; load average before {conditions['load_before']}.",
        "",
    ]  # fmt: skip
    step_rows = [
        [step, f"{sec:,.1f}", "reused" if steps.reused[step] else ""]
        for step, sec in steps.seconds.items()
    ]
    total = sum(steps.seconds.values())
    tail = ["", f"Wall time per step (total {total / 60:.1f} min):", "",
            md_table(["step", "seconds", ""], step_rows)]  # fmt: skip
    text = "\n".join(head) + markdown + "\n".join(tail) + "\n"
    doc["steps"] = {"seconds": steps.seconds, "reused": steps.reused, "total": total}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    say(f"wrote {out / 'results.md'} and results.json")
    print(text)
    return out / "results.md"
