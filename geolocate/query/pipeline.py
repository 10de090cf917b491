"""Localize photos against a collection: features → cells of the prior → (the coarse
index → the cells of its best images) → search → verify → pool → estimate.

A :class:`Localizer` holds the collection's settings and a searcher
(:mod:`geolocate.query.searchers`: cells in this process with an LRU cache of loaded
indexes, cells on a Dask cluster, or an IKdt/DKdt partition set), so a batch of queries
loads each index once; verification and pooling run here whatever searched. Where the
prior leaves many cells, the coarse index (:mod:`geolocate.index.coarse`) is searched
first, through the same searcher, and only the cells holding its best images are searched
(:mod:`geolocate.query.preselect`).
"""

import copy
import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path
from typing import TypeVar

import numpy as np
from sqlalchemy import Connection

from geolocate.catalogue import calibrations, cellsets, collections, geometry, images
from geolocate.catalogue.images import Place
from geolocate.errors import InvalidOption, NotReady, RejectedItem
from geolocate.index import coarse
from geolocate.parallel import workers_or_all
from geolocate.query import calibrated
from geolocate.query import notes as prior_notes
from geolocate.query.extract import check as check_extraction
from geolocate.query.extract import query_features
from geolocate.query.match import CellVotes, ImageMatch, verify
from geolocate.query.pool import estimate, pool, rank
from geolocate.query.preselect import coarse_features, image_cells, preselect
from geolocate.query.prior import Prior
from geolocate.query.result import DEFAULT_MEMORY_BUDGET as DEFAULT_MEMORY_BUDGET
from geolocate.query.result import VERIFY
from geolocate.query.result import QueryOptions as QueryOptions
from geolocate.query.result import QueryResult as QueryResult
from geolocate.query.searchers import LocalCells, Searcher, open_searcher
from geolocate.query.verify import StopRule, pool_candidates, verify_pooled
from geolocate.workspace import Workspace

