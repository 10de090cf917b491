"""Facade textures from scikit-image's photographs plus drawn windows, signs and numbers.

A facade's design is drawn from its own random stream: a wall that blends crops of two
photographs at random scales, recoloured (the mix makes each wall's SIFT features its own),
rows of windows whose blinds and lights vary, and on street fronts a shop sign with words
and a number, posters and a door. Everything is laid out in metres, so one design can be
painted at any resolution: level L has 32 / 2**L texels per metre, and a far facade never
pays for a near one's texels. Designs shared by several facades (`template` >= 0) come from
a stream keyed by the template alone, so those facades look identical.
"""

import functools
from collections import OrderedDict
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray

TEXELS_PER_M = 32.0
MAX_TEXELS = 1024
LEVELS = 4
FLOOR_M = 3.2

U8 = NDArray[np.uint8]

# scikit-image's bundled photographs (the ones shipped in the wheel, no download needed).
PHOTOS = (
    "astronaut", "brick", "camera", "chelsea", "coffee", "coins", "grass", "gravel",
    "hubble_deep_field", "immunohistochemistry", "moon", "page", "retina", "rocket", "text",
    "clock", "cell",
)  # fmt: skip
WALL_PHOTOS = ("brick", "gravel", "grass", "coins", "moon", "cell", "camera", "page", "clock")
SYLLABLES = (
    "KA", "LO", "MIR", "TE", "BA", "NOR", "SI", "VEL", "DU", "RA", "GEN", "OST", "PA", "LUX",
    "FI", "ZOR", "MA", "TIK", "EL", "BRO", "SUN", "KAF", "DEL", "HUS", "VIK", "AN", "TOR",
)  # fmt: skip
FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_SCRIPT_SIMPLEX,
)  # fmt: skip


