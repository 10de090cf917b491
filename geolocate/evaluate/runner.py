"""Localize every query of a set against a collection and record what happened.

One :class:`~geolocate.query.pipeline.Localizer` serves the whole run (one per query
process with ``workers``), so each cell index is loaded once there (within the memory
budget). A query that fails (unreadable photo, no features)
is recorded with its reason and counts as a miss; the run goes on.
"""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, text

from geolocate.database import make_engine, parse_url
from geolocate.errors import GeolocateError, RejectedItem
from geolocate.evaluate import ablation
from geolocate.evaluate.metrics import WGS84, Hit, Outcome, Summary, metres, summarize
from geolocate.evaluate.truth import QueryCase
from geolocate.parallel import Pool
from geolocate.query import prior as priors
from geolocate.query.pipeline import Localizer, QueryOptions, QueryResult

MAX_DRAWN_PAIRS = 200


@dataclass(frozen=True)
class EvalOptions:
    within_m: float = 80.0
    ks: tuple[int, ...] = (1, 5, 10, 20, 50)
    prior_radius_m: float | None = None  # truth:R: a simulated GPS fix of accuracy R
    seed: int = 0
    ablate: bool = False
    cell_set_id: int | None = None  # None: the collection's current set
    query: QueryOptions = field(default_factory=QueryOptions)
    # Query processes. Each loads the cell indexes it meets (memory_budget apiece), and
    # the latencies measured then include the competition for cores.
    workers: int = 1

    @property
    def prior_label(self) -> str:
        return "none" if self.prior_radius_m is None else f"truth:{self.prior_radius_m:g}"


@dataclass
class Evaluation:
    outcomes: list[Outcome]
    summary: Summary
    ablation: dict[str, dict[str, Any]] | None  # stage -> {recall, precision}
    cell_set_id: int


def simulated_prior(case: QueryCase, radius_m: float, seed: int, ordinal: int) -> priors.Prior:
    """A circle of ``radius_m`` whose centre is uniform within ``radius_m`` of the truth.

    Seeded per query (seed, ordinal), so a query gets the same prior in every run with that
    seed, whatever else the run holds.
    """
    rng = np.random.default_rng([seed, ordinal])
    distance = radius_m * math.sqrt(rng.random())  # uniform over the disc, not the radius
    azimuth = rng.uniform(0.0, 360.0)
    lon, lat, _ = WGS84.fwd(case.lon, case.lat, azimuth, distance)
    return priors.circle(f"{lat:.7f},{lon:.7f},{radius_m:g}")


