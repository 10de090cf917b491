"""A collection's query-time settings: whether its photos are upright (and what the data
showed about it), and the SIFT settings its queries extract with. None changes a cell or
an index: each applies to the next query."""

import json
from dataclasses import replace
from typing import Any

from geolocate.catalogue.collections import Collection
from geolocate.catalogue.sql import DB, scalar


def set_upright(
    conn: DB, collection: Collection, upright: bool, source: str = "user"
) -> Collection:
    """Set whether the collection's photos are upright (it changes queries only: no index
    or cell depends on it); ``source``: who decided (a user's choice the data never
    overrides, see :mod:`geolocate.index.upright`)."""
    scalar(
        conn,
        "UPDATE collections SET upright = %(u)s, upright_source = %(s)s WHERE id = %(c)s "
        "RETURNING id",
        {"c": collection.id, "u": upright, "s": source},
    )
    return replace(collection, upright=upright, upright_source=source)


def record_upright_evidence(conn: DB, collection: Collection, evidence: dict[str, Any]) -> None:
    """Store what the data showed about the photos' rotation (``collections list``)."""
    scalar(
        conn,
        "UPDATE collections SET upright_evidence = %(e)s::jsonb WHERE id = %(c)s RETURNING id",
        {"c": collection.id, "e": json.dumps(evidence)},
    )


QUERY_KEYS = ("max_features", "max_side")


def set_query_params(conn: DB, collection: Collection, params: dict[str, int]) -> Collection:
    """Set the SIFT settings queries of the collection extract with; a value of 0 means
    the database's again (no key left: NULL). The database's features are untouched."""
    merged = {**(collection.query_params or {}), **params}
    kept = {k: int(v) for k, v in merged.items() if k in QUERY_KEYS and v}
    scalar(
        conn,
        "UPDATE collections SET query_params = %(p)s::jsonb WHERE id = %(c)s RETURNING id",
        {"c": collection.id, "p": json.dumps(kept) if kept else None},
    )
    return replace(collection, query_params=kept or None)
