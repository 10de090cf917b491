"""Localize photos against a collection: cells of the prior → per-cell matching → pooling.

A :class:`Localizer` holds the collection's settings and an LRU cache of loaded cell
indexes, so a batch of queries loads each index once (within the memory budget).
"""

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import Connection

from geolocate.catalogue import calibrations, cellsets, collections, images
from geolocate.catalogue.images import Place
from geolocate.errors import InvalidOption, NotReady, RejectedItem
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.parallel import workers_or_all
from geolocate.query import calibrated
from geolocate.query import notes as prior_notes
from geolocate.query.match import CellStats, CellVotes, ImageMatch, MatchParams, verify
from geolocate.query.pool import Estimate, PoolParams, Ranked, estimate, pool, rank
from geolocate.query.prior import Prior
from geolocate.query.searchers import SearchOptions, Traffic, open_searcher
from geolocate.query.verify import StopRule, pool_candidates, verify_pooled
from geolocate.words import plural
from geolocate.workspace import Workspace

DEFAULT_MEMORY_BUDGET = 4 << 30
T = TypeVar("T")
R = TypeVar("R")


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


class Localizer:
    """Queries one collection; keeps loaded cell indexes between queries.

    ``cell_set_id`` picks a cell set other than the collection's current one (the
    evaluation's baseline schemes); its cells are selected by the same spatial test.
    """

    def __init__(
        self, ws: Workspace, options: QueryOptions, cell_set_id: int | None = None
    ) -> None:
        self.ws = ws
        self.engine = ws.engine
        self.data_dir = ws.data_dir
        self.by_cells = options.search.placement == "cells"
        with ws.engine.connect() as conn:
            self.collection = collections.require(conn, ws.collection)
            self.collection.require_features()
            self.cell_set_id = self._check_cells(conn, cell_set_id) if self.by_cells else None
            self.extent = collections.extent(conn, self.collection)
            stored = calibrations.latest(conn, self.collection.id)
        self.calibration = None if stored is None else calibrated.Calibration.from_dict(stored)
        if options.match.upright is None:  # the collection's setting (collections set)
            match = dataclasses.replace(options.match, upright=self.collection.upright)
            options = dataclasses.replace(options, match=match)
        self.options = options
        self.max_side = self.collection.max_side
        self.max_features = self.collection.max_features
        if options.verify not in VERIFY:
            raise InvalidOption("verify", options.verify, f"must be one of {', '.join(VERIFY)}")
        self._stack = ExitStack()
        self.searcher = open_searcher(
            ws,
            self.collection.id,
            options.search,
            options.match,
            options.memory_budget,
            self._stack,
        )
        threads = workers_or_all(options.threads)
        self._threads = ThreadPoolExecutor(threads) if threads > 1 else None
        self._ransac_runs = 0

    def localize(
        self, photo: Path, prior: Prior | None = None, exclude: frozenset[int] = frozenset()
    ) -> QueryResult:
        """Where ``photo`` was taken; database images in ``exclude`` are never candidates."""
        t = time.perf_counter()
        query = extract(load_gray(photo, self.max_side).gray, self.max_features)
        if len(query) == 0:
            raise RejectedItem("no-features", f"{photo}: SIFT finds no features in it")
        return self.localize_features(
            query, str(photo), prior, exclude, {"features": time.perf_counter() - t}
        )

    def localize_features(
        self,
        query: np.ndarray,
        photo: str,
        prior: Prior | None = None,
        exclude: frozenset[int] = frozenset(),
        timings: dict[str, float] | None = None,
    ) -> QueryResult:
        """Localize features already extracted (FEATURE_DTYPE, the collection's settings):
        a database image's stored ones, for the calibration."""
        timings = dict(timings or {})
        notes: list[str] = []
        t = time.perf_counter()
        cells, missing = self._cells(prior) if self.by_cells else ([], [])
        timings["cells"] = time.perf_counter() - t
        if missing:
            shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
            notes.append(
                f"{len(missing)} of {len(cells) + len(missing)} cells to search have no index "
                f"and were not searched ({shown}): build them with `geolocate index build`"
            )
        elif not cells and prior is not None and self.cell_set_id is not None:
            with self.engine.connect() as conn:
                notes.append(prior_notes.no_cell(conn, self.cell_set_id, self.ws.collection, prior))
        if warning := prior_notes.swapped(prior, self.extent, self.ws.collection):
            notes.append(warning)

        t = time.perf_counter()
        searched, traffic = self.searcher.votes(query, cells, notes, self._map, exclude)
        load_s = getattr(self.searcher, "load_s", 0.0)
        timings["load"] = load_s
        timings["match"] = time.perf_counter() - t - load_s

        t = time.perf_counter()
        if self.options.verify == "per-cell":
            verified = pool(self._verify_per_cell(query, searched), self.options.pool)
            self._ransac_runs = sum(len(v.candidates) for v in searched.values())
            places = self._places(sorted(verified), prior)
        else:
            verified, places = self._verify_pooled(query, searched, prior)
        timings["verify"] = time.perf_counter() - t

        t = time.perf_counter()
        ranked = rank(verified, places)
        est = estimate(ranked, self.options.pool)
        answer = calibrated.answer_features(ranked, query, cells, self.options.pool)
        if self.calibration is not None and self.options.calibrated:
            est = calibrated.apply(est, answer, self.calibration)
        timings["pool"] = time.perf_counter() - t
        timings["total"] = sum(timings.values())
        stats = {c: v.stats for c, v in searched.items()}
        return QueryResult(
            photo=photo,
            prior=prior.describe() if prior else None,
            n_features=len(query),
            cells=cells,
            ranked=ranked[: self.options.top],
            estimate=est,
            timings=timings,
            cell_stats=stats,
            notes=notes,
            query_xy=np.stack([query["x"], query["y"]], axis=1),
            per_cell={c: v.candidates for c, v in searched.items()},
            ransac_runs=self._ransac_runs,
            verified=verified,
            places=places,
            answer=answer,
            placement=self.options.search.placement,
            traffic=traffic,
        )

    def _map(self, fn: Callable[[T], R], items: list[T]) -> list[R]:
        """``fn`` over ``items`` on the query's threads (FLANN and OpenCV release the GIL)."""
        if self._threads is None or len(items) < 2:
            return [fn(item) for item in items]
        return list(self._threads.map(fn, items))

    def _verify_per_cell(
        self, query: np.ndarray, searched: dict[int, CellVotes]
    ) -> dict[int, list[ImageMatch]]:
        params = self.options.match
        cells = list(searched)
        found = self._map(
            lambda c: verify(query, searched[c].corr, searched[c].candidates, params), cells
        )
        return dict(zip(cells, found, strict=True))

    def _verify_pooled(
        self, query: np.ndarray, searched: dict[int, CellVotes], prior: Prior | None
    ) -> tuple[dict[int, tuple[ImageMatch, list[int]]], dict[int, Place]]:
        pooled = pool_candidates(searched)
        worth = [c for c in pooled if c.votes >= self.options.pool.min_inliers]
        places = self._places(sorted(c.image_id for c in worth), prior)
        rule = StopRule(
            top=self.options.top,
            min_inliers=self.options.pool.min_inliers,
            consistent_m=self.options.pool.consistent_m,
            exhaustive=self.options.exhaustive,
        )
        done, self._ransac_runs = verify_pooled(
            query, worth, searched, places, self.options.match, rule, self._map
        )
        return {m.image_id: (m, c.cells) for c, m in done}, places

    def _check_cells(self, conn: Connection, cell_set_id: int | None) -> int:
        """The cell set to search; NotReady while it has no cells or no index."""
        cell_set = cellsets.get(conn, self.collection, cell_set_id)
        cells = [cell for cell, _ in cellsets.cells(conn, cell_set.id)]
        if not cells:
            raise NotReady(
                f"collection {self.ws.collection!r} has no cells",
                step="cells build",
                collection=self.ws.collection,
            )
        if not cellsets.indexed(conn, cells):
            raise NotReady(
                f"collection {self.ws.collection!r} has no cell indexes",
                step="index build",
                collection=self.ws.collection,
            )
        return cell_set.id

    def _cells(self, prior: Prior | None) -> tuple[list[int], list[int]]:
        """(indexed, not indexed) cells of the set that intersect the prior (all of them
        without one), through ``cells_for_prior``."""
        assert self.cell_set_id is not None
        with self.engine.connect() as conn:
            found = cellsets.cells_for_prior(
                conn,
                self.cell_set_id,
                prior.geojson if prior else None,
                prior.radius_m if prior else 0.0,
            )
            indexed = cellsets.indexed(conn, found)
        return [c for c in found if c in indexed], [c for c in found if c not in indexed]

    def _places(self, image_ids: list[int], prior: Prior | None) -> dict[int, Place]:
        with self.engine.connect() as conn:
            return images.places(
                conn,
                image_ids,
                self.collection.srid,
                prior.geojson if prior else None,
                prior.radius_m if prior else 0.0,
            )

    @property
    def retries(self) -> list[str]:
        """Searches the cluster ran again because the worker holding them died."""
        executor = getattr(self.searcher, "executor", None)
        return [str(r) for r in executor.retries] if executor is not None else []

    def __enter__(self) -> "Localizer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()  # the searcher: its cache, or its executor (a LocalCluster ends)
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None
