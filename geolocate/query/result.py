"""What a query is asked (:class:`QueryOptions`) and what it answers (:class:`QueryResult`)."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from geolocate.catalogue.images import Place
from geolocate.query.match import CellStats, ImageMatch, MatchParams
from geolocate.query.pool import Estimate, PoolParams, Ranked
from geolocate.query.searchers import SearchOptions, Traffic
from geolocate.words import plural

DEFAULT_MEMORY_BUDGET = 4 << 30


VERIFY = ("pooled", "per-cell")


@dataclass(frozen=True)
class QueryOptions:
    top: int = 10
    match: MatchParams = field(default_factory=MatchParams)
    pool: PoolParams = field(default_factory=PoolParams)
    memory_budget: int = DEFAULT_MEMORY_BUDGET
    # pooled: candidates pooled across cells, each image verified once, best-voted first,
    # stopping when the rest cannot change the answer (:mod:`geolocate.query.verify`);
    # per-cell: the paper's order, every cell verifies its own candidates, then pooling.
    verify: str = "pooled"
    exhaustive: bool = False  # pooled: verify every candidate, in the prior or not
    # The collection's calibrated confidence (`geolocate calibrate`) where it has one;
    # false: today's curve (the calibration itself, which records the answers' features).
    calibrated: bool = True
    threads: int = 0  # for kNN and RANSAC within one query (0: all cores)
    # SIFT settings of the query photo; None: the collection's query defaults (`collections
    # set --query-max-features/--query-max-side`), else its database's feature_params.
    max_features: int | None = None
    max_side: int | None = None
    # An upright collection's query that finds nothing known: once more with the rotation
    # filter relative to each pair (a photo turned without an EXIF orientation).
    rotated_retry: bool = False
    search: SearchOptions = field(default_factory=SearchOptions)  # placement and engine


@dataclass
class QueryResult:
    photo: str
    prior: str | None
    n_features: int
    cells: list[int]
    ranked: list[Ranked]
    estimate: Estimate
    timings: dict[str, float]
    cell_stats: dict[int, CellStats]
    notes: list[str]
    query_xy: np.ndarray
    # Every cell's best-voted images, every verified image (prior or not, with the cells
    # that offered it) and where each is: what the evaluation's ablation re-ranks (single
    # cell, votes only, no post-filter) without matching again.
    per_cell: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    verified: dict[int, tuple[ImageMatch, list[int]]] = field(default_factory=dict)
    places: dict[int, Place] = field(default_factory=dict)
    placement: str = "cells"
    ransac_runs: int = 0  # images verified (one fundamental-matrix RANSAC each)
    traffic: Traffic = field(default_factory=Traffic)  # what the search cost the engine
    answer: dict[str, float] = field(default_factory=dict)  # what the calibrated score reads

    def __repr__(self) -> str:  # the arrays it holds would print for pages
        est = self.estimate
        where = "no estimate" if est.lat is None else f"{est.lat:.6f}, {est.lon:.6f}"
        top = self.ranked[0] if self.ranked else None
        best = f", best {Path(top.place.path).name} ({top.inliers} inliers)" if top else ""
        return (
            f"<QueryResult {Path(self.photo).name}: {where}, confidence {est.confidence:.2f}"
            f"{'' if est.known else ' (unknown)'}; {len(self.ranked)} results{best}; "
            f"{plural(len(self.cells), 'cell')} searched in {self.timings.get('total', 0.0):.2f} s"
            f"{f'; {len(self.notes)} notes' if self.notes else ''}>"
        )

    def as_dict(self, explain: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "photo": self.photo,
            "prior": self.prior,
            "estimate": {
                "lat": self.estimate.lat,
                "lon": self.estimate.lon,
                "confidence": self.estimate.confidence,
                "known": self.estimate.known,
                "calibrated": self.estimate.calibrated,
            },
            "results": [
                {
                    "rank": i + 1,
                    "image_id": r.image_id,
                    "path": r.place.path,
                    "lat": r.place.lat,
                    "lon": r.place.lon,
                    "score": r.inliers,
                    "votes": r.votes,
                    "cells": r.cells,
                }
                for i, r in enumerate(self.ranked)
            ],
            "notes": self.notes,
        }
        if explain:
            out["explain"] = {
                "features": self.n_features,
                "cells_searched": self.cells,
                "seconds": {k: round(v, 4) for k, v in self.timings.items()},
                "per_cell": {
                    str(c): {
                        "correspondences": s.correspondences,
                        "after_distance": s.after_distance,
                        "after_rotation": s.after_rotation,
                        "verified": s.candidates,
                    }
                    for c, s in self.cell_stats.items()
                },
                "ransac_runs": self.ransac_runs,
                "search": {
                    "placement": self.placement,
                    "feature_copies": self.traffic.feature_copies,
                    "bytes_shipped": self.traffic.bytes_shipped,
                    "indexes": self.traffic.indexes,
                    "leaves_per_feature": round(self.traffic.mean_leaves, 3),
                    "cpu_seconds": round(self.traffic.cpu_s, 4),
                },
                "margin": self.estimate.margin,
                "strength": self.estimate.strength,
                "curve_confidence": self.estimate.curve,
                "answer_features": self.answer,
            }
        return out
