"""Pinhole rendering of the facades: one exact homography per facade, painter's order.

A facade is a plane, so texture -> image is the homography K R [u/sx, -z/sy, p0' - C]; two
views of one facade are therefore related by true projective geometry. Each facade is first
clipped in camera coordinates against the near plane and the image frustum (so parts
behind the camera never wrap through infinity), its clipped outline becomes the mask, and
cv2.warpPerspective fills only the outline's bounding box. Facades are drawn far to near.
An id buffer records which facade owns each pixel: the ground truth for `matches`.
"""

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from geolocate.synth.textures import LEVELS, TEXELS_PER_M, TextureCache
from geolocate.synth.world import FRONT, VIEW_RANGE_M, World

NEAR_M = 0.3
FOG_M = 900.0
FOG_GREY = 205.0
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera on the local plane; heading clockwise from north, pitch up, roll."""

    x: float
    y: float
    z: float
    heading: float
    width: int
    height: int
    fov_deg: float  # horizontal
    pitch: float = 0.0
    roll: float = 0.0

    @property
    def focal(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    def K(self) -> F64:
        # Pixel centres at integer coordinates, as cv2.warpPerspective samples them.
        return np.array(
            [
                [self.focal, 0, (self.width - 1) / 2],
                [0, self.focal, (self.height - 1) / 2],
                [0, 0, 1],
            ]
        )

    def R(self) -> F64:
        """World (x east, y north, z up) -> camera (x right, y down, z forward)."""
        h = math.radians(self.heading)
        base = np.array(
            [[math.cos(h), -math.sin(h), 0.0], [0.0, 0.0, -1.0], [math.sin(h), math.cos(h), 0.0]]
        )
        p, r = math.radians(self.pitch), math.radians(self.roll)
        pitch = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
        roll = np.array([[math.cos(r), math.sin(r), 0], [-math.sin(r), math.cos(r), 0], [0, 0, 1]])
        return np.asarray(roll @ pitch @ base, dtype=np.float64)


def _clip(poly: F64, planes: F64) -> F64:
    """Sutherland-Hodgman: keep the part of a convex polygon with n.p + d >= 0 for all planes."""
    for plane in planes:
        if len(poly) == 0:
            break
        side = poly @ plane[:3] + plane[3]
        if np.all(side >= 0):
            continue
        out = []
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            sa, sb = side[i], side[(i + 1) % len(poly)]
            if sa >= 0:
                out.append(a)
            if (sa >= 0) != (sb >= 0):
                out.append(a + (b - a) * (sa / (sa - sb)))
        poly = np.array(out).reshape(-1, 3)
    return poly


def _planes(cam: Camera) -> F64:
    f, cx, cy, m = cam.focal, (cam.width - 1) / 2, (cam.height - 1) / 2, 2.0
    return np.array(
        [
            [0, 0, 1, -NEAR_M],
            [f, 0, cx + m, 0],
            [-f, 0, cam.width - 1 - cx + m, 0],
            [0, f, cy + m, 0],
            [0, -f, cam.height - 1 - cy + m, 0],
        ],
        dtype=np.float64,
    )


@functools.lru_cache(maxsize=8)
def background(
    width: int, height: int, fov_deg: float, pitch: float, roll: float
) -> NDArray[np.uint8]:
    """Sky and ground by each pixel's ray elevation: smooth, so it adds no SIFT features."""
    cam = Camera(0, 0, 0, 0, width, height, fov_deg, pitch, roll)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.K()).T @ cam.R()
    elev = rays[..., 2] / np.linalg.norm(rays, axis=-1)
    sky = np.array([200.0, 215.0, 235.0]) + np.clip(elev, 0, 1)[..., None] * np.array(
        [-110, -70, -15]
    )
    ground = np.array([118.0, 116.0, 112.0]) + np.clip(-elev, 0, 1)[..., None] * np.array(
        [-50, -50, -50]
    )
    haze = np.exp(-np.abs(elev) * 25)[..., None]
    img = np.where(elev[..., None] >= 0, sky, ground) * (1 - haze) + FOG_GREY * haze
    return np.ascontiguousarray(np.clip(img, 0, 255).astype(np.uint8))


def texture_seed(world: World, i: int) -> tuple[int, ...]:
    t = int(world.template[i])
    return (world.seed, 0x7E, t) if t >= 0 else (world.seed, 0xFA, i)


