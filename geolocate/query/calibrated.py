"""The calibrated confidence: an estimated probability that the answer is within X m.

`geolocate calibrate` queries the collection's own photos (each with itself and its
near-duplicates left out), records the features below for each answer and whether it
landed within X m, and fits a logistic regression on them (:mod:`geolocate.calibrate`).
A query then reads the same features off its answer: the model gives ``confidence``, and
``known`` is that confidence at or above the threshold chosen on the calibration sample
for a target precision. Logistic regression is monotone in each feature, few-parameter
and easy to inspect (``geolocate calibrate --json`` prints its weights).

The features are chosen to be the same whatever ``top`` the caller keeps: the best
result's and the best rival's inliers are exact under the verification's stop rule, and
the count of agreeing results is capped below ``top``.
"""

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from geolocate.query.pool import Estimate, PoolParams, Ranked

FEATURES = ("top", "rival", "margin", "agree", "share", "spread", "cells")
"""log1p(top inliers), log1p(best rival's inliers), (top - rival) / top, results agreeing
with the top one (at most AGREE_CAP), the share of query features that are the top
result's inliers, the spread of those inliers over the query image (their standard
deviation over that of all query features, x and y geometric mean), log1p(cells searched)."""

AGREE_CAP = 5


@dataclass(frozen=True)
class Calibration:
    """A fitted model of one collection, as stored in the ``calibrations`` table."""

    version: int
    within_m: float  # what "right" meant
    target_precision: float
    threshold: float  # known: confidence >= threshold
    features: list[str]
    mean: list[float]  # standardization of each feature
    scale: list[float]
    coef: list[float]
    intercept: float

    def probability(self, answer: dict[str, float]) -> float:
        x = (np.array([answer[f] for f in self.features]) - self.mean) / self.scale
        z = float(x @ np.asarray(self.coef) + self.intercept)
        return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z))))

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Calibration":
        return cls(**data)


def answer_features(
    ranked: list[Ranked], query: np.ndarray, cells: list[int], params: PoolParams
) -> dict[str, float]:
    """What the answer offers (see :data:`FEATURES`); empty without any result."""
    if not ranked:
        return {}
    top = ranked[0]

    def metres(r: Ranked) -> float:
        return math.hypot(r.place.x - top.place.x, r.place.y - top.place.y)

    agree = sum(1 for r in ranked[1:] if metres(r) <= params.consistent_m)
    rival = max((r.inliers for r in ranked if metres(r) > params.consistent_m), default=0)
    xy = np.stack([query["x"], query["y"]], axis=1).astype(float)
    spread = 0.0
    if len(top.match.query_idx) > 1:
        ours = xy[top.match.query_idx].std(axis=0)
        every = np.maximum(xy.std(axis=0), 1e-9)
        spread = float(math.sqrt(max(0.0, float(np.prod(ours / every)))))
    return {
        "top": math.log1p(top.inliers),
        "rival": math.log1p(rival),
        "margin": (top.inliers - rival) / top.inliers,
        "agree": float(min(agree, AGREE_CAP)),
        "share": top.inliers / max(1, len(query)),
        "spread": spread,
        "cells": math.log1p(len(cells)),
    }


def apply(est: Estimate, answer: dict[str, float], model: Calibration) -> Estimate:
    """``est`` with the calibrated confidence (today's curve kept as ``curve``)."""
    if not answer or est.lat is None:
        return replace(est, confidence=0.0, known=False, curve=est.confidence, calibrated=True)
    p = round(model.probability(answer), 4)
    return replace(
        est, confidence=p, known=p >= model.threshold, curve=est.confidence, calibrated=True
    )
