"""The scene: box buildings along the layout's roads, as an array of textured facades.

Urban blocks (between grid streets) carry a ring of buildings of varying width and height;
rural roads carry scattered houses. Each building contributes its vertical walls as facade
rectangles: `p0` is the bottom-left corner seen from outside, `u` the unit vector along the
wall (to the viewer's right), so the outward normal is (u_y, -u_x). A share of street
facades reuses one of a few city-wide designs (`template`), the repeated facades of real
cities that give false matches; all others get a design of their own.
"""

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from geolocate.synth.geo import to_latlon
from geolocate.synth.layout import STREET_SPACING_M, URBAN_SHARE, Layout, make_layout

STREET_HALF_WIDTH_M = 7.0  # centreline to building front: carriageway and pavement
BLOCK_DEPTH_M = 12.0
TEMPLATE_SHARE = 0.12
N_TEMPLATES = 6
VIEW_RANGE_M = 260.0

FRONT, SIDE, BACK = 0, 1, 2


@dataclass
class _Walls:
    """Accumulates buildings and their facades while the world is built."""

    facades: list[tuple[float, float, float, float, float, float, int, int, bool]] = field(
        default_factory=list
    )
    buildings: list[tuple[float, float, float, float, float, float]] = field(default_factory=list)

    def box(
        self,
        centre: NDArray[np.float64],
        along: NDArray[np.float64],
        size: tuple[float, float, float],
        walls: tuple[int, ...],
        urban: bool,
    ) -> None:
        """A box whose front faces `out` = along rotated clockwise; size = (width, depth, h)."""
        width, depth, height = size
        out = np.array([along[1], -along[0]])
        b = len(self.buildings)
        angle = math.degrees(math.atan2(along[0], along[1]))
        self.buildings.append((float(centre[0]), float(centre[1]), width, depth, height, angle))
        faces = {
            FRONT: (out, width, centre + out * depth / 2),
            BACK: (-out, width, centre - out * depth / 2),
        }
        for kind, (normal, w, mid) in faces.items():
            if kind in walls:
                self._face(mid, normal, w, height, b, kind, urban)
        if SIDE in walls:
            for sign in (-1.0, 1.0):
                self._face(
                    centre + sign * along * width / 2, sign * along, depth, height, b, SIDE, urban
                )

    def _face(
        self,
        mid: NDArray[np.float64],
        normal: NDArray[np.float64],
        width: float,
        height: float,
        building: int,
        kind: int,
        urban: bool,
    ) -> None:
        u = np.array([-normal[1], normal[0]])
        p0 = mid - u * width / 2
        self.facades.append(
            (
                float(p0[0]),
                float(p0[1]),
                float(u[0]),
                float(u[1]),
                width,
                height,
                building,
                kind,
                urban,
            )
        )


@dataclass
class World:
    """Everything a renderer needs; rebuilt identically from (seed, n_points, extent)."""

    seed: int
    origin: tuple[float, float]
    layout: Layout
    p0: NDArray[np.float64]  # (n, 2) metres
    u: NDArray[np.float64]  # (n, 2) unit
    width: NDArray[np.float64]
    height: NDArray[np.float64]
    building: NDArray[np.int64]
    kind: NDArray[np.int64]
    template: NDArray[np.int64]  # -1: a design of its own
    urban: NDArray[np.bool_]
    buildings: NDArray[np.float64]  # (b, 6): cx, cy, width, depth, height, bearing of `along`
    sun_azimuth: float
    _tree: Any = None

    @property
    def n_facades(self) -> int:
        return len(self.width)

    @property
    def normal(self) -> NDArray[np.float64]:
        return np.stack([self.u[:, 1], -self.u[:, 0]], axis=1)

    def centres(self) -> NDArray[np.float64]:
        return self.p0 + self.u * (self.width[:, None] / 2)

    def near(self, x: float, y: float, radius: float = VIEW_RANGE_M) -> NDArray[np.int64]:
        """Facades whose centre lies within `radius` (+ half the widest facade), sorted."""
        if self._tree is None:
            self._tree = cKDTree(self.centres()) if self.n_facades else None
        if self._tree is None:
            return np.zeros(0, dtype=np.int64)
        hits = self._tree.query_ball_point([x, y], radius + float(self.width.max()) / 2)
        return np.sort(np.asarray(hits, dtype=np.int64))

    def describe(self) -> dict[str, Any]:
        """The scene as plain JSON-able data (metres on the local plane, plus WGS84)."""
        lat0, lon0 = self.origin

        def r(a: NDArray[np.float64]) -> list[Any]:
            return np.round(a, 3).tolist()  # type: ignore[no-any-return]

        clat, clon = to_latlon(
            lat0,
            lon0,
            np.array([c.x for c in self.layout.cores]),
            np.array([c.y for c in self.layout.cores]),
        )
        return {
            "origin": {"lat": lat0, "lon": lon0},
            "extent_m": self.layout.extent_m,
            "projection": "equirectangular about the origin; x east, y north, metres",
            "sun_azimuth_deg": round(self.sun_azimuth, 3),
            "cores": [
                {
                    "lat": round(float(a), 7),
                    "lon": round(float(o), 7),
                    "x": round(c.x, 3),
                    "y": round(c.y, 3),
                    "radius_m": round(c.radius, 3),
                    "rotation_deg": round(math.degrees(c.rotation), 3),
                    "street_spacing_m": STREET_SPACING_M,
                    "sample_points": c.n_points,
                }
                for c, a, o in zip(self.layout.cores, clat, clon, strict=True)
            ],
            "rural_roads": [r(line) for line in self.layout.roads],
            "buildings": {
                "columns": ["cx", "cy", "width", "depth", "height", "bearing_deg"],
                "rows": r(self.buildings),
            },
            "facades": {
                "columns": [
                    "x0",
                    "y0",
                    "ux",
                    "uy",
                    "width",
                    "height",
                    "building",
                    "kind",
                    "template",
                ],
                "kinds": {"0": "front", "1": "side", "2": "back"},
                "rows": [
                    [*row[:6], int(b), int(k), int(t)]
                    for row, b, k, t in zip(
                        r(np.column_stack([self.p0, self.u, self.width, self.height])),
                        self.building,
                        self.kind,
                        self.template,
                        strict=True,
                    )
                ],
            },
            "templates": N_TEMPLATES,
        }