def evaluate(
    engine: Engine,
    data_dir: Path,
    collection: str,
    cases: list[QueryCase],
    options: EvalOptions,
    advance: Callable[[Outcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> Evaluation:
    """Localize each case; ``on_start(n)`` once the collection is known to be ready."""
    top = max(options.ks)
    query_options = QueryOptions(
        top=top,
        match=options.query.match,
        pool=options.query.pool,
        memory_budget=options.query.memory_budget,
    )
    localizer = Localizer(engine, data_dir, collection, query_options, options.cell_set_id)
    set_id = int(localizer.cell_set_id)
    match_ids = _match_ids(engine, localizer.collection.id, cases)
    if on_start is not None:
        on_start(len(cases))
    done: dict[int, tuple[Outcome, dict[str, list[Hit]] | None]] = {}
    started = time.perf_counter()
    if options.workers <= 1:
        try:
            for ordinal, case in enumerate(cases):
                done[ordinal] = _one(localizer, ordinal, case, options, match_ids.get(ordinal))
                if advance is not None:
                    advance(done[ordinal][0])
        finally:
            localizer.close()
    else:
        localizer.close()
        url = engine.url.render_as_string(hide_password=False)
        tasks = [(i, c, match_ids.get(i)) for i, c in enumerate(cases)]
        with Pool(options.workers) as pool:
            for ordinal, result in pool.map(
                _task, tasks, url, data_dir, collection, query_options, options, set_id
            ):
                done[ordinal] = result
                if advance is not None:
                    advance(result[0])
    wall = time.perf_counter() - started
    outcomes = [done[i][0] for i in range(len(cases))]
    summary = summarize(
        outcomes, list(options.ks), options.within_m, query_options.pool.unknown_below, wall
    )
    table = None
    if options.ablate:
        table = {}
        for stage in ablation.STAGES:
            staged = [
                o if hits is None else _with_hits(o, hits[stage])
                for o, hits in (done[i] for i in range(len(cases)))
            ]
            st = summarize(staged, list(options.ks), options.within_m, 0.0)
            table[stage] = {
                "recall": {str(k): v for k, v in st.recall.items()},
                "precision": {str(k): v for k, v in st.precision.items()} if st.precision else None,
            }
    return Evaluation(outcomes, summary, table, set_id)


def _one(
    localizer: Localizer,
    ordinal: int,
    case: QueryCase,
    options: EvalOptions,
    ids: set[int] | None,
) -> tuple[Outcome, dict[str, list[Hit]] | None]:
    """One query's outcome, and with ``options.ablate`` its results at each stage."""
    prior = (
        None
        if options.prior_radius_m is None
        else simulated_prior(case, options.prior_radius_m, options.seed, ordinal)
    )
    t = time.perf_counter()
    try:
        if not case.photo.is_file():
            raise RejectedItem("missing", f"{case.photo}: no such photo")
        result = localizer.localize(case.photo, prior)
    except (RejectedItem, GeolocateError) as exc:
        return _failed(case, prior, str(exc), time.perf_counter() - t, bool(ids)), None
    outcome = _outcome(case, prior, result, ids, time.perf_counter() - t)
    stages = None
    if options.ablate:
        top = localizer.options.top
        stages = ablation.stage_hits(result, case, ids, top, localizer.options.pool)
    return outcome, stages


# A query process's Localizer, kept across its tasks so each index is loaded once there.
_worker_localizers: dict[tuple[str, str, int], Localizer] = {}


def _task(
    task: tuple[int, QueryCase, set[int] | None],
    url: str,
    data_dir: Path,
    collection: str,
    query_options: QueryOptions,
    options: EvalOptions,
    set_id: int,
) -> tuple[int, tuple[Outcome, dict[str, list[Hit]] | None]]:
    ordinal, case, ids = task
    key = (url, collection, set_id)
    if key not in _worker_localizers:
        engine = make_engine(parse_url(url))
        _worker_localizers[key] = Localizer(engine, data_dir, collection, query_options, set_id)
    return ordinal, _one(_worker_localizers[key], ordinal, case, options, ids)


def _match_ids(engine: Engine, collection_id: int, cases: list[QueryCase]) -> dict[int, set[int]]:
    """ordinal -> ids of the query's true matches in the catalogue (known matches only)."""
    paths = sorted({p for c in cases if c.matches for p in c.matches})
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT source_path, id FROM images "
                "WHERE collection_id = :c AND source_path = ANY(:p)"
            ),
            {"c": collection_id, "p": paths},
        ).all()
    by_path = {r.source_path: int(r.id) for r in rows}
    return {
        i: {by_path[p] for p in c.matches if p in by_path}
        for i, c in enumerate(cases)
        if c.matches is not None
    }


def _outcome(
    case: QueryCase,
    prior: priors.Prior | None,
    result: QueryResult,
    match_ids: set[int] | None,
    seconds: float,
) -> Outcome:
    hits = [
        ablation.to_hit(i, r.match, r.place, case, match_ids)
        for i, r in enumerate(result.ranked, 1)
    ]
    est = result.estimate
    error_m = None
    if est.lat is not None and est.lon is not None:
        error_m = round(metres(est.lat, est.lon, case.lat, case.lon), 2)
    top_match = None
    if result.ranked:
        m = result.ranked[0].match
        step = max(1, len(m.query_idx) // MAX_DRAWN_PAIRS)
        q = result.query_xy[m.query_idx][::step]
        d = m.db_xy[::step]
        top_match = [
            [round(float(a), 1) for a in (qx, qy, dx, dy)]
            for (qx, qy), (dx, dy) in zip(q, d, strict=True)
        ]
    return Outcome(
        photo=str(case.photo),
        truth_lat=case.lat,
        truth_lon=case.lon,
        prior=prior.describe() if prior else None,
        results=hits,
        est_lat=est.lat,
        est_lon=est.lon,
        error_m=error_m,
        confidence=est.confidence,
        known=est.known,
        seconds=round(seconds, 4),
        n_cells=len(result.cells),
        matches_known=bool(match_ids),
        top_match=top_match,
    )


def _failed(
    case: QueryCase, prior: priors.Prior | None, error: str, seconds: float, matches_known: bool
) -> Outcome:
    return Outcome(
        photo=str(case.photo),
        truth_lat=case.lat,
        truth_lon=case.lon,
        prior=prior.describe() if prior else None,
        results=[],
        est_lat=None,
        est_lon=None,
        error_m=None,
        confidence=0.0,
        known=False,
        seconds=round(seconds, 4),
        n_cells=0,
        matches_known=matches_known,
        error=error,
    )


def _with_hits(outcome: Outcome, hits: list[Hit]) -> Outcome:
    return Outcome(**{**outcome.__dict__, "results": hits})
