"""The per-descriptor rows of an index (image id, keypoint) in 6 bytes instead of 20.

Matching reads ``rows[nn]`` as :data:`ROW_DTYPE` records (image id, x, y, angle); an
index keeps, per descriptor, only its keypoint as uint16 fixed point, and the image ids
as runs (first row, image id): the rows of an index come image by image (gather's
order), so a run costs 8 bytes per image, not per feature. Only the rows a search returns
are decoded. The fixed point loses nothing matching can see: x and y in steps of
``xy_step`` pixels (a power of two: 1/64 px for photos up to 1024 px, recorded in the
manifest), the angle in steps of 2π/65536 rad (1e-4 rad), against a 1.5 px RANSAC
threshold and a 0.2 rad rotation filter. Rows in any order still work; they only take
more runs.
"""

import math
from typing import Any

import numpy as np

# What builders give and matching reads.
ROW_DTYPE = np.dtype([("image_id", "<i8"), ("x", "<f4"), ("y", "<f4"), ("angle", "<f4")])
# What an index keeps: rows.npy (per descriptor) and runs.npy (per run of one image).
STORED_ROW_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("angle", "<u2")])
RUN_DTYPE = np.dtype([("start", "<i4"), ("image_id", "<i4")])
ANGLE_STEP = 2 * math.pi / 65536


def xy_step(rows: np.ndarray) -> float:
    """The finest power-of-two step (pixels) that holds every keypoint in 16 bits."""
    top = float(max(rows["x"].max(initial=0.0), rows["y"].max(initial=0.0), 1.0))
    return 2.0 ** math.ceil(math.log2(top * 65536 / 65535)) / 65536


def encode(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Rows as stored, their image runs, and what decoding needs (for the manifest)."""
    if rows.dtype != ROW_DTYPE:
        raise TypeError("rows must be ROW_DTYPE records, one per descriptor")
    if len(rows) >= 2**31:
        raise ValueError("an index holds fewer than 2**31 descriptors")
    ids = rows["image_id"]
    if len(rows) and (ids.min() < 0 or ids.max() >= 2**31):
        raise ValueError("image ids must fit in 31 bits")
    if len(rows) and min(rows["x"].min(), rows["y"].min()) < 0:
        raise ValueError("keypoints must lie at x, y >= 0")
    step = xy_step(rows)
    out = np.empty(len(rows), STORED_ROW_DTYPE)
    out["x"] = np.rint(rows["x"] / step)
    out["y"] = np.rint(rows["y"] / step)
    out["angle"] = np.rint(np.mod(rows["angle"], 2 * math.pi) / ANGLE_STEP).astype(np.int64) % 65536
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.zeros(0, int)
    runs = np.empty(len(starts), RUN_DTYPE)
    runs["start"] = starts
    runs["image_id"] = ids[starts]
    return out, runs, {"xy_step": step}


class Rows:
    """Stored rows that read as ROW_DTYPE: ``rows[indices]`` decodes just those."""

    def __init__(self, stored: np.ndarray, runs: np.ndarray, xy_step: float) -> None:
        self.stored = stored
        self.runs = runs
        self.xy_step = xy_step

    def __len__(self) -> int:
        return len(self.stored)

    @property
    def nbytes(self) -> int:
        return int(self.stored.nbytes + self.runs.nbytes)

    def __getitem__(self, key: Any) -> np.ndarray:
        if isinstance(key, str):  # a whole column, as a structured array reads it
            return self[:][key]
        if isinstance(key, np.ndarray) and key.dtype.kind in "iu":
            at = np.where(key < 0, key + len(self), key)  # as numpy reads -1: the last row
        else:
            at = np.arange(len(self))[key]
        part = self.stored[at]
        out = np.empty(part.shape, ROW_DTYPE)
        run = np.searchsorted(self.runs["start"], at, side="right") - 1
        out["image_id"] = self.runs["image_id"][run]
        out["x"] = part["x"] * np.float32(self.xy_step)
        out["y"] = part["y"] * np.float32(self.xy_step)
        out["angle"] = part["angle"] * np.float32(ANGLE_STEP)
        return out

    def decoded(self) -> np.ndarray:
        return self[:]
