"""Cell set versions: take a collection's build lock, publish a new version.

Every build or update writes a new version of a collection's cells in one transaction
(the *publishing* transaction). A build first takes an advisory lock on the collection, so
a second build of the same collection is refused at once instead of racing; readers keep
seeing the previous version until the new one commits. Cells are
immutable: a version lists its cells in ``cell_set_cells``, and an update shares the
cells it did not change with the version it started from.
"""

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import psycopg
from sqlalchemy import Connection

from geolocate.catalogue import locks
from geolocate.catalogue.cellsets import CellSet
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.locks import Lock
from geolocate.catalogue.sql import DB, driver
from geolocate.cells.points import Circle
from geolocate.errors import CellBuildBusy

CIRCLE_SEGMENTS = 16
"""Quarter-circle segments of the display polygon (its vertices include the 4 extremes)."""


@dataclass(frozen=True)
class Leaf:
    """A cell to be published: its geometry and where it came from."""

    circle: Circle
    depth: int
    orientation: int
    over_limit: bool = False


@contextmanager
def build_lock(conn: Connection, collection: Collection) -> Iterator["psycopg.Connection[Any]"]:
    """Hold the cell build lock of ``collection`` (or raise CellBuildBusy); yields the
    psycopg connection in autocommit mode, for the caller to open the publishing
    transaction on. The lock is held outside transactions (see :mod:`geolocate.catalogue.locks`)."""
    raw = driver(conn)
    raw.rollback()  # end whatever the look-ups began
    raw.autocommit = True

    def busy(who: str) -> CellBuildBusy:
        return CellBuildBusy(
            f"another cells build or update of collection '{collection.name}' is "
            f"running{who}: wait for it to finish, then run this again"
        )

    try:
        with locks.exclusive(raw, Lock.CELLS, collection.id, busy):
            yield raw
    finally:
        raw.autocommit = False


def reserve_ids(conn: DB, n: int) -> list[int]:
    """``n`` fresh cells.id values (the identity sequence; gaps are harmless)."""
    if n <= 0:
        return []
    rows = driver(conn).execute(
        "SELECT nextval(pg_get_serial_sequence('cells', 'id')) FROM generate_series(1, %s)",
        (n,),
    )
    return [int(r[0]) for r in rows]


def publish(
    conn: DB,
    collection: Collection,
    *,
    scheme: str,
    params: dict[str, Any],
    leaves: list[Leaf],
    results: str,
    based_on: CellSet | None = None,
    carried: list[int] | None = None,
    n_images: int,
    purpose: str = "serving",
) -> CellSet:
    """Write a new version: ``leaves`` (members from ``results``) plus ``carried`` cells.

    A ``baseline`` purpose writes a set that never becomes current (evaluation only).
    ``n_images`` is how many images the version covers (the caller knows: a build covers
    every staged position by construction).

    Runs in the caller's (publishing) transaction; nothing is visible before it commits.
    """
    raw = driver(conn)
    version_row = raw.execute(
        "SELECT coalesce(max(version), 0) + 1 FROM cell_sets WHERE collection_id = %s",
        (collection.id,),
    ).fetchone()
    assert version_row is not None
    version = int(version_row[0])
    set_row = raw.execute(
        "INSERT INTO cell_sets (collection_id, version, scheme, params, based_on_id, n_cells, "
        "n_images, purpose) VALUES (%s, %s, %s, %s::jsonb, %s, 0, 0, %s) RETURNING id",
        (
            collection.id,
            version,
            scheme,
            json.dumps(params),
            based_on.id if based_on else None,
            purpose,
        ),
    ).fetchone()
    assert set_row is not None
    set_id = int(set_row[0])
    if leaves:
        raw.execute(
            "INSERT INTO cells (id, collection_id, first_set_id, scheme, depth, orientation, "
            "centre, radius_m, circle, n_images, n_features, over_limit) "
            "SELECT c.id, %(col)s, %(set)s, %(scheme)s, c.depth, c.orientation, "
            "ST_SetSRID(ST_MakePoint(c.x, c.y), %(srid)s), c.r, "
            "ST_Buffer(ST_SetSRID(ST_MakePoint(c.x, c.y), %(srid)s), c.r, %(segs)s), "
            "r.n, r.f, c.over "
            "FROM unnest(%(ids)s::int[], %(xs)s::float8[], %(ys)s::float8[], %(rs)s::float8[], "
            "%(depths)s::int[], %(ors)s::int2[], %(overs)s::bool[]) "
            "AS c(id, x, y, r, depth, orientation, over) "
            f"JOIN {results} r ON r.id = c.id ORDER BY c.id",
            {
                "col": collection.id,
                "set": set_id,
                "scheme": scheme,
                "srid": collection.srid,
                "segs": f"quad_segs={CIRCLE_SEGMENTS}",
                "ids": [leaf.circle.id for leaf in leaves],
                "xs": [leaf.circle.x for leaf in leaves],
                "ys": [leaf.circle.y for leaf in leaves],
                "rs": [leaf.circle.radius for leaf in leaves],
                "depths": [leaf.depth for leaf in leaves],
                "ors": [leaf.orientation for leaf in leaves],
                "overs": [leaf.over_limit for leaf in leaves],
            },
        )
        raw.execute(
            "INSERT INTO cell_member_lists (cell_id, image_ids) "
            f"SELECT r.id, r.ids FROM {results} r JOIN cells c ON c.id = r.id "
            "WHERE c.first_set_id = %s ORDER BY r.id",
            (set_id,),
        )
    raw.execute(
        "INSERT INTO cell_set_cells (set_id, cell_id) "
        "SELECT %s, id FROM cells WHERE first_set_id = %s "
        "UNION SELECT %s, unnest(%s::int[])",
        (set_id, set_id, set_id, carried or []),
    )
    raw.execute(
        "UPDATE cell_sets s SET n_images = %s, "
        "n_cells = (SELECT count(*) FROM cell_set_cells WHERE set_id = s.id) WHERE s.id = %s",
        (n_images, set_id),
    )
    return CellSet(set_id, version, scheme, params, purpose)
