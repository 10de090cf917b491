"""The evaluate stage: read the queries, localize, store the run, write its files.

The Python face of ``geolocate evaluate`` (a notebook calls :func:`run_evaluation`). Like
every stage it decides what is already done: unless ``overwrite``, a run stored by this
clean code version with the same parameters (same queries, cells, options, label) is
reused instead of localizing again.
"""

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from geolocate import jsonio
from geolocate.catalogue import calibrations, cellsets, collections
from geolocate.errors import ConfigError, InvalidOption, RejectedItem
from geolocate.evaluate import plots, runs
from geolocate.evaluate.forecast_plots import write_forecast_plots
from geolocate.evaluate.runner import EvalOptions, Evaluation, evaluate
from geolocate.evaluate.truth import QueryCase, load_queries
from geolocate.hashing import sha256_hex
from geolocate.index import build as index_build
from geolocate.index import coarse
from geolocate.progress import Progress, note, silent
from geolocate.words import plural
from geolocate.workspace import Workspace, writes


@dataclass
class EvaluationJob:
    run_id: int
    evaluation: Evaluation
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    skipped: list[RejectedItem] = field(default_factory=list)
    reused: bool = False  # a stored run answered: nothing was localized

    def __repr__(self) -> str:  # the outcomes would print every query
        s = self.evaluation.summary
        at = ", ".join(f"@{k} {100 * v:.0f}%" for k, v in list(s.recall.items())[:3])
        error = "" if s.error_median_m is None else f", median error {s.error_median_m:.1f} m"
        return (
            f"<EvaluationJob run {self.run_id}: {plural(s.n_queries, 'query', 'queries')}, within "
            f"{s.within_m:g} m {at}{error}{', reused' if self.reused else ''}; {self.out_dir}>"
        )


@writes
def run_evaluation(
    ws: Workspace,
    queries: Path | list[QueryCase],
    options: EvalOptions,
    progress: Progress = silent,
    *,
    label: str | None = None,
    out_dir: Path | None = None,
    plot_dir: Path | None = None,
    with_plots: bool = False,
    extra_params: dict[str, Any] | None = None,
    source: str | None = None,
    skipped: list[RejectedItem] | None = None,
    overwrite: bool = False,
) -> EvaluationJob:
    """Evaluate, store the run, write ``queries.csv`` and ``summary.json`` (and plots).

    ``queries`` is a folder or CSV (read with :func:`load_queries`), or cases already read
    (then ``source`` names where from and ``skipped`` lists what could not be used). The
    PNGs go into ``plot_dir``, or with ``with_plots`` into the run's folder.
    """
    options.validate()
    skipped = list(skipped or [])
    if isinstance(queries, Path):
        cases, skipped = load_queries(queries)
        source = str(queries)
    else:
        cases, source = queries, source or "given"
    if not cases:
        raise InvalidOption(
            "queries", source, "holds no usable query (photos need EXIF GPS or a manifest row)"
        )
    with collections.in_use(ws.engine, ws.collection):  # no delete under the run
        return _run(ws, cases, source, skipped, options, progress, label, out_dir, plot_dir,
                    with_plots, extra_params, overwrite)  # fmt: skip


