"""Road network and street-view sample points: dense urban grids and sparse rural roads.

One model serves both `synth positions` (positions only, millions of them) and `synth city`
(pixels), so the catalogue sees the same density contrast in both. Urban cores are rotated
street grids, one block (`STREET_SPACING_M`) apart, with Zipf-distributed sizes; they take
`URBAN_SHARE` of the sample points on about `URBAN_AREA_SHARE` of the region. The rest lie
on long, gently curving rural roads that connect the cores and wander across the region, so
images per km² differ by two orders of magnitude between cores and countryside.
Everything is numpy per core or per road; nothing is per point in Python.

The *density contrast* (images per km² in the cores over those in the countryside; about
180 by default) can be chosen instead: :func:`urban_share_for` finds the urban share that
gives it. Every core has the same density (one street grid), so the contrast is the one
knob that makes cells of one radius hold very different numbers of images.
"""

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from geolocate.errors import ConfigError

SAMPLE_SPACING_M = 80.0
HEADINGS = 12
URBAN_SHARE = 0.85
STREET_SPACING_M = 75.0
URBAN_AREA_SHARE = 0.03
RURAL_STEP_M = 100.0
MIN_EXTENT_M = 1000.0

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Core:
    """An urban core: a street grid rotated by `rotation` (radians) inside a disc."""

    x: float
    y: float
    radius: float
    rotation: float
    n_points: int


@dataclass
class Layout:
    """Roads and sample points of a region `extent_m` wide centred on the origin."""

    extent_m: float
    cores: list[Core]
    roads: list[F64]  # rural polylines (k x 2 metres), cut to the part that has samples
    x: F64
    y: F64
    bearing: F64  # degrees clockwise from north, along the street
    urban: NDArray[np.bool_]

    @property
    def n_points(self) -> int:
        return len(self.x)


def points_needed(images: int) -> int:
    return math.ceil(images / HEADINGS)


def _split_urban(n_points: int, urban_share: float = URBAN_SHARE) -> tuple[list[int], int]:
    n_urban = round(urban_share * n_points) if n_points > 1 else n_points
    k = max(1, round(math.sqrt(n_points) / 15))
    weights = 1.0 / np.arange(1, k + 1)
    sizes = np.floor(weights / weights.sum() * n_urban).astype(int)
    sizes[0] += n_urban - sizes.sum()
    return [int(s) for s in sizes if s > 0], n_points - n_urban


def _core_radius(n: int) -> float:
    # A grid of spacing s has 2/s metres of street per m², one sample per SAMPLE_SPACING_M.
    area = n * SAMPLE_SPACING_M * STREET_SPACING_M / 2.0
    return max(60.0, math.sqrt(area / math.pi))


def default_extent_m(n_points: int, urban_share: float = URBAN_SHARE) -> float:
    sizes, _ = _split_urban(n_points, urban_share)
    urban_area = sum(math.pi * _core_radius(n) ** 2 for n in sizes)
    side = math.sqrt(urban_area / URBAN_AREA_SHARE)
    return max(MIN_EXTENT_M, math.ceil(side / 100.0) * 100.0)


def density_contrast(n_points: int, extent_m: float | None, urban_share: float) -> float:
    """Images per km² in the cores over those in the countryside, as the layout will have."""
    sizes, n_rural = _split_urban(n_points, urban_share)
    extent = default_extent_m(n_points, urban_share) if extent_m is None else extent_m
    core_area = sum(math.pi * _core_radius(n) ** 2 for n in sizes)
    rural_area = max(extent**2 - core_area, 1.0)
    if n_rural == 0:
        return math.inf
    return (sum(sizes) / core_area) / (n_rural / rural_area)