T = TypeVar("T")
R = TypeVar("R")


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
        self._stack = ExitStack()  # what close() ends: the collection's use, the searcher
        try:
            self._open(ws, options, cell_set_id)
        except BaseException:
            self._stack.close()
            raise

    def _open(self, ws: Workspace, options: QueryOptions, cell_set_id: int | None) -> None:
        # Held until close(): `collections delete` refuses while this Localizer may query.
        self.collection = self._stack.enter_context(collections.in_use(ws.engine, ws.collection))
        with ws.engine.connect() as conn:
            self.collection.require_features()
            self.cell_set_id = self._check_cells(conn, cell_set_id) if self.by_cells else None
            self.coarse_cell, self.setup_notes = self._coarse(conn, options)
            self.extent = collections.extent(conn, self.collection)
            stored = calibrations.latest(conn, self.collection.id)
        self.calibration = None if stored is None else calibrated.Calibration.from_dict(stored)
        if options.match.upright is None:  # the collection's setting (collections set)
            match = dataclasses.replace(options.match, upright=self.collection.upright)
            options = dataclasses.replace(options, match=match)
        self.options = options
        self.max_side = self.collection.max_side  # the frame of every stored keypoint
        check_extraction(options.max_features, options.max_side)
        self.query_side = options.max_side or self.collection.query_max_side
        self.query_max_features = options.max_features or self.collection.query_max_features
        asymmetric = (self.query_max_features, self.query_side) != (
            self.collection.max_features,
            self.max_side,
        )
        if asymmetric and self.calibration is not None and options.calibrated:
            # The calibration queried stored database features: more query features mean
            # more inliers for right and wrong answers alike, which it never saw.
            self.setup_notes.append(
                f"the calibration of {ws.collection!r} was learned from queries of "
                f"{self.collection.max_features:,} features at {self.max_side:,} px; these "
                f"take {self.query_max_features:,} at {self.query_side:,} px, so its "
                "confidence may read high or low (bench/features.py measures the answers)"
            )
        if options.verify not in VERIFY:
            raise InvalidOption("verify", options.verify, f"must be one of {', '.join(VERIFY)}")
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
        self._image_cells: dict[int, list[int]] | None = None

    def localize(
        self,
        photo: Path,
        prior: Prior | None = None,
        exclude: frozenset[int] = frozenset(),
        top: int | None = None,
    ) -> QueryResult:
        """Where ``photo`` was taken; database images in ``exclude`` are never candidates;
        ``top``: the results to rank (None: the options' own), as `query -k` asks."""
        t = time.perf_counter()
        query = query_features(photo, self.query_side, self.query_max_features, self.max_side)
        if len(query) == 0:
            raise RejectedItem("no-features", f"{photo}: SIFT finds no features in it")
        return self.localize_features(
            query, str(photo), prior, exclude, {"features": time.perf_counter() - t}, top
        )

    def localize_features(
        self,
        query: np.ndarray,
        photo: str,
        prior: Prior | None = None,
        exclude: frozenset[int] = frozenset(),
        timings: dict[str, float] | None = None,
        top: int | None = None,
    ) -> QueryResult:
        """Localize features already extracted (FEATURE_DTYPE, the collection's settings):
        a database image's stored ones, for the calibration.

        With ``rotated_retry``, an upright collection's query that finds nothing known is
        searched once more with the rotation filter relative to each pair (a phone held
        sideways without an EXIF orientation), and that answer kept when it is known."""
        top = self.options.top if top is None else top
        first = self._localize_once(query, photo, self.searcher, prior, exclude, timings, top)
        if not (self.options.rotated_retry and self.options.match.upright) or (
            first.estimate.known
        ):
            return first
        relaxed = copy.copy(self.searcher)  # the same cache or executor, another filter
        relaxed.params = dataclasses.replace(self.options.match, upright=False)
        second = self._localize_once(query, photo, relaxed, prior, exclude, timings, top)
        second.timings["first_pass"] = first.timings["total"]
        if not second.estimate.known:
            first.timings["retry"] = second.timings["total"]
            return first
        second.notes.append(
            "found with the rotation filter relative to each image pair (the photo is "
            "probably turned against the collection's upright photos)"
        )
        return second

    def _localize_once(
        self,
        query: np.ndarray,
        photo: str,
        searcher: Searcher,
        prior: Prior | None,
        exclude: frozenset[int],
        timings: dict[str, float] | None,
        top: int,
    ) -> QueryResult:
        timings = dict(timings or {})
        notes: list[str] = []
        t = time.perf_counter()
        prior = self._valid(prior, notes)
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
        coarse_traffic = None
        if self.coarse_cell is not None and len(cells) >= coarse.MIN_CELLS:
            found, coarse_traffic = searcher.votes(
                coarse_features(query), [self.coarse_cell], notes, self._map, exclude
            )
            cells = preselect(
                found[self.coarse_cell], cells, self._holding(), self.options.match.preselect
            )
            timings["coarse"] = time.perf_counter() - t
            t = time.perf_counter()
        searched, traffic = searcher.votes(query, cells, notes, self._map, exclude)
        timings["load"] = traffic.load_s  # the cells' (the coarse index's is in "coarse")
        timings["match"] = time.perf_counter() - t - traffic.load_s
        if coarse_traffic is not None:
            traffic = traffic.plus(coarse_traffic, len(query))

        t = time.perf_counter()
        if self.options.verify == "per-cell":
            verified = pool(self._verify_per_cell(query, searched), self.options.pool)
            self._ransac_runs = sum(len(v.candidates) for v in searched.values())
            places = self._places(sorted(verified), prior)
        else:
            verified, places = self._verify_pooled(query, searched, prior, top)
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
            ranked=ranked[:top],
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
        self, query: np.ndarray, searched: dict[int, CellVotes], prior: Prior | None, top: int
    ) -> tuple[dict[int, tuple[ImageMatch, list[int]]], dict[int, Place]]:
        pooled = pool_candidates(searched)
        worth = [c for c in pooled if c.votes >= self.options.pool.min_inliers]
        places = self._places(sorted(c.image_id for c in worth), prior)
        rule = StopRule(
            top=top,
            min_inliers=self.options.pool.min_inliers,
            consistent_m=self.options.pool.consistent_m,
            exhaustive=self.options.exhaustive,
        )
        done, self._ransac_runs = verify_pooled(
            query, worth, searched, places, self.options.match, rule, self._map
        )
        return {m.image_id: (m, c.cells) for c, m in done}, places

    def _coarse(self, conn: Connection, options: QueryOptions) -> tuple[int | None, list[str]]:
        """The coarse index's cell to search first (None: search every cell), and a note
        for the user when a collection with many cells has none."""
        if self.cell_set_id is None or options.match.preselect <= 0:
            return None, []
        serving, found = coarse.for_serving(conn, self.collection)
        if serving is not None and found is None and serving.n_cells >= coarse.MIN_CELLS:
            return None, [
                f"collection {self.ws.collection!r} has no coarse index for its cells: a query "
                f"without a prior searches all {serving.n_cells} cells (`geolocate index build "
                f"-c {self.ws.collection}` builds it)"
            ]
        return found, []

    def _holding(self) -> dict[int, list[int]]:
        """image id -> the cells of the searched set that hold it (read once)."""
        if self._image_cells is None:
            assert self.cell_set_id is not None
            with self.engine.connect() as conn:
                cells = [c for c, _ in cellsets.cells(conn, self.cell_set_id)]
                self._image_cells = image_cells(cellsets.member_lists(conn, cells))
        return self._image_cells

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

    def _valid(self, prior: Prior | None, notes: list[str]) -> Prior | None:
        """The prior, or PostGIS's repair of an invalid polygon (with a note saying so)."""
        if prior is None or prior.radius_m > 0:
            return prior  # a circle is a point and a radius: always valid
        with self.engine.connect() as conn:
            fixed = geometry.repaired(conn, prior.geojson, f"the prior ({prior.describe()})")
        if fixed is None:
            return prior
        notes.append(
            f"the prior ({prior.describe()}) is not a valid polygon ({fixed.reason}): searched "
            "the area ST_MakeValid repairs it to (a folded ring's parts, overlapping parts' union)"
        )
        return dataclasses.replace(prior, geojson=fixed.geojson)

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

    def warm(self) -> list[str]:
        """Load and verify every index a query of this collection may search (its cells and
        the coarse index) before the first query; notes on what could not be."""
        if not isinstance(self.searcher, LocalCells):  # a cluster keeps them on its workers
            return ["indexes load where they are searched (on the workers), at first use"]
        assert self.cell_set_id is not None
        with self.engine.connect() as conn:
            cells = [c for c, _ in cellsets.cells(conn, self.cell_set_id)]
            indexed = sorted(cellsets.indexed(conn, cells))
        notes: list[str] = []
        wanted = [*([self.coarse_cell] if self.coarse_cell is not None else []), *indexed]
        resident = self.searcher.warm(wanted, notes)
        if resident < len(wanted):
            notes.append(
                f"{resident} of {len(wanted)} indexes fit the memory budget; the rest load "
                "when a query needs them"
            )
        return notes

    @property
    def retries(self) -> list[str]:
        """Searches the cluster ran again because the worker holding them died."""
        return self.searcher.retries()

    def __enter__(self) -> "Localizer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()  # the searcher: its cache, or its executor (a LocalCluster ends)
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None
