"""Localize photos against a collection: cells of the prior → per-cell matching → pooling.

A :class:`Localizer` holds the collection's settings and an LRU cache of loaded cell
indexes, so a batch of queries loads each index once (within the memory budget).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, text

from geolocate.errors import NotReady, RejectedItem
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index import build as index_build
from geolocate.index.cache import IndexCache
from geolocate.index.flann import IndexParams
from geolocate.index.folder import CorruptIndex, LoadedIndex, Params, params_from_dict
from geolocate.ingest import catalogue
from geolocate.query.match import CellStats, ImageMatch, MatchParams, match_cell
from geolocate.query.pool import Estimate, Place, PoolParams, Ranked, estimate, pool, rank
from geolocate.query.prior import Prior

DEFAULT_MEMORY_BUDGET = 4 << 30


@dataclass(frozen=True)
class QueryOptions:
    top: int = 10
    match: MatchParams = field(default_factory=MatchParams)
    pool: PoolParams = field(default_factory=PoolParams)
    memory_budget: int = DEFAULT_MEMORY_BUDGET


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
    # Every verified candidate of every cell, and where each is: what the evaluation's
    # ablation re-ranks (single cell, votes only, no post-filter) without matching again.
    per_cell: dict[int, list[ImageMatch]] = field(default_factory=dict)
    places: dict[int, Place] = field(default_factory=dict)

    def as_dict(self, explain: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "photo": self.photo,
            "prior": self.prior,
            "estimate": {
                "lat": self.estimate.lat,
                "lon": self.estimate.lon,
                "confidence": self.estimate.confidence,
                "known": self.estimate.known,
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
                "margin": self.estimate.margin,
                "strength": self.estimate.strength,
            }
        return out


class Localizer:
    """Queries one collection; keeps loaded cell indexes between queries.

    ``cell_set_id`` picks a cell set other than the collection's current one (the
    evaluation's baseline schemes); its cells are selected by the same spatial test.
    """

    def __init__(
        self,
        engine: Engine,
        data_dir: Path,
        collection: str,
        options: QueryOptions,
        cell_set_id: int | None = None,
    ) -> None:
        self.engine = engine
        self.data_dir = data_dir
        self.options = options
        with engine.connect() as conn:
            self.collection = catalogue.require_collection(conn, collection)
            params = conn.execute(
                text("SELECT feature_params FROM collections WHERE id = :c"),
                {"c": self.collection.id},
            ).scalar_one()
            self.cell_set_id = (
                cell_set_id
                or conn.execute(
                    text("SELECT current_cell_set(:c)"), {"c": self.collection.id}
                ).scalar_one()
            )
            cells, indexed = conn.execute(
                text(
                    "SELECT count(*), count(x.cell_id) FROM cell_set_cells sc "
                    "JOIN cell_sets s ON s.id = sc.set_id "
                    "LEFT JOIN cell_indexes x ON x.cell_id = sc.cell_id "
                    "WHERE sc.set_id = :s AND s.collection_id = :c"
                ),
                {"s": self.cell_set_id, "c": self.collection.id},
            ).one()
        if not params:
            raise NotReady(
                f"collection {collection!r} has no features yet: run `geolocate ingest` "
                "or `geolocate features extract`"
            )
        if not cells:
            raise NotReady(f"collection {collection!r} has no cells: run `geolocate cells build`")
        if not indexed:
            raise NotReady(
                f"collection {collection!r} has no cell indexes: run `geolocate index build`"
            )
        self.max_side = int(params["max_side"])
        self.max_features = int(params["max_features"])
        self.cache = IndexCache(options.memory_budget)

    def localize(self, photo: Path, prior: Prior | None = None) -> QueryResult:
        timings: dict[str, float] = {}
        notes: list[str] = []
        t = time.perf_counter()
        query = extract(load_gray(photo, self.max_side).gray, self.max_features)
        if len(query) == 0:
            raise RejectedItem("no-features", f"{photo}: SIFT finds no features in it")
        timings["features"] = time.perf_counter() - t

        t = time.perf_counter()
        cells = self._cells(prior)
        timings["cells"] = time.perf_counter() - t
        if not cells:
            notes.append(
                f"the prior ({prior.describe() if prior else ''}) covers no cell of "
                f"collection {self.collection.name!r}: no result"
            )

        per_cell: dict[int, list[ImageMatch]] = {}
        stats: dict[int, CellStats] = {}
        t_load = t_match = 0.0
        for cell_id in cells:
            t = time.perf_counter()
            index = self._index(cell_id, notes)
            t_load += time.perf_counter() - t
            t = time.perf_counter()
            per_cell[cell_id], stats[cell_id] = match_cell(index, query, self.options.match)
            t_match += time.perf_counter() - t
        timings["load"] = t_load
        timings["match_and_verify"] = t_match

        t = time.perf_counter()
        pooled = pool(per_cell, self.options.pool)
        places = self._places(sorted({m.image_id for ms in per_cell.values() for m in ms}), prior)
        ranked = rank(pooled, places)
        est = estimate(ranked, self.options.pool)
        timings["pool"] = time.perf_counter() - t
        timings["total"] = sum(timings.values())
        return QueryResult(
            photo=str(photo),
            prior=prior.describe() if prior else None,
            n_features=len(query),
            cells=cells,
            ranked=ranked[: self.options.top],
            estimate=est,
            timings=timings,
            cell_stats=stats,
            notes=notes,
            query_xy=np.stack([query["x"], query["y"]], axis=1),
            per_cell=per_cell,
            places=places,
        )

    def _index(self, cell_id: int, notes: list[str]) -> LoadedIndex:
        def load() -> LoadedIndex:
            try:
                return index_build.load(self.engine, self.data_dir, cell_id)
            except CorruptIndex as exc:
                # Never use a damaged index: rebuild it from the feature store, then load.
                notes.append(f"cell {cell_id}: {exc}; rebuilt")
                url = self.engine.url.render_as_string(hide_password=False)
                with self.engine.connect() as conn:
                    row = index_build.index_rows(conn, [cell_id]).get(cell_id)
                params: Params = params_from_dict(row.params) if row else IndexParams()
                index_build.build_cell(
                    url, self.data_dir, self.collection.id, cell_id, "damaged", params
                )
                return index_build.load(self.engine, self.data_dir, cell_id)

        return self.cache.get(cell_id, load)

    def _cells(self, prior: Prior | None) -> list[int]:
        """Indexed cells of the set that intersect the prior (all of them without one).

        The test is cells_for_prior's (db/200_cells.sql), on any set: a cell intersects
        the prior when its centre lies within its radius (plus a circle prior's radius) of
        the prior geometry, in metres of the collection's SRID. A circle prior stays a point
        and a radius, so the test is exact for it.
        """
        near = "true"
        params: dict[str, Any] = {"s": self.cell_set_id}
        if prior is not None:
            near = (
                "ST_DWithin(cl.centre, ST_Transform(ST_SetSRID(ST_GeomFromGeoJSON(:g), 4326), "
                ":srid), cl.radius_m + :r)"
            )
            params.update(g=prior.geojson, srid=self.collection.srid, r=prior.radius_m)
        sql = (
            "SELECT cl.id FROM cell_set_cells sc JOIN cells cl ON cl.id = sc.cell_id "
            f"JOIN cell_indexes x ON x.cell_id = cl.id WHERE sc.set_id = :s AND {near} "
            "ORDER BY cl.id"
        )
        with self.engine.connect() as conn:
            return [int(c) for c in conn.execute(text(sql), params).scalars()]

    def _places(self, image_ids: list[int], prior: Prior | None) -> dict[int, Place]:
        if not image_ids:
            return {}
        inside = "true"
        params: dict[str, Any] = {"ids": image_ids}
        if prior is not None:
            inside = (
                "ST_DWithin(i.geom, ST_Transform(ST_SetSRID(ST_GeomFromGeoJSON(:g), 4326), "
                ":srid), :r)"
            )
            params.update(g=prior.geojson, srid=self.collection.srid, r=prior.radius_m)
        with self.engine.connect() as conn:
            rows = conn.execute(
                text(
                    "SELECT i.id, i.source_path, ST_Y(i.geom_wgs84) AS lat, "
                    "ST_X(i.geom_wgs84) AS lon, ST_X(i.geom) AS x, ST_Y(i.geom) AS y, "
                    f"{inside} AS in_prior FROM images i WHERE i.id = ANY(:ids)"
                ),
                params,
            ).all()
        return {
            int(r.id): Place(r.lat, r.lon, r.x, r.y, r.source_path, bool(r.in_prior)) for r in rows
        }

    def close(self) -> None:
        self.cache.clear()