def urban_share_for(contrast: float, n_points: int, extent_m: float | None = None) -> float:
    """The share of sample points in the cores that gives this density contrast."""
    lo, hi = 1.0 / max(n_points, 2), 1.0 - 1.0 / max(n_points, 2)  # a point on each side
    reach = (density_contrast(n_points, extent_m, lo), density_contrast(n_points, extent_m, hi))
    if not contrast >= 1.0 or not reach[0] <= contrast <= reach[1]:
        raise ConfigError(
            f"--density-contrast {contrast:g}: this many images in this region reach "
            f"{max(reach[0], 1.0):.3g} to {reach[1]:.3g} (images per km² in the towns over "
            "the countryside); choose one in that range, or more images"
        )
    for _ in range(60):  # bisection: the contrast grows with the urban share
        mid = (lo + hi) / 2
        if density_contrast(n_points, extent_m, mid) < contrast:
            lo = mid
        else:
            hi = mid
    return hi


def _check_fits(sizes: list[int], extent_m: float) -> None:
    need = 2.0 * (_core_radius(sizes[0]) + STREET_SPACING_M)
    area = sum(math.pi * (_core_radius(n) + STREET_SPACING_M) ** 2 for n in sizes)
    if need > extent_m or area > 0.5 * extent_m**2:
        least = max(need, math.sqrt(2.0 * area))
        raise ConfigError(
            f"a {extent_m / 1000:g} km region is too small for this many images: "
            f"use --extent-km {math.ceil(least / 100) / 10:g} or more, or fewer images"
        )


def _place_cores(rng: np.random.Generator, sizes: list[int], extent_m: float) -> list[Core]:
    cores: list[Core] = []
    for n in sizes:
        r = _core_radius(n)
        span = max(0.0, extent_m / 2 - r - STREET_SPACING_M)
        x = y = 0.0
        for _ in range(30):  # rejection sampling keeps cores apart where there is room
            x, y = (float(v) for v in rng.uniform(-span, span, 2))
            if all(math.hypot(x - c.x, y - c.y) > r + c.radius + 200 for c in cores):
                break
        cores.append(Core(x, y, r, float(rng.uniform(0, math.pi / 2)), n))
    return cores


def _core_points(core: Core, extent_m: float) -> tuple[F64, F64, F64]:
    s, d = STREET_SPACING_M, SAMPLE_SPACING_M
    reach = core.radius * 1.3 + s
    lines = np.arange(-math.ceil(reach / s), math.ceil(reach / s) + 1) * s
    along = (np.arange(-math.ceil(reach / d), math.ceil(reach / d)) + 0.5) * d
    a, b = np.meshgrid(along, lines)
    lu = np.concatenate([a.ravel(), b.ravel()])  # streets along u, then streets along v
    lv = np.concatenate([b.ravel(), a.ravel()])
    c, sn = math.cos(core.rotation), math.sin(core.rotation)
    x = core.x + lu * c - lv * sn
    y = core.y + lu * sn + lv * c
    bearing_u = math.degrees(math.atan2(c, sn)) % 360.0
    bearing = np.where(np.arange(len(lu)) < a.size, bearing_u, (bearing_u + 90.0) % 360.0)
    inside = (np.abs(x) < extent_m / 2) & (np.abs(y) < extent_m / 2)
    dist = np.hypot(lu, lv) + np.where(inside, 0.0, np.inf)
    keep = np.argsort(dist, kind="stable")[: core.n_points]
    # Serpentine rows across the grid: neighbouring samples render one after another.
    row = np.floor(lv[keep] / (2 * s))
    key = np.where(row % 2 == 0, lu[keep], -lu[keep])
    keep = keep[np.lexsort((key, row))]
    return x[keep], y[keep], bearing[keep]


def _polyline_samples(line: F64, offset: float) -> tuple[F64, F64, F64]:
    """Points every SAMPLE_SPACING_M along a polyline, starting `offset` metres in."""
    seg = np.diff(line, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.arange(offset, cum[-1], SAMPLE_SPACING_M)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[i]) / np.maximum(seg_len[i], 1e-9)
    xy = line[i] + seg[i] * t[:, None]
    bearing = np.degrees(np.arctan2(seg[i, 0], seg[i, 1])) % 360.0
    return xy, bearing, s


def _wander(
    rng: np.random.Generator, start: F64, bearing: float, length: float, extent_m: float
) -> F64:
    steps = max(2, int(length / RURAL_STEP_M))
    turn = np.cumsum(rng.normal(0.0, math.radians(4.0), steps))
    ang = bearing + turn
    pts = start + np.cumsum(np.stack([np.sin(ang), np.cos(ang)], 1) * RURAL_STEP_M, axis=0)
    line = np.vstack([start, pts])
    out = np.flatnonzero(np.any(np.abs(line) > extent_m / 2, axis=1))
    return line[: out[0]] if len(out) else line


