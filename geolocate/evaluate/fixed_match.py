"""The fixed-radius baseline at the dynamic set's index memory: which radius and spacing.

Memory is the total number of indexed features (cells overlap, so an image's features are
stored once per cell holding it). At the default spacing r·√2 a point lies in π/2 cells on
average *whatever the radius*, so the radius alone barely moves the memory; the spacing s
sets the overlap (πr²/s² cells per point on average). So for each radius of a sweep over
the dynamic set's radius range, the spacing is bisected (s ≤ r·√2, the widest that leaves
no gaps) until the total matches the dynamic total within :data:`MEMORY_TOLERANCE`; of
the radii that match, the one whose cell count is nearest the dynamic set's is kept.
Totals are computed in numpy from the image positions and feature counts with the grid's
own membership (:func:`geolocate.cells.geometry.fixed_members`), so only the chosen set
is built. When nothing matches, the nearest total is built and reported.
"""

import math
from dataclasses import dataclass

import numpy as np

from geolocate.catalogue.collections import USABLE
from geolocate.catalogue.sql import DB, rows
from geolocate.cells.geometry import fixed_members
from geolocate.index import build as index_build

MEMORY_TOLERANCE = 0.03
"""The fixed set's total indexed features must lie this close (relative) to dynamic's."""
RADII_SWEPT = 16
BISECTION_STEPS = 28
SEARCH_SAMPLE = 50_000
"""Above this many images the radius/spacing search runs on a seeded sample (scaled)."""
MIN_SPACING = 0.5
"""Narrowest spacing tried, times the radius (about πr²/s² = 4π ≈ 12.6 cells per point)."""


@dataclass
class Positions:
    """The usable image positions of a collection (what a cell build stages)."""

    ids: np.ndarray
    x: np.ndarray
    y: np.ndarray
    nf: np.ndarray

    @property
    def n_features(self) -> int:
        return int(self.nf.sum())

    def digest(self) -> str:
        return index_build.members_sha256(int(i) for i in self.ids)


def load_positions(conn: DB, collection_id: int) -> Positions:
    found = rows(
        conn,
        "SELECT id, coalesce(n_features, 0) AS nf, ST_X(geom) AS x, ST_Y(geom) AS y FROM images "
        f"WHERE collection_id = %(c)s AND {USABLE} AND geom IS NOT NULL ORDER BY id",
        {"c": collection_id},
    )
    return Positions(
        np.array([r.id for r in found], dtype=np.int64),
        np.array([r.x for r in found], dtype=np.float64),
        np.array([r.y for r in found], dtype=np.float64),
        np.array([r.nf for r in found], dtype=np.int64),
    )


@dataclass(frozen=True)
class FixedChoice:
    radius_m: float
    spacing_m: float
    predicted_features: int
    predicted_cells: int
    matched: bool  # within MEMORY_TOLERANCE of the target


def fixed_totals(pos: Positions, radius: float, spacing: float) -> tuple[int, int]:
    """(indexed features, non-empty cells) of the fixed grid (radius, spacing) over ``pos``."""
    if len(pos.x) == 0:
        return 0, 0
    total = 0
    hit: list[np.ndarray] = []
    for ci, cj, inside in fixed_members(pos.x, pos.y, radius, spacing):
        if inside.any():
            total += int(pos.nf[inside].sum())
            hit.append(np.stack([ci[inside], cj[inside]], axis=1))
    n_cells = len(np.unique(np.concatenate(hit), axis=0)) if hit else 0
    return total, n_cells


def choose_fixed(
    pos: Positions,
    target_features: int,
    target_cells: int,
    radius_range: tuple[float, float],
    tolerance: float = MEMORY_TOLERANCE,
) -> FixedChoice:
    """The radius and spacing of the fixed grid whose total features matches the target."""
    sample, scale = pos, 1.0
    if len(pos.ids) > SEARCH_SAMPLE:
        pick = np.sort(np.random.default_rng(0).choice(len(pos.ids), SEARCH_SAMPLE, False))
        sample = Positions(pos.ids[pick], pos.x[pick], pos.y[pick], pos.nf[pick])
        scale = pos.n_features / max(sample.n_features, 1)
    lo_r, hi_r = radius_range
    radii = [lo_r] if hi_r <= lo_r * 1.0001 else list(np.geomspace(lo_r, hi_r, RADII_SWEPT))

    def total(r: float, s: float) -> tuple[int, int]:
        f, n = fixed_totals(sample, r, s)
        return round(f * scale), n

    candidates: list[FixedChoice] = []
    for r in map(float, radii):
        tried: list[tuple[float, int, int]] = []
        lo, hi = r * MIN_SPACING, r * math.sqrt(2)  # F falls (about as 1/s²) from lo to hi
        for s in (hi, lo):
            tried.append((s, *total(r, s)))
        if tried[0][1] < target_features < tried[1][1]:
            for _ in range(BISECTION_STEPS):
                mid = (lo + hi) / 2
                f, n = total(r, mid)
                tried.append((mid, f, n))
                if f > target_features:
                    lo = mid
                else:
                    hi = mid
        s, f, n = min(tried, key=lambda t: (abs(t[1] - target_features), -t[0]))
        matched = abs(f - target_features) <= tolerance * target_features
        candidates.append(FixedChoice(r, s, f, n, matched))
    good = [c for c in candidates if c.matched]
    if good:
        return min(good, key=lambda c: abs(math.log(max(c.predicted_cells, 1) / target_cells)))
    return min(candidates, key=lambda c: abs(c.predicted_features - target_features))
