"""Helpers for the cell tests: collections of planar positions inserted with plain SQL."""

import math
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, text

from geolocate.cells import BuildReport, DynamicOptions, FixedOptions, build_dynamic, build_fixed
from geolocate.cells import update as update_set
from geolocate.progress import Progress, silent
from geolocate.workspace import Workspace

SRID = 32633  # UTM 33N: planar metres
CX, CY = 500_000.0, 6_200_000.0


def ws(engine: Engine, name: str = "c") -> Workspace:
    """A workspace on the test catalogue; cell builds never touch the data folder."""
    return Workspace(engine, Path("/nonexistent"), name)


def dynamic(
    engine: Engine, name: str = "c", progress: Progress = silent, **options: Any
) -> BuildReport:
    """A new dynamic cell set version (always: the tests count versions)."""
    return build_dynamic(ws(engine, name), DynamicOptions(**options), progress, overwrite=True)


def fixed(engine: Engine, name: str = "c", **options: Any) -> BuildReport:
    """A new fixed-grid cell set version."""
    return build_fixed(ws(engine, name), FixedOptions(**options), overwrite=True)


def update(engine: Engine, name: str = "c") -> BuildReport:
    return update_set(ws(engine, name))


def add_collection(engine: Engine, name: str = "c") -> int:
    with engine.begin() as conn:
        return int(
            conn.execute(
                text("INSERT INTO collections (name, srid) VALUES (:n, :s) RETURNING id"),
                {"n": name, "s": SRID},
            ).scalar_one()
        )


def add_positions(
    engine: Engine,
    collection: int,
    xs: Any,
    ys: Any,
    *,
    n_features: Any = None,
    prefix: str = "p",
) -> list[int]:
    """Insert images at planar positions (the trigger derives geom from the WGS84 point)."""
    xs = [float(v) for v in xs]
    ys = [float(v) for v in ys]
    nf = [None] * len(xs) if n_features is None else [int(v) for v in n_features]
    with engine.begin() as conn:
        rows = conn.execute(
            text(
                "INSERT INTO images (collection_id, source_path, n_features, geom_wgs84) "
                "SELECT :c, :prefix || u.k, u.nf, "
                "ST_Transform(ST_SetSRID(ST_MakePoint(u.x, u.y), :srid), 4326) "
                "FROM unnest(CAST(:xs AS float8[]), CAST(:ys AS float8[]), CAST(:nf AS int[])) "
                "WITH ORDINALITY AS u(x, y, nf, k) ORDER BY u.k RETURNING id"
            ),
            {"c": collection, "prefix": prefix, "xs": xs, "ys": ys, "nf": nf, "srid": SRID},
        )
        return [int(r[0]) for r in rows]


def stored_positions(engine: Engine, collection: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids, x, y) exactly as the database holds them (after the WGS84 round trip)."""
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT id, ST_X(geom), ST_Y(geom) FROM images WHERE collection_id = :c ORDER BY id"
            ),
            {"c": collection},
        ).all()
    arr = np.array(rows, dtype=np.float64)
    return arr[:, 0].astype(np.int64), arr[:, 1], arr[:, 2]


def uniform_disc(n: int, radius: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * math.pi, n)
    return CX + r * np.cos(a), CY + r * np.sin(a)


def clustered(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An urban/rural mixture: a few dense clusters on a sparse background."""
    rng = np.random.default_rng(seed)
    k = 4
    centres = rng.uniform(-8000, 8000, (k, 2))
    sigma = rng.uniform(150, 700, k)
    urban = int(n * 0.65)
    lab = rng.integers(0, k, urban)
    x = np.concatenate(
        [
            centres[lab, 0] + rng.normal(0, 1, urban) * sigma[lab],
            rng.uniform(-10000, 10000, n - urban),
        ]
    )
    y = np.concatenate(
        [
            centres[lab, 1] + rng.normal(0, 1, urban) * sigma[lab],
            rng.uniform(-10000, 10000, n - urban),
        ]
    )
    return CX + x, CY + y


def current_cells(engine: Engine, collection: int) -> list[dict[str, Any]]:
    """The cells of the current set with their members (from the SQL interface)."""
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT s.cell_id, ST_X(s.centre), ST_Y(s.centre), s.radius_m, s.depth, "
                "s.orientation, s.n_images, s.n_features, s.over_limit, m.image_ids "
                "FROM cell_stats s JOIN cell_member_lists m ON m.cell_id = s.cell_id "
                "WHERE s.collection_id = :c ORDER BY s.cell_id"
            ),
            {"c": collection},
        ).all()
    keys = (
        "id",
        "x",
        "y",
        "radius",
        "depth",
        "orientation",
        "n_images",
        "n_features",
        "over_limit",
        "members",
    )
    return [dict(zip(keys, r, strict=True)) for r in rows]
