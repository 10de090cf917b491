"""Evaluation runs: stored whole in the catalogue (one transaction: parameters, the code
version, the summary, one row per query; :mod:`geolocate.catalogue.runs`) and on disk (the
per-query CSV and ``summary.json`` in the run's folder)."""

import csv
import json
import subprocess
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import geolocate
from geolocate.catalogue import runs as catalogue_runs
from geolocate.catalogue.sql import DB
from geolocate.evaluate.ablation import STAGES
from geolocate.evaluate.metrics import Outcome, Summary

CSV_COLUMNS = (
    "query",
    "truth_lat",
    "truth_lon",
    "prior",
    "est_lat",
    "est_lon",
    "error_m",
    "confidence",
    "known",
    "seconds",
    "n_cells",
    "first_within_rank",
    "first_match_rank",
    "matches_known",
    "top_paths",
    "top_scores",
    "top_distances_m",
    "top_is_match",
    "error",
)


@dataclass
class StoredRun:
    id: int
    collection: str
    label: str | None
    params: dict[str, Any]
    code_version: str
    summary: Summary
    n_queries: int
    out_dir: str | None
    created_at: datetime
    outcomes: list[Outcome]


def code_version() -> str:
    """The package version, and the git commit when run from a checkout (``+dirty`` if edited)."""
    version = geolocate.__version__
    root = Path(geolocate.__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return version
    return f"{version}+g{commit}{'.dirty' if dirty else ''}" if commit else version


def store(
    conn: DB,
    collection_id: int,
    label: str | None,
    params: dict[str, Any],
    summary: Summary,
    outcomes: list[Outcome],
) -> int:
    """Insert the run and its queries (in the caller's transaction); the run's id."""
    return catalogue_runs.store(
        conn,
        collection_id,
        label,
        params,
        code_version(),
        summary.as_dict(),
        [o.as_dict() for o in outcomes],
    )


def set_out_dir(conn: DB, run_id: int, out_dir: Path) -> None:
    catalogue_runs.set_out_dir(conn, run_id, out_dir)


def list_runs(conn: DB, collection: str | None = None) -> list[StoredRun]:
    """Every stored run (newest last), without their per-query rows."""
    return [_stored(r) for r in catalogue_runs.list_runs(conn, collection)]


def load(conn: DB, run_id: int) -> StoredRun:
    return _stored(catalogue_runs.load(conn, run_id))


def find_reusable(
    conn: DB, collection: str, label: str | None, params: dict[str, Any]
) -> StoredRun | None:
    """The newest stored run of ``collection`` with this label and these parameters, made by
    this clean code version; never from edited code (a ``.dirty`` version), whose numbers
    may be out of date."""
    version = code_version()
    if version.endswith(".dirty"):
        return None
    wanted = json.loads(json.dumps(params))  # as jsonb gives it back: tuples become lists
    for run in reversed(catalogue_runs.list_runs(conn, collection)):
        if run.label == label and run.code_version == version and run.params == wanted:
            return load(conn, run.id)
    return None


def _stored(row: catalogue_runs.RunRow) -> StoredRun:
    summary = Summary.from_dict(row.summary)
    if "ablation" in summary.extra:  # jsonb keeps keys in its own order, not the stages'
        stored = summary.extra["ablation"]
        summary.extra["ablation"] = {s: stored[s] for s in STAGES if s in stored}
    return StoredRun(
        id=row.id,
        collection=row.collection,
        label=row.label,
        params=row.params,
        code_version=row.code_version,
        summary=summary,
        n_queries=row.n_queries,
        out_dir=row.out_dir,
        created_at=row.created_at,
        outcomes=[Outcome.from_dict(q) for q in row.queries],
    )


def write_csv(outcomes: list[Outcome], within_m: float, path: Path) -> Path:
    """One row per query; the top results as ``;``-separated columns, best first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for o in outcomes:
            writer.writerow(
                [
                    o.photo,
                    o.truth_lat,
                    o.truth_lon,
                    o.prior or "",
                    "" if o.est_lat is None else o.est_lat,
                    "" if o.est_lon is None else o.est_lon,
                    "" if o.error_m is None else o.error_m,
                    o.confidence,
                    int(o.known),
                    o.seconds,
                    o.n_cells,
                    o.first_within(within_m) or "",
                    o.first_match() or "",
                    int(o.matches_known),
                    ";".join(h.path for h in o.results),
                    ";".join(str(h.score) for h in o.results),
                    ";".join(f"{h.distance_m:.2f}" for h in o.results),
                    ";".join("" if h.is_match is None else str(int(h.is_match)) for h in o.results),
                    o.error or "",
                ]
            )
    return path