def _urban_blocks(rng: np.random.Generator, layout: Layout, walls: _Walls) -> None:
    s, h, depth = STREET_SPACING_M, STREET_SPACING_M / 2 - STREET_HALF_WIDTH_M, BLOCK_DEPTH_M
    for core in layout.cores:
        c, sn = math.cos(core.rotation), math.sin(core.rotation)
        ex, ey = np.array([c, sn]), np.array([-sn, c])  # the grid's u and v axes in the world
        n = math.ceil((core.radius + s) / s)
        for i in range(-n, n):
            for j in range(-n, n):
                bu, bv = (i + 0.5) * s, (j + 0.5) * s
                dist = math.hypot(bu, bv)
                if dist > core.radius + s:
                    continue
                centre = np.array([core.x, core.y]) + bu * ex + bv * ey
                tall = 8.0 + 24.0 * math.exp(-((dist / (core.radius + s)) ** 2) * 2.5)
                # (outward normal, along-side axis, side start, side end) for N, S, E, W rows;
                # east and west rows stop short of the corners the north and south rows hold.
                for out, lo, hi in (
                    (ey, -h, h),
                    (-ey, -h, h),
                    (ex, -h + depth, h - depth),
                    (-ex, -h + depth, h - depth),
                ):
                    along = np.array([-out[1], out[0]])
                    t = lo
                    while hi - t > 4.0:
                        w = float(rng.uniform(8.0, 22.0))
                        w = hi - t if hi - t - w < 6.0 else w
                        floors = max(2, round(tall * rng.uniform(0.55, 1.15) / 3.2))
                        mid = centre + out * (h - depth / 2) + along * (t + w / 2)
                        walls.box(mid, along, (w, depth, floors * 3.2 + 0.6), (FRONT, SIDE), True)
                        t += w


def _rural_houses(rng: np.random.Generator, layout: Layout, walls: _Walls) -> None:
    for line in layout.roads:
        seg = np.diff(line, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        for side in (-1.0, 1.0):
            s = float(rng.uniform(20.0, 200.0))
            while s < cum[-1]:
                k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
                along = seg[k] / max(seg_len[k], 1e-9)
                on_road = line[k] + seg[k] * (s - cum[k]) / max(seg_len[k], 1e-9)
                out = np.array([along[1], -along[0]]) * side  # from the road to the house
                w, d = float(rng.uniform(8.0, 14.0)), float(rng.uniform(7.0, 11.0))
                centre = on_road + out * (float(rng.uniform(7.0, 18.0)) + d / 2)
                front_along = np.array([out[1], -out[0]])  # so that the front faces the road
                walls.box(
                    centre,
                    front_along,
                    (w, d, float(rng.uniform(4.5, 8.0))),
                    (FRONT, SIDE, BACK),
                    False,
                )
                s += float(rng.exponential(160.0)) + w + 10.0


def make_world(
    seed: int,
    n_points: int,
    extent_m: float | None,
    origin: tuple[float, float],
    urban_share: float = URBAN_SHARE,
) -> World:
    """Layout plus buildings; a pure function of its arguments."""
    layout = make_layout(seed, n_points, extent_m, urban_share)
    rng = np.random.default_rng([seed, 0xB11D])
    walls = _Walls()
    _urban_blocks(rng, layout, walls)
    _rural_houses(rng, layout, walls)
    f = np.array(walls.facades, dtype=np.float64).reshape(-1, 9)
    kind = f[:, 7].astype(np.int64)
    template = np.where(
        (kind == FRONT) & (rng.random(len(f)) < TEMPLATE_SHARE),
        rng.integers(0, N_TEMPLATES, len(f)),
        -1,
    )
    return World(
        seed=seed,
        origin=origin,
        layout=layout,
        p0=f[:, 0:2].copy(),
        u=f[:, 2:4].copy(),
        width=f[:, 4].copy(),
        height=f[:, 5].copy(),
        building=f[:, 6].astype(np.int64),
        kind=kind,
        template=template.astype(np.int64),
        urban=f[:, 8].astype(bool),
        buildings=np.array(walls.buildings, dtype=np.float64).reshape(-1, 6),
        sun_azimuth=float(rng.uniform(0.0, 360.0)),
    )
