"""Evaluation runs in the catalogue (``evaluation_runs``, ``evaluation_queries``) and on disk.

A run is stored whole in one transaction: its parameters, the code version, the summary
and one row per query. The per-query CSV and ``summary.json`` go to the run's folder.
"""

import csv
import json
import subprocess
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, text

import geolocate
from geolocate.errors import ConfigError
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
    conn: Connection,
    collection_id: int,
    label: str | None,
    params: dict[str, Any],
    summary: Summary,
    outcomes: list[Outcome],
    out_dir: Path | None,
) -> int:
    """Insert the run and its queries (in the caller's transaction); the run's id."""
    run_id = int(
        conn.execute(
            text(
                "INSERT INTO evaluation_runs (collection_id, label, params, code_version, "
                "summary, n_queries, out_dir) VALUES (:c, :label, CAST(:params AS jsonb), :v, "
                "CAST(:summary AS jsonb), :n, :out) RETURNING id"
            ),
            {
                "c": collection_id,
                "label": label,
                "params": json.dumps(params),
                "v": code_version(),
                "summary": json.dumps(summary.as_dict()),
                "n": len(outcomes),
                "out": str(out_dir) if out_dir else None,
            },
        ).scalar_one()
    )
    if outcomes:
        conn.execute(
            text(
                "INSERT INTO evaluation_queries (run_id, ordinal, photo, truth_lat, truth_lon, "
                "prior, est_lat, est_lon, error_m, confidence, known, seconds, n_cells, "
                "results, top_match, matches_known, error) VALUES (:run, :ordinal, :photo, "
                ":truth_lat, :truth_lon, :prior, :est_lat, :est_lon, :error_m, :confidence, "
                ":known, :seconds, :n_cells, CAST(:results AS jsonb), "
                "CAST(:top_match AS jsonb), :matches_known, :error)"
            ),
            [
                {
                    **{k: v for k, v in o.as_dict().items() if k not in ("results", "top_match")},
                    "run": run_id,
                    "ordinal": i,
                    "results": json.dumps(o.as_dict()["results"]),
                    "top_match": json.dumps(o.top_match) if o.top_match is not None else None,
                }
                for i, o in enumerate(outcomes)
            ],
        )
    return run_id


def set_out_dir(conn: Connection, run_id: int, out_dir: Path) -> None:
    conn.execute(
        text("UPDATE evaluation_runs SET out_dir = :o WHERE id = :r"),
        {"o": str(out_dir), "r": run_id},
    )


def list_runs(conn: Connection, collection: str | None = None) -> list[StoredRun]:
    """Every stored run (newest last), without their per-query rows."""
    return _runs(conn, collection=collection, with_queries=False)


def load(conn: Connection, run_id: int) -> StoredRun:
    found = _runs(conn, run_id=run_id, with_queries=True)
    if not found:
        raise ConfigError(
            f"no evaluation run {run_id}: `geolocate evaluate --list` shows the stored runs"
        )
    return found[0]


def _runs(
    conn: Connection,
    *,
    run_id: int | None = None,
    collection: str | None = None,
    with_queries: bool,
) -> list[StoredRun]:
    rows = conn.execute(
        text(
            "SELECT r.id, c.name, r.label, r.params, r.code_version, r.summary, r.n_queries, "
            "r.out_dir, r.created_at FROM evaluation_runs r "
            "JOIN collections c ON c.id = r.collection_id "
            "WHERE (CAST(:r AS int) IS NULL OR r.id = :r) "
            "AND (CAST(:name AS text) IS NULL OR c.name = :name) ORDER BY r.id"
        ),
        {"r": run_id, "name": collection},
    ).all()
    runs = []
    for row in rows:
        outcomes: list[Outcome] = []
        if with_queries:
            queries = conn.execute(
                text(
                    "SELECT photo, truth_lat, truth_lon, prior, results, est_lat, est_lon, "
                    "error_m, confidence, known, seconds, n_cells, matches_known, error, "
                    "top_match FROM evaluation_queries WHERE run_id = :r ORDER BY ordinal"
                ),
                {"r": row.id},
            ).mappings()
            outcomes = [Outcome.from_dict(dict(q)) for q in queries]
        summary = Summary.from_dict(dict(row.summary))
        if "ablation" in summary.extra:  # jsonb keeps keys in its own order, not the stages'
            stored = summary.extra["ablation"]
            summary.extra["ablation"] = {s: stored[s] for s in STAGES if s in stored}
        runs.append(
            StoredRun(
                id=int(row.id),
                collection=row.name,
                label=row.label,
                params=dict(row.params),
                code_version=row.code_version,
                summary=summary,
                n_queries=int(row.n_queries),
                out_dir=row.out_dir,
                created_at=row.created_at,
                outcomes=outcomes,
            )
        )
    return runs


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
