"""Evaluation runs (``evaluation_runs``) and their queries (``evaluation_queries``).

Rows go in and come out as plain dicts: what a summary or a query outcome *means* is the
evaluation's business (:mod:`geolocate.evaluate.runs`), storing them is the catalogue's.
"""

import json
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from geolocate.catalogue.sql import DB, driver, rows, scalar
from geolocate.errors import ConfigError

QUERY_COLUMNS = (
    "photo",
    "truth_lat",
    "truth_lon",
    "prior",
    "results",
    "est_lat",
    "est_lon",
    "error_m",
    "confidence",
    "known",
    "seconds",
    "n_cells",
    "matches_known",
    "error",
    "top_match",
)
_JSON_COLUMNS = ("results", "top_match")


@dataclass
class RunRow:
    id: int
    collection: str
    label: str | None
    params: dict[str, Any]
    code_version: str
    summary: dict[str, Any]
    n_queries: int
    out_dir: str | None
    created_at: datetime
    queries: list[dict[str, Any]]  # empty unless loaded with them


def store(
    conn: DB,
    collection_id: int,
    label: str | None,
    params: dict[str, Any],
    code_version: str,
    summary: dict[str, Any],
    queries: list[dict[str, Any]],
) -> int:
    """Insert a run and its queries (in the caller's transaction); the run's id."""
    run_id = int(
        scalar(
            conn,
            "INSERT INTO evaluation_runs (collection_id, label, params, code_version, summary, "
            "n_queries) VALUES (%(c)s, %(label)s, %(params)s::jsonb, %(v)s, %(summary)s::jsonb, "
            "%(n)s) RETURNING id",
            {
                "c": collection_id,
                "label": label,
                "params": json.dumps(params),
                "v": code_version,
                "summary": json.dumps(summary),
                "n": len(queries),
            },
        )
    )
    if queries:
        names = ", ".join(QUERY_COLUMNS)
        values = ", ".join(
            f"%({c})s::jsonb" if c in _JSON_COLUMNS else f"%({c})s" for c in QUERY_COLUMNS
        )
        with driver(conn).cursor() as cur:
            cur.executemany(
                f"INSERT INTO evaluation_queries (run_id, ordinal, {names}) "
                f"VALUES (%(run)s, %(ordinal)s, {values})",
                [
                    {
                        **{c: q.get(c) for c in QUERY_COLUMNS},
                        **{
                            c: None if q.get(c) is None else json.dumps(q[c]) for c in _JSON_COLUMNS
                        },
                        "run": run_id,
                        "ordinal": i,
                    }
                    for i, q in enumerate(queries)
                ],
            )
    return run_id


def set_out_dir(conn: DB, run_id: int, out_dir: Path) -> None:
    scalar(
        conn,
        "UPDATE evaluation_runs SET out_dir = %(o)s WHERE id = %(r)s RETURNING id",
        {"o": str(out_dir), "r": run_id},
    )


def list_runs(conn: DB, collection: str | None = None) -> list[RunRow]:
    """Every stored run (newest last), without their queries."""
    return _runs(conn, None, collection, with_queries=False)


def load(conn: DB, run_id: int) -> RunRow:
    found = _runs(conn, run_id, None, with_queries=True)
    if not found:
        known = [r.id for r in list_runs(conn)]
        stored = f"stored runs: {known[0]} to {known[-1]}" if known else "no run is stored yet"
        raise ConfigError(f"no evaluation run {run_id} ({stored})")
    return found[0]


def _runs(
    conn: DB, run_id: int | None, collection: str | None, *, with_queries: bool
) -> list[RunRow]:
    found = rows(
        conn,
        "SELECT r.id, c.name, r.label, r.params, r.code_version, r.summary, r.n_queries, "
        "r.out_dir, r.created_at FROM evaluation_runs r "
        "JOIN collections c ON c.id = r.collection_id "
        "WHERE (%(r)s::int IS NULL OR r.id = %(r)s) "
        "AND (%(name)s::text IS NULL OR c.name = %(name)s) ORDER BY r.id",
        {"r": run_id, "name": collection},
    )
    out = []
    for row in found:
        queries: list[dict[str, Any]] = []
        if with_queries:
            queries = [
                r._asdict()
                for r in rows(
                    conn,
                    f"SELECT {', '.join(QUERY_COLUMNS)} FROM evaluation_queries "
                    "WHERE run_id = %(r)s ORDER BY ordinal",
                    {"r": row.id},
                )
            ]
        out.append(
            RunRow(
                id=int(row.id),
                collection=str(row.name),
                label=row.label,
                params=dict(row.params),
                code_version=str(row.code_version),
                summary=dict(row.summary),
                n_queries=int(row.n_queries),
                out_dir=row.out_dir,
                created_at=row.created_at,
                queries=queries,
            )
        )
    return out
