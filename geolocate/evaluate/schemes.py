"""Baselines in one command: dynamic cells vs fixed-radius cells vs one index over everything.

``geolocate evaluate --schemes dynamic,fixed,single`` localizes the same queries against
three cell sets of one collection and stores one run per scheme:

- ``dynamic``: the collection's current (serving) set, the paper's splitter;
- ``fixed``: a *baseline* set of one radius on a square grid, at the dynamic set's index
  memory (total indexed features; how the radius and spacing are chosen:
  :mod:`.fixed_match`);
- ``single``: one cell over the whole collection (a dynamic build with n_max = number of
  images keeps just the root circle). It stores each feature once, so it uses *less*
  memory than the overlapping schemes; it is built with the same index parameters (trees)
  and the memory it actually uses is reported rather than padded with extra trees — a
  kd-tree costs a few bytes per feature beside the 128 of the descriptor, so trees cannot
  make up the difference honestly.

Baseline sets have ``purpose = 'baseline'``: they never become the current set, so
queries, ``cells update`` and ``cell_stats`` keep using the dynamic set. They are reused
when built before for the same images (:mod:`.baselines`).
"""

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from geolocate.errors import InvalidOption
from geolocate.evaluate import partition_schemes, plots
from geolocate.evaluate.baselines import SchemeSet, prepare_sets
from geolocate.evaluate.job import EvaluationJob, run_evaluation
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.truth import QueryCase, load_queries
from geolocate.progress import Progress, silent
from geolocate.workspace import Workspace

SCHEMES = ("dynamic", "fixed", "single")
ALL_SCHEMES = "dynamic, fixed, single, ikdt:M, dkdt:M"


def check_schemes(schemes: list[str]) -> None:
    """InvalidOption unless each is a cell scheme or a partition scheme (ikdt:M, dkdt:M)."""
    unknown = [s for s in schemes if s not in SCHEMES and partition_schemes.parse(s) is None]
    if not schemes or unknown or len(set(schemes)) < len(schemes):
        raise InvalidOption("schemes", ",".join(schemes), f"must be some of {ALL_SCHEMES}")


@dataclass
class SchemeRun:
    scheme: str
    label: str
    set: SchemeSet
    job: EvaluationJob


@dataclass
class SchemesReport:
    collection: str
    runs: list[SchemeRun]
    notes: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)


def evaluate_schemes(
    ws: Workspace,
    queries: Path | list[QueryCase],
    options: EvalOptions,
    schemes: list[str],
    progress: Progress = silent,
    *,
    label: str | None = None,
    out_dir: Path | None = None,
    plot_dir: Path | None = None,
    overwrite: bool = False,
) -> SchemesReport:
    """Prepare each scheme's cell set, then evaluate the same queries on each (one run each).

    Cell sets and indexes are built ``options.workers`` at a time.
    """
    check_schemes(schemes)
    cell_schemes = [s for s in schemes if s in SCHEMES]
    notes: list[str] = []
    cells: dict[str, SchemeSet] = {}
    if cell_schemes:
        found, notes = prepare_sets(ws, cell_schemes, workers=options.workers, progress=progress)
        cells = {item.scheme: item for item in found}
    chosen = [
        cells[s] if s in cells else partition_schemes.prepare(ws, s, options, progress)
        for s in schemes
    ]
    extra: dict[str, Any] = {}
    if isinstance(queries, Path):
        cases, skipped = load_queries(queries)
        extra = {"queries": str(queries), "skipped": [str(s) for s in skipped]}
    else:
        cases = queries
    report = SchemesReport(ws.collection, [], notes)
    for item in chosen:
        run_label = f"{label}-{item.scheme}" if label else item.scheme
        job = run_evaluation(
            ws,
            cases,
            replace(options, cell_set_id=item.set_id)
            if item.scheme in SCHEMES
            else partition_schemes.options_for(item.scheme, options),
            progress,
            label=run_label,
            out_dir=out_dir / item.scheme if out_dir is not None else None,
            extra_params={
                **extra,
                "scheme": item.scheme,
                "schemes": schemes,
                **{k: item.stats[k] for k in SET_STATS_RECORDED},
            },
            overwrite=overwrite,
        )
        report.runs.append(SchemeRun(item.scheme, run_label, item, job))
    if plot_dir is not None:
        report.plots = plots.write_plots(
            {r.scheme: r.job.evaluation.outcomes for r in report.runs},
            options.within_m,
            max(options.ks),
            plot_dir,
        )
    return report


SET_STATS_RECORDED = (
    "n_cells",
    "min_radius_m",
    "max_radius_m",
    "total_features",
    "indexed_features",
    "index_bytes",
    "features_per_image",
    "set_params",
)
"""What a scheme's run records of its cell set, in its params."""


def runs_json(report: SchemesReport) -> list[dict[str, Any]]:
    return [
        {
            "run": r.job.run_id,
            "scheme": r.scheme,
            "label": r.label,
            "cell_set_id": r.set.set_id,
            "reused_set": r.set.reused,
            "out_dir": str(r.job.out_dir),
            "set": r.set.stats,
            **r.job.evaluation.summary.as_dict(),
        }
        for r in report.runs
    ]
