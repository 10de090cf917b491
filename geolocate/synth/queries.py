"""Query cameras and what a phone does to a picture: other optics, blur, noise, occluders.

Street queries stand on the pavement between sample points, facing the buildings; a share
stands outside the covered region or faces open country, so a localizer must be able to
say "nowhere". Each query's degradation draws from its own random stream.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from geolocate.synth.render import Camera
from geolocate.synth.world import World

SIZES = ((1024, 768), (768, 1024), (1280, 720), (960, 960), (1200, 900), (1152, 864))
OUTSIDE_SHARE = 0.1
NOTHING_SHARE = 0.1


@dataclass(frozen=True)
class QuerySpec:
    camera: Camera
    kind: str  # street | outside | nothing
    seed: tuple[int, ...]


def _optics(rng: np.random.Generator, x: float, y: float, heading: float) -> Camera:
    w, h = SIZES[int(rng.integers(len(SIZES)))]
    return Camera(
        x=x,
        y=y,
        z=float(rng.uniform(1.4, 1.8)),
        heading=heading % 360.0,
        width=w,
        height=h,
        fov_deg=float(rng.uniform(45.0, 75.0)),
        pitch=float(rng.uniform(-4.0, 8.0)),
        roll=float(rng.uniform(-3.0, 3.0)),
    )


def plan_queries(world: World, count: int) -> list[QuerySpec]:
    rng = np.random.default_rng([world.seed, 0x0E47])
    lay = world.layout
    half = lay.extent_m / 2
    centres = world.centres()
    specs = []
    for q in range(count):
        r = rng.random()
        if r < OUTSIDE_SHARE:  # beyond the region's edge, looking anywhere
            ang = rng.uniform(0, 2 * math.pi)
            d = half * math.sqrt(2) + rng.uniform(500.0, 3000.0)
            cam = _optics(rng, d * math.sin(ang), d * math.cos(ang), rng.uniform(0, 360))
            kind = "outside"
        elif r < OUTSIDE_SHARE + NOTHING_SHARE:  # inside, but nothing built within view
            x, y = rng.uniform(-half, half, 2)
            for _ in range(200):
                if not len(centres) or np.min(np.hypot(*(centres - [x, y]).T)) > 400.0:
                    break
                x, y = rng.uniform(-half, half, 2)
            cam = _optics(rng, float(x), float(y), rng.uniform(0, 360))
            kind = "nothing"
        else:  # on the pavement between samples, turned towards one side of the street
            i = int(rng.integers(lay.n_points))
            b = math.radians(lay.bearing[i])
            along, across = rng.uniform(-35.0, 35.0), rng.uniform(-4.5, 4.5)
            x = lay.x[i] + along * math.sin(b) + across * math.cos(b)
            y = lay.y[i] + along * math.cos(b) - across * math.sin(b)
            side = 90.0 if rng.random() < 0.5 else -90.0
            heading = lay.bearing[i] + side + rng.uniform(-50.0, 50.0)
            cam = _optics(rng, float(x), float(y), float(heading))
            kind = "street"
        specs.append(QuerySpec(cam, kind, (world.seed, 0xDE6, q)))
    return specs


def degrade(
    rgb: NDArray[np.uint8], ids: NDArray[np.int32], seed: tuple[int, ...]
) -> NDArray[np.uint8]:
    """Occluders (poles, cars, people, bushes: they also clear `ids`), blur, exposure, noise."""
    rng = np.random.default_rng(list(seed))
    h, w = rgb.shape[:2]
    img = rgb.copy()
    for _ in range(int(rng.integers(0, 4))):
        mask = np.zeros((h, w), dtype=np.uint8)
        kind = int(rng.integers(4))
        cx = int(rng.uniform(0, w))
        if kind == 0:  # a pole
            pw = int(rng.uniform(0.015, 0.05) * w)
            cv2.rectangle(mask, (cx, int(rng.uniform(0, 0.3) * h)), (cx + pw, h), 1, -1)
        elif kind == 1:  # a car at the bottom
            cw, ch = int(rng.uniform(0.3, 0.6) * w), int(rng.uniform(0.15, 0.3) * h)
            cv2.rectangle(mask, (cx - cw // 2, h - ch), (cx + cw // 2, h), 1, -1)
            cv2.ellipse(mask, (cx, h - ch), (cw // 3, ch // 2), 0, 180, 360, 1, -1)
        elif kind == 2:  # a person
            ph = int(rng.uniform(0.3, 0.7) * h)
            top = h - ph
            cv2.ellipse(mask, (cx, top + ph // 2), (ph // 8, ph // 2), 0, 0, 360, 1, -1)
            cv2.circle(mask, (cx, top), max(2, ph // 12), 1, -1)
        else:  # a bush or tree crown
            cy = int(rng.uniform(0.2, 0.9) * h)
            axes = (int(rng.uniform(0.08, 0.25) * w), int(rng.uniform(0.08, 0.25) * h))
            cv2.ellipse(mask, (cx, cy), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        colour = rng.uniform(20, 200, 3)
        grain = rng.normal(0, 25, (h // 8 + 1, w // 8 + 1, 3))
        tex = np.clip(colour + cv2.resize(grain, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255)
        on = mask.astype(bool)
        img[on] = tex[on].astype(np.uint8)
        ids[on] = -1
    sigma = float(rng.uniform(0.0, 1.6))
    if sigma > 0.3:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), sigma), dtype=np.uint8)
    gain, gamma = float(rng.uniform(0.6, 1.4)), float(rng.uniform(0.8, 1.25))
    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** gamma * gain, 0, 255).astype(np.uint8)
    img = np.asarray(cv2.LUT(img, lut), dtype=np.uint8)
    noise = rng.normal(0.0, float(rng.uniform(1.0, 6.0)), img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)