def _run(
    ws: Workspace,
    cases: list[QueryCase],
    source: str,
    skipped: list[RejectedItem],
    options: EvalOptions,
    progress: Progress,
    label: str | None,
    out_dir: Path | None,
    plot_dir: Path | None,
    with_plots: bool,
    extra_params: dict[str, Any] | None,
    overwrite: bool,
) -> EvaluationJob:
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        search = options.query.search
        set_id = (
            None if search.placement != "cells" else cellsets.get(conn, col, options.cell_set_id).id
        )
        calibration = calibrations.latest(conn, col.id) if options.query.calibrated else None
        # The indexes' backend and trees decide the answers (and, with no --checks, the
        # budget): a rebuild with others must not reuse a stored run.
        built = None if set_id is None else index_build.set_params(conn, set_id)
        # With a coarse index the query searches only the cells of its best images.
        _, coarse_cell = coarse.for_serving(conn, col)
    params = {
        "queries": source,
        "queries_sha256": _digest(source),
        "within_m": options.within_m,
        "ks": list(options.ks),
        "prior": options.prior_label,
        "seed": options.seed,
        "ablate": options.ablate,
        "cell_set_id": set_id,
        "index": None if built is None else built.as_dict(),
        "coarse_cell": coarse_cell,
        # The collection's upright setting when the options leave it to the collection: a
        # changed setting must not reuse a stored run.
        "match": {**asdict(options.query.match), "upright": _upright(options, col)},
        "pool": asdict(options.query.pool),
        # What the queries extracted (their own settings, else the collection's).
        "query_features": {
            "max_features": options.query.max_features or col.query_max_features,
            "max_side": options.query.max_side or col.query_max_side,
        },
        "rotated_retry": options.query.rotated_retry,
        "skipped": [str(s) for s in skipped],
        "calibration": None if calibration is None else calibration["version"],
        **(extra_params or {}),
    }
    if search.placement != "cells":  # the engine changes no answer: not part of the key
        params["search"] = search.answer_key()
    if not overwrite:
        with ws.engine.connect() as conn:
            stored = runs.find_reusable(conn, ws.collection, label, params)
        if stored is not None:
            note(progress, f"reusing run {stored.id} (same queries, cells, options and code)")
            evaluation = Evaluation(
                stored.outcomes, stored.summary, stored.summary.extra.get("ablation"), set_id
            )
            folder = Path(stored.out_dir) if stored.out_dir else _default_out(ws, stored.id)
            files = [folder / "queries.csv", folder / "summary.json"]
            plots_into = plot_dir or (folder if with_plots else None)
            files += _plots(evaluation, options, label, plots_into)
            return EvaluationJob(stored.id, evaluation, folder, files, skipped, reused=True)
    evaluation = evaluate(ws, cases, options, progress)
    if evaluation.ablation is not None:
        evaluation.summary.extra["ablation"] = evaluation.ablation
    with ws.engine.begin() as conn:
        run_id = runs.store(conn, col.id, label, params, evaluation.summary, evaluation.outcomes)
        folder = out_dir or _default_out(ws, run_id)
        files = [
            runs.write_csv(evaluation.outcomes, options.within_m, folder / "queries.csv"),
            _write_json(
                folder / "summary.json",
                {"run": run_id, "label": label, "params": params, **evaluation.summary.as_dict()},
            ),
        ]
        files += _plots(evaluation, options, label, plot_dir or (folder if with_plots else None))
        runs.set_out_dir(conn, run_id, folder)
    return EvaluationJob(run_id, evaluation, folder, files, skipped)


def _default_out(ws: Workspace, run_id: int) -> Path:
    return ws.data_dir / "evaluations" / f"run-{run_id}"


def _digest(source: str) -> str | None:
    """sha256 of a query CSV (its contents decide the run), None for folders and lists."""
    path = Path(source)
    if path.is_dir():
        path = path / "manifest.csv"
    return sha256_hex(path) if path.is_file() else None


def _plots(
    evaluation: Evaluation, options: EvalOptions, label: str | None, plot_dir: Path | None
) -> list[Path]:
    if plot_dir is None:
        return []
    written = plots.write_plots(
        {label or plots.prior_legend(options.prior_label): evaluation.outcomes},
        options.within_m,
        max(options.ks),
        plot_dir,
    )
    return written + write_forecast_plots(evaluation.summary.extra, options.within_m, plot_dir)


def _write_json(path: Path, data: dict[str, Any]) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(jsonio.dumps(data, indent=1) + "\n")
    except OSError as exc:
        raise ConfigError(f"cannot write {path} ({exc.strerror}): choose another folder") from None
    return path


def _upright(options: EvalOptions, col: collections.Collection) -> bool:
    """Whether the run's queries treat the photos as upright (options, else collection)."""
    given = options.query.match.upright
    return col.upright if given is None else given
