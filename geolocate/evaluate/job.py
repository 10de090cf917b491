"""One evaluation from end to end: read the queries, localize, store the run, write files.

The Python face of ``geolocate evaluate`` (a notebook calls :func:`run_evaluation`).
"""

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine

from geolocate.errors import ConfigError, RejectedItem
from geolocate.evaluate import plots, runs
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.runner import EvalOptions, Evaluation, evaluate
from geolocate.evaluate.truth import QueryCase, load_queries
from geolocate.ingest import catalogue


@dataclass
class EvaluationJob:
    run_id: int
    evaluation: Evaluation
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    skipped: list[RejectedItem] = field(default_factory=list)


def parse_prior(text: str) -> float | None:
    """``none`` -> None; ``truth:RADIUS_M`` -> the radius."""
    if text == "none":
        return None
    kind, _, radius = text.partition(":")
    try:
        value = float(radius)
    except ValueError:
        value = -1.0
    if kind != "truth" or not value > 0:
        raise ConfigError(
            f"--prior {text!r}: expected none or truth:RADIUS_M (e.g. truth:200, a simulated "
            "GPS fix displaced up to 200 m from the true position)"
        )
    return value


def parse_ks(text: str) -> tuple[int, ...]:
    try:
        ks = tuple(sorted({int(k) for k in text.split(",") if k.strip()}))
    except ValueError:
        ks = ()
    if not ks or ks[0] < 1:
        raise ConfigError(f"--k {text!r}: expected positive integers like 1,5,10,20,50")
    return ks


def run_evaluation(
    engine: Engine,
    data_dir: Path,
    collection: str,
    queries: Path | list[QueryCase],
    options: EvalOptions,
    *,
    label: str | None = None,
    out_dir: Path | None = None,
    plot_dir: Path | None = None,
    extra_params: dict[str, Any] | None = None,
    advance: Callable[[Outcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
    source: str | None = None,
    skipped: list[RejectedItem] | None = None,
) -> EvaluationJob:
    """Evaluate, store the run, write ``queries.csv`` and ``summary.json`` (and plots).

    ``queries`` is a folder or CSV (read with :func:`load_queries`), or cases already read
    (then ``source`` names where from and ``skipped`` lists what could not be used).
    """
    skipped = list(skipped or [])
    if isinstance(queries, Path):
        cases, skipped = load_queries(queries)
        source = str(queries)
    else:
        cases, source = queries, source or "given"
    if not cases:
        raise ConfigError(
            f"--queries {source}: no usable query (photos need EXIF GPS or a manifest row)"
        )
    evaluation = evaluate(engine, data_dir, collection, cases, options, advance, on_start)
    params = {
        "queries": source,
        "within_m": options.within_m,
        "ks": list(options.ks),
        "prior": options.prior_label,
        "seed": options.seed,
        "ablate": options.ablate,
        "cell_set_id": evaluation.cell_set_id,
        "match": asdict(options.query.match),
        "pool": asdict(options.query.pool),
        "skipped": [str(s) for s in skipped],
        **(extra_params or {}),
    }
    if evaluation.ablation is not None:
        evaluation.summary.extra["ablation"] = evaluation.ablation
    with engine.begin() as conn:
        col = catalogue.require_collection(conn, collection)
        run_id = runs.store(
            conn, col.id, label, params, evaluation.summary, evaluation.outcomes, None
        )
        folder = out_dir or data_dir / "evaluations" / f"run-{run_id}"
        files = [
            runs.write_csv(evaluation.outcomes, options.within_m, folder / "queries.csv"),
            _write_json(
                folder / "summary.json",
                {"run": run_id, "label": label, "params": params, **evaluation.summary.as_dict()},
            ),
        ]
        if plot_dir is not None:
            files += plots.write_plots(
                {label or plots.prior_legend(options.prior_label): evaluation.outcomes},
                options.within_m,
                max(options.ks),
                plot_dir,
            )
        runs.set_out_dir(conn, run_id, folder)
    return EvaluationJob(run_id, evaluation, folder, files, skipped)


def _write_json(path: Path, data: dict[str, Any]) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1) + "\n")
    except OSError as exc:
        raise ConfigError(f"cannot write {path} ({exc.strerror}): choose another --out") from None
    return path
