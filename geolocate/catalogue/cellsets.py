"""Cell sets: the current (serving) set of a collection or a named one, and its cells.

A collection's *current* set is its highest ``serving`` version (``current_cell_set`` in
db/200_cells.sql); ``baseline`` sets (evaluation only) are reached by id. Cells are
immutable and shared between versions, and an index belongs to its cell.
"""

import json
from dataclasses import dataclass
from typing import Any

from geolocate.catalogue.collections import Collection
from geolocate.catalogue.sql import DB, one, rows, scalar
from geolocate.errors import CellSetMissing, ConfigError

_COLUMNS = "id, version, scheme, params, purpose, n_cells, n_images"


@dataclass(frozen=True)
class CellSet:
    id: int
    version: int
    scheme: str
    params: dict[str, Any]
    purpose: str = "serving"
    n_cells: int = 0
    n_images: int = 0


def _of(row: Any) -> CellSet:
    return CellSet(
        int(row.id),
        int(row.version),
        str(row.scheme),
        dict(row.params),
        str(row.purpose),
        int(row.n_cells),
        int(row.n_images),
    )


def current(conn: DB, collection: Collection) -> CellSet | None:
    row = one(
        conn,
        f"SELECT {_COLUMNS} FROM cell_sets WHERE id = current_cell_set(%(c)s)",
        {"c": collection.id},
    )
    return None if row is None else _of(row)


def require_current(conn: DB, collection: Collection) -> CellSet:
    found = current(conn, collection)
    if found is None:
        raise CellSetMissing(
            f"collection {collection.name!r} has no cells yet",
            step="cells build",
            collection=collection.name,
        )
    return found


def get(conn: DB, collection: Collection, set_id: int | None = None) -> CellSet:
    """Cell set ``set_id`` of the collection (any purpose); None: the current one."""
    if set_id is None:
        return require_current(conn, collection)
    row = one(
        conn,
        f"SELECT {_COLUMNS} FROM cell_sets WHERE id = %(s)s AND collection_id = %(c)s",
        {"s": set_id, "c": collection.id},
    )
    if row is None:
        raise ConfigError(f"cell set {set_id} is not a cell set of collection {collection.name!r}")
    return _of(row)


def cells(conn: DB, set_id: int) -> list[tuple[int, int]]:
    """(cell id, feature count) of every cell of the set, by id."""
    found = rows(
        conn,
        "SELECT c.id, c.n_features FROM cell_set_cells sc JOIN cells c ON c.id = sc.cell_id "
        "WHERE sc.set_id = %(s)s ORDER BY c.id",
        {"s": set_id},
    )
    return [(int(r.id), int(r.n_features)) for r in found]


def shape(conn: DB, set_id: int) -> tuple[float, float, int]:
    """(smallest radius, largest radius, deepest split) of the set's cells."""
    row = one(
        conn,
        "SELECT coalesce(min(c.radius_m), 0) AS lo, coalesce(max(c.radius_m), 0) AS hi, "
        "coalesce(max(c.depth), 0) AS depth FROM cell_set_cells sc "
        "JOIN cells c ON c.id = sc.cell_id WHERE sc.set_id = %(s)s",
        {"s": set_id},
    )
    assert row is not None
    return float(row.lo), float(row.hi), int(row.depth)


def cells_for_prior(
    conn: DB, set_id: int, prior_geojson: str | None, within_m: float = 0.0
) -> list[int]:
    """Ids of the set's cells that intersect a WGS84 prior (every cell without one).

    Asks ``cells_for_prior`` (db/200_cells.sql), the function the README documents: a cell
    matches when its centre lies within its radius plus ``within_m`` (a circle prior's
    radius: the prior stays a point and a radius, so the test is exact) of the prior.
    """
    if prior_geojson is None:
        return [cell for cell, _ in cells(conn, set_id)]
    found = rows(
        conn,
        "SELECT cell_id FROM cells_for_prior(ST_SetSRID(ST_GeomFromGeoJSON(%(g)s), 4326), "
        "NULL, %(r)s, %(s)s) ORDER BY cell_id",
        {"g": prior_geojson, "r": within_m, "s": set_id},
    )
    return [int(r.cell_id) for r in found]


def indexed(conn: DB, cell_ids: list[int]) -> set[int]:
    """Those of ``cell_ids`` that have an index in service."""
    found = rows(
        conn, "SELECT cell_id FROM cell_indexes WHERE cell_id = ANY(%(ids)s)", {"ids": cell_ids}
    )
    return {int(r.cell_id) for r in found}


def members(conn: DB, cell_id: int) -> list[int]:
    """The image ids of a cell, ascending."""
    row = one(conn, "SELECT image_ids FROM cell_member_lists WHERE cell_id = %(c)s", {"c": cell_id})
    return sorted(row.image_ids or []) if row else []


def member_lists(conn: DB, cell_ids: list[int]) -> dict[int, list[int]]:
    """cell id -> its image ids, for each of ``cell_ids`` (one query)."""
    found = rows(
        conn,
        "SELECT cell_id, image_ids FROM cell_member_lists WHERE cell_id = ANY(%(ids)s)",
        {"ids": cell_ids},
    )
    return {int(r.cell_id): list(r.image_ids or []) for r in found}


def nearest(
    conn: DB, set_id: int, prior_geojson: str, within_m: float = 0.0
) -> tuple[int, float] | None:
    """(cell id, metres) of the set's cell nearest to a WGS84 prior that meets none: the gap
    between the prior (grown by ``within_m``) and the cell's circle, measured geodesically
    (a prior far outside the collection's UTM zone stays exact)."""
    row = one(
        conn,
        "SELECT c.id, greatest(0, ST_Distance(ST_Transform(c.centre, 4326)::geography, "
        "ST_SetSRID(ST_GeomFromGeoJSON(%(g)s), 4326)::geography) - c.radius_m - %(r)s) AS gap "
        "FROM cell_set_cells sc JOIN cells c ON c.id = sc.cell_id WHERE sc.set_id = %(s)s "
        "ORDER BY gap, c.id LIMIT 1",
        {"g": prior_geojson, "r": within_m, "s": set_id},
    )
    return None if row is None else (int(row.id), float(row.gap))


def find_baseline(conn: DB, collection_id: int, key: dict[str, Any]) -> int | None:
    """The newest baseline set built for ``key`` (scheme, images, matched-to set), if any."""
    found = scalar(
        conn,
        "SELECT id FROM cell_sets WHERE collection_id = %(c)s AND purpose = 'baseline' "
        "AND params->'baseline' = %(k)s::jsonb ORDER BY version DESC LIMIT 1",
        {"c": collection_id, "k": json.dumps(key, sort_keys=True)},
    )
    return None if found is None else int(found)