@functools.cache
def photo_pyramid(name: str) -> tuple[U8, ...]:
    """A photograph as mirror tiles (2h x 2w, periodic) at 1, 1/2, 1/4 and 1/8 size.

    Periodic tiles let BORDER_WRAP stand in for mirror tiling; cv2's reflect border is
    several times slower when a crop reaches far outside the photograph.
    """
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = np.ascontiguousarray(img[:, :, :3], dtype=np.uint8)
    if max(img.shape[:2]) > 768:  # the retina: smaller, so that the tiles stay small
        k = 768 / max(img.shape[:2])
        img = cv2.resize(img, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    levels = [img]
    for _ in range(3):
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(
        np.pad(lv, ((0, lv.shape[0]), (0, lv.shape[1]), (0, 0)), mode="symmetric") for lv in levels
    )


def _photo_crop(
    photo: str, scale: float, offset: tuple[float, float], ppm: float, size: tuple[int, int]
) -> U8:
    """`size` (w, h) texels of `photo` at `scale` source pixels per metre, mirror-tiled."""
    pyr = photo_pyramid(photo)
    ratio = scale / ppm  # source pixels per texel
    lvl = min(len(pyr) - 1, max(0, int(np.floor(np.log2(max(ratio, 1.0))))))
    k = 2.0**lvl
    a = ratio / k
    th, tw = pyr[lvl].shape[:2]
    bx = ((offset[0] + 0.5 * ratio + 0.5) / k - 0.5) % tw
    by = ((offset[1] + 0.5 * ratio + 0.5) / k - 0.5) % th
    m = np.array([[a, 0.0, bx], [0.0, a, by]])
    return np.asarray(cv2.warpAffine(
        pyr[lvl], m, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_WRAP,
    ), dtype=np.uint8)  # fmt: skip


def _colour(rng: np.random.Generator, strength: float) -> NDArray[np.float32]:
    """A random 3x3 colour mix near a tinted identity (recolours a photograph)."""
    tint = rng.uniform(0.55, 1.25, 3)
    mix = np.diag(tint) + rng.normal(0.0, strength, (3, 3))
    return mix.astype(np.float32)


def _word(rng: np.random.Generator) -> str:
    n = int(rng.integers(2, 4))
    return "".join(SYLLABLES[int(i)] for i in rng.integers(0, len(SYLLABLES), n))


def _put_text(
    img: U8,
    text: str,
    box: tuple[float, float, float, float],
    colour: tuple[int, int, int],
    font: int,
) -> None:
    """Draw `text` as large as fits in box (x0, y0, x1, y1, texels), centred."""
    x0, y0, x1, y1 = box
    (tw, th), base = cv2.getTextSize(text, font, 1.0, 1)
    scale = min((x1 - x0) * 0.9 / max(tw, 1), (y1 - y0) * 0.7 / max(th + base, 1))
    if scale * th < 3:
        return
    thick = max(1, round(scale * 1.8))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    org = (round((x0 + x1 - tw) / 2), round((y0 + y1 + th) / 2))
    cv2.putText(img, text, org, font, scale, colour, thick, cv2.LINE_AA)


def _rgb(rng: np.random.Generator, lo: int = 0, hi: int = 256) -> tuple[int, int, int]:
    r, g, b = (int(v) for v in rng.integers(lo, hi, 3))
    return r, g, b


def paint_facade(
    seed: tuple[int, ...], width_m: float, height_m: float, front: bool, urban: bool, level: int
) -> U8:
    """The RGB texture of one facade at resolution `level` (deterministic in `seed`)."""
    rng = np.random.default_rng(list(seed))
    ppm = TEXELS_PER_M / 2**level
    limit = MAX_TEXELS / 2**level
    ppm_x = min(ppm, limit / width_m)
    ppm_y = min(ppm, limit / height_m)
    tw, th = max(4, round(width_m * ppm_x)), max(4, round(height_m * ppm_y))
    sx, sy = tw / width_m, th / height_m  # texels per metre, exactly

    def px(xm: float, ym: float) -> tuple[int, int]:
        """Metres from the facade's top-left corner to texel coordinates."""
        return round(xm * sx), round(ym * sy)

    # The wall: two photographs blended, each at its own scale and offset, then recoloured.
    photos = WALL_PHOTOS if not front or rng.random() < 0.5 else PHOTOS
    layers = []
    for _ in range(2):
        name = photos[int(rng.integers(len(photos)))]
        scale = float(rng.uniform(14.0, 70.0))
        offset = (float(rng.uniform(0, 2000)), float(rng.uniform(0, 2000)))
        layers.append(_photo_crop(name, scale, offset, ppm_x, (tw, th)))
    alpha = float(rng.uniform(0.35, 0.65))
    wall = np.asarray(
        cv2.addWeighted(layers[0], alpha, layers[1], 1.0 - alpha, 0.0), dtype=np.uint8
    )
    contrast = float(rng.uniform(0.45, 0.95)) if front else float(rng.uniform(0.3, 0.6))
    mix = _colour(rng, 0.12) * contrast
    mean = np.array(cv2.mean(wall)[:3])
    offset_rgb = rng.uniform(60, 190, 3) - mix @ mean
    affine = np.hstack([mix, offset_rgb[:, None]]).astype(np.float32)
    wall = np.asarray(cv2.transform(wall, affine), dtype=np.uint8)

    # Windows: floors of 3.2 m; urban street fronts keep the ground floor for the shop.
    ground = 4.0 if front and urban else 0.0
    win_w, win_h = float(rng.uniform(0.9, 1.8)), float(rng.uniform(1.2, 1.9))
    pitch = win_w + float(rng.uniform(0.9, 2.2))
    frame = _rgb(rng, 20, 240)
    glass = rng.integers(10, 90, 3)
    n_cols = max(1, int((width_m - 1.0) // pitch))
    margin = (width_m - n_cols * pitch) / 2 + (pitch - win_w) / 2
    n_floors = int((height_m - ground - 0.3) // FLOOR_M) if front or rng.random() < 0.4 else 0
    bar = max(1, round(0.06 * sx))
    for f in range(n_floors):
        top = 0.3 + f * FLOOR_M + (FLOOR_M - win_h) * 0.45  # metres below the roofline
        for c in range(n_cols):
            lit, blind, keep = rng.random(3)
            tone = rng.integers(-10, 40, 3) + (glass if lit < 0.8 else 130)
            curtain = _rgb(rng, 150, 250)
            if not front and keep < 0.5:
                continue
            x = margin + c * pitch
            cv2.rectangle(
                wall, px(x - 0.1, top - 0.1), px(x + win_w + 0.1, top + win_h + 0.1), frame, -1
            )
            cv2.rectangle(wall, px(x, top), px(x + win_w, top + win_h), _tup(tone), -1)
            if blind < 0.35:
                cv2.rectangle(
                    wall, px(x, top), px(x + win_w, top + win_h * blind / 0.35), curtain, -1
                )
            cv2.line(wall, px(x + win_w / 2, top), px(x + win_w / 2, top + win_h), frame, bar)

    if front and urban:
        _shopfront(rng, wall, width_m, height_m, px)
    elif front:
        door_x = float(rng.uniform(1.0, max(1.1, width_m - 2.2)))
        number = str(int(rng.integers(1, 300)))
        cv2.rectangle(
            wall, px(door_x, height_m - 2.1), px(door_x + 1.0, height_m), _rgb(rng, 30, 160), -1
        )
        plate = (*px(door_x + 1.2, height_m - 2.4), *px(door_x + 2.0, height_m - 1.8))
        _put_text(wall, number, plate, (250, 250, 250), cv2.FONT_HERSHEY_SIMPLEX)
    return wall


def _tup(v: NDArray[np.int64]) -> tuple[int, int, int]:
    r, g, b = (int(c) for c in np.clip(v, 0, 255))
    return r, g, b


def _shopfront(
    rng: np.random.Generator,
    wall: U8,
    width_m: float,
    base: float,
    px: Callable[[float, float], tuple[int, int]],
) -> None:
    """Ground floor of a street front: a sign with words, shop windows, posters, doors.

    Random draws never depend on texel sizes, so every level paints the same design.
    """
    sign_w = width_m * float(rng.uniform(0.55, 0.95))
    sign_x = float(rng.uniform(0.0, width_m - sign_w))
    board = rng.integers(0, 256, 3)
    font = FONTS[int(rng.integers(len(FONTS)))]
    text = _word(rng) + (f" {int(rng.integers(1, 99))}" if rng.random() < 0.6 else "")
    x0, y0 = px(sign_x, base - 4.0)
    x1, y1 = px(sign_x + sign_w, base - 3.2)
    cv2.rectangle(wall, (x0, y0), (x1, y1), _tup(board), -1)
    _put_text(wall, text, (x0, y0, x1, y1), _tup(255 - board), font)
    x = 0.4
    while x + 1.5 < width_m:
        w = min(float(rng.uniform(1.5, 3.5)), width_m - x - 0.3)
        door, poster = rng.random(2)
        number = str(int(rng.integers(1, 250)))
        pane = _rgb(rng, 10, 70)
        name = PHOTOS[int(rng.integers(len(PHOTOS)))]
        scale, ox, oy = rng.uniform(60, 250), rng.uniform(0, 300), rng.uniform(0, 300)
        if door < 0.3:
            cv2.rectangle(wall, px(x, base - 2.4), px(x + 1.1, base), pane, -1)
            plate = (*px(x + 0.1, base - 3.0), *px(x + 1.0, base - 2.5))
            _put_text(wall, number, plate, (240, 240, 240), cv2.FONT_HERSHEY_SIMPLEX)
            x += 1.6
            continue
        a, b = px(x, base - 3.0), px(x + w, base - 0.5)
        cv2.rectangle(wall, a, b, pane, -1)
        pw, ph = b[0] - a[0] - 4, b[1] - a[1] - 4
        if poster < 0.6 and pw > 2 and ph > 2:  # a poster behind the glass
            crop = _photo_crop(
                name, float(scale), (float(ox), float(oy)), (b[0] - a[0]) / w, (pw, ph)
            )
            wall[a[1] + 2 : a[1] + 2 + ph, a[0] + 2 : a[0] + 2 + pw] = crop
        x += w + 0.5


class TextureCache:
    """Least-recently-used facade textures, bounded in bytes (a worker renders neighbours)."""

    def __init__(self, budget_bytes: int = 384 << 20) -> None:
        self.budget = budget_bytes
        self.used = 0
        self.items: OrderedDict[tuple[tuple[int, ...], int, float, float], U8] = OrderedDict()

    def get(
        self,
        seed: tuple[int, ...],
        width_m: float,
        height_m: float,
        front: bool,
        urban: bool,
        level: int,
    ) -> U8:
        key = (seed, level, width_m, height_m)
        tex = self.items.get(key)
        if tex is not None:
            self.items.move_to_end(key)
            return tex
        tex = paint_facade(seed, width_m, height_m, front, urban, level)
        self.items[key] = tex
        self.used += tex.nbytes
        while self.used > self.budget and len(self.items) > 1:
            _, old = self.items.popitem(last=False)
            self.used -= old.nbytes
        return tex