def _rural_roads(
    rng: np.random.Generator, cores: list[Core], extent_m: float, n_rural: int
) -> tuple[list[F64], F64, F64]:
    roads: list[F64] = []
    xys: list[F64] = []
    bearings: list[F64] = []
    have = 0
    centres = np.array([[c.x, c.y] for c in cores])
    keep_out = np.array([c.radius + STREET_SPACING_M for c in cores])

    def candidates() -> Iterator[F64]:
        # First the roads between cores (each to its nearest bigger one), then wanderers.
        for i in range(1, len(cores)):
            j = int(np.argmin(np.hypot(*(centres[:i] - centres[i]).T)))
            d = centres[j] - centres[i]
            ang = math.atan2(d[0], d[1])
            start = centres[i] + keep_out[i] * np.array([math.sin(ang), math.cos(ang)])
            yield _wander(rng, start, ang, float(np.hypot(*d)) - keep_out[i], extent_m)
        while True:
            if rng.random() < 0.6:
                k = int(rng.integers(len(cores)))
                ang = float(rng.uniform(0, 2 * math.pi))
                start = centres[k] + keep_out[k] * np.array([math.sin(ang), math.cos(ang)])
            else:
                start = rng.uniform(-extent_m / 2, extent_m / 2, 2)
                ang = float(rng.uniform(0, 2 * math.pi))
            length = float(rng.uniform(0.3, 1.0) * min(extent_m, 12_000.0))
            yield _wander(rng, start, ang, length, extent_m)

    tries = 0
    for line in candidates():
        if have >= n_rural or tries > 50_000:
            break
        tries += 1
        if len(line) < 2:
            continue
        xy, bearing, s = _polyline_samples(line, SAMPLE_SPACING_M / 2)
        dist = np.hypot(*(xy[:, None, :] - centres[None]).transpose(2, 0, 1))
        ok = np.all(dist > keep_out, axis=1)
        need = n_rural - have
        xy, bearing, s = xy[ok][:need], bearing[ok][:need], s[ok][:need]
        if not len(xy):
            continue
        covered = s[-1] + SAMPLE_SPACING_M / 2
        seg_len = np.hypot(*np.diff(line, axis=0).T)
        n_vertices = int(np.searchsorted(np.cumsum(seg_len), covered)) + 2
        roads.append(line[:n_vertices])
        xys.append(xy)
        bearings.append(bearing)
        have += len(xy)
    if have < n_rural:
        raise ConfigError("the region is too small for the rural roads: use a larger --extent-km")
    if not xys:
        return roads, np.zeros((0, 2)), np.zeros(0)
    return roads, np.concatenate(xys), np.concatenate(bearings)


def make_layout(
    seed: int, n_points: int, extent_m: float | None = None, urban_share: float = URBAN_SHARE
) -> Layout:
    """The road network and exactly `n_points` sample points, deterministic in `seed`."""
    if n_points < 1:
        raise ConfigError("the world needs at least one sample point (one image)")
    sizes, n_rural = _split_urban(n_points, urban_share)
    extent = default_extent_m(n_points, urban_share) if extent_m is None else float(extent_m)
    _check_fits(sizes, extent)
    rng = np.random.default_rng([seed, 0x1A40])
    cores = _place_cores(rng, sizes, extent)
    parts = [_core_points(c, extent) for c in cores]
    roads, rxy, rbearing = _rural_roads(rng, cores, extent, n_rural)
    urban_n = sum(len(p[0]) for p in parts)
    return Layout(
        extent_m=extent,
        cores=cores,
        roads=roads,
        x=np.concatenate([p[0] for p in parts] + [rxy[:, 0]]),
        y=np.concatenate([p[1] for p in parts] + [rxy[:, 1]]),
        bearing=np.concatenate([p[2] for p in parts] + [rbearing]),
        urban=np.arange(urban_n + len(rxy)) < urban_n,
    )
