"""How well a confidence forecasts being right: reliability bins, ECE, a precision threshold.

A confidence c is calibrated when, of the answers given confidence about c, a share of
about c is right. The reliability diagram bins the answers by confidence and shows the
observed share in each bin; the expected calibration error (ECE) is the bins' mean gap
between confidence and observed share, weighted by how many answers each holds.
"""

from dataclasses import dataclass

import numpy as np

BINS = 10
NEVER = 1.01
"""A threshold no confidence reaches (stored as JSON, so not infinity)."""


@dataclass(frozen=True)
class Bin:
    low: float
    high: float
    n: int
    mean_confidence: float | None
    observed: float | None  # share right


def reliability(confidence: list[float], right: list[bool], bins: int = BINS) -> list[Bin]:
    """Equal-width bins over [0, 1]; a confidence of 1 falls in the last."""
    c = np.asarray(confidence, dtype=float)
    y = np.asarray(right, dtype=float)
    which = np.minimum((c * bins).astype(int), bins - 1)
    out = []
    for b in range(bins):
        sel = which == b
        n = int(sel.sum())
        out.append(
            Bin(
                b / bins,
                (b + 1) / bins,
                n,
                float(c[sel].mean()) if n else None,
                float(y[sel].mean()) if n else None,
            )
        )
    return out


def ece(confidence: list[float], right: list[bool], bins: int = BINS) -> float | None:
    """Expected calibration error; None without any answer."""
    if not confidence:
        return None
    found = reliability(confidence, right, bins)
    total = sum(b.n for b in found)
    gap = sum(
        b.n * abs(b.mean_confidence - b.observed)
        for b in found
        if b.mean_confidence is not None and b.observed is not None
    )
    return gap / total


def threshold_for(confidence: list[float], right: list[bool], target: float) -> float:
    """The lowest threshold whose answers (confidence at or above it) are right with a
    share of at least ``target``: the most answers at that precision. :data:`NEVER` when
    no threshold reaches it."""
    order = np.argsort(-np.asarray(confidence, dtype=float), kind="stable")
    c = np.asarray(confidence, dtype=float)[order]
    y = np.asarray(right, dtype=float)[order]
    if len(c) == 0:
        return NEVER
    precision = np.cumsum(y) / np.arange(1, len(y) + 1)
    # Only where the next answer has a lower confidence: a threshold takes ties together.
    last_of_value = np.append(c[1:] < c[:-1], True)
    ok = np.flatnonzero(last_of_value & (precision >= target))
    return float(c[ok[-1]]) if len(ok) else NEVER