def render(
    world: World, cam: Camera, cache: TextureCache
) -> tuple[NDArray[np.uint8], NDArray[np.int32]]:
    """The RGB image and the id buffer (facade index per pixel, -1 for sky and ground)."""
    img = background(cam.width, cam.height, cam.fov_deg, cam.pitch, cam.roll).copy()
    ids = np.full((cam.height, cam.width), -1, dtype=np.int32)
    cand = world.near(cam.x, cam.y)
    if len(cand) == 0:
        return img, ids
    centre = np.array([cam.x, cam.y])
    p0, u, w = world.p0[cand], world.u[cand], world.width[cand]
    normal = np.stack([u[:, 1], -u[:, 0]], axis=1)
    facing = np.einsum("ij,ij->i", centre - p0, normal) > 0.05
    # Closest point of each wall segment; side walls a metre further (drawn first on ties).
    t = np.clip(np.einsum("ij,ij->i", centre - p0, u), 0, w)
    dist = np.hypot(*(p0 + u * t[:, None] - centre).T) + (world.kind[cand] != FRONT)
    keep = np.flatnonzero(facing & (dist < VIEW_RANGE_M))
    R, K = cam.R(), cam.K()
    C = np.array([cam.x, cam.y, cam.z])
    planes = _planes(cam)
    # All four corners of each wall in camera coordinates; a wall whose corners all lie
    # outside one frustum plane cannot be seen (the rest are clipped exactly in _draw).
    p3 = np.concatenate([p0[keep], np.zeros((len(keep), 1))], axis=1)
    u3 = np.concatenate([u[keep], np.zeros((len(keep), 1))], axis=1)
    up = np.array([0.0, 0.0, 1.0])
    wk, hk = w[keep, None], world.height[cand[keep], None]
    corners = np.stack([p3, p3 + u3 * wk, p3 + u3 * wk + up * hk, p3 + up * hk], axis=1)
    corners = (corners - C) @ R.T
    side = corners @ planes[:, :3].T + planes[:, 3]  # (n, 4 corners, 5 planes)
    visible = ~np.any(np.all(side < 0, axis=1), axis=1)
    keep, corners = keep[visible], corners[visible]
    order = np.lexsort((cand[keep], dist[keep]))  # near to far
    sun = np.radians(world.sun_azimuth)
    sun_xy = np.array([math.sin(sun), math.cos(sun)])
    for j in order:
        _draw(world, int(cand[keep[j]]), corners[j], cam, R, K, C, planes, sun_xy, cache, img, ids)
    return img, ids


def _draw(
    world: World,
    i: int,
    corners: F64,
    cam: Camera,
    R: F64,
    K: F64,
    C: F64,
    planes: F64,
    sun: F64,
    cache: TextureCache,
    img: NDArray[np.uint8],
    ids: NDArray[np.int32],
) -> None:
    p0 = np.array([*world.p0[i], 0.0])
    u = np.array([*world.u[i], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    width, height = float(world.width[i]), float(world.height[i])
    poly = _clip(corners, planes)
    if len(poly) < 3:
        return
    pts = poly @ K.T
    pts = pts[:, :2] / pts[:, 2:]
    x0, y0 = np.floor(pts.min(axis=0)).astype(int)
    x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, cam.width), min(y1, cam.height)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return
    # Near to far, each wall only takes pixels no nearer wall took: the painter's result
    # without painting (or even texturing) walls that are hidden.
    mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    outline = np.round((pts - [x0, y0]) * 16).astype(np.int32)
    cv2.fillConvexPoly(mask, outline, 1, cv2.LINE_8, 4)
    owner = ids[y0:y1, x0:x1]
    free = (mask > 0) & (owner < 0)
    if not free.any():
        return
    depth = float(poly[:, 2].mean())
    # The texture level whose texels are about one pixel where the facade is seen.
    ratio = TEXELS_PER_M * depth / cam.focal
    level = min(LEVELS - 1, max(0, math.floor(math.log2(max(ratio, 1.0)))))
    front = int(world.kind[i]) == FRONT
    tex = cache.get(texture_seed(world, i), width, height, front, bool(world.urban[i]), level)
    th, tw = tex.shape[:2]
    sx, sy = tw / width, th / height
    # Texel (s, t) centre -> world point p0 + u (s + .5)/sx + z (height - (t + .5)/sy).
    A = np.column_stack([u / sx, -z / sy, p0 + u * (0.5 / sx) + z * (height - 0.5 / sy) - C])
    shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], dtype=np.float64)
    patch = cv2.warpPerspective(
        tex, shift @ K @ R @ A, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip
    # Light from the sun's side, fading into haze with distance.
    n = np.array([world.u[i][1], -world.u[i][0]])
    shade = 0.78 + 0.3 * max(0.0, float(n @ sun))
    haze = 1.0 - math.exp(-depth / FOG_M)
    patch = cv2.convertScaleAbs(patch, alpha=shade * (1 - haze), beta=FOG_GREY * haze)
    np.copyto(img[y0:y1, x0:x1], patch, where=free[:, :, None])
    owner[free] = i
