"""Localize every query of a set against a collection and record what happened.

One :class:`~geolocate.query.pipeline.Localizer` serves the whole run (one per query
process with ``workers``), so each cell index is loaded once there (within the memory
budget). A query that fails (unreadable photo, no features)
is recorded with its reason and counts as a miss; the run goes on.
"""

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from geolocate.catalogue import images
from geolocate.errors import ClusterError, GeolocateError, InvalidOption, RejectedItem
from geolocate.evaluate import ablation, forecast
from geolocate.evaluate.metrics import WGS84, Hit, Outcome, Summary, metres, summarize
from geolocate.evaluate.truth import QueryCase
from geolocate.parallel import workers_or_all
from geolocate.progress import Event, Progress, silent
from geolocate.query import prior as priors
from geolocate.query.batch import localize_batch
from geolocate.query.pipeline import Localizer, QueryOptions, QueryResult
from geolocate.workspace import Workspace

TASK = "localizing queries"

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

    def validate(self) -> None:
        if not (self.within_m > 0 and math.isfinite(self.within_m)):
            raise InvalidOption("within_m", self.within_m, "must be a positive number of metres")
        if not self.ks or min(self.ks) < 1:
            raise InvalidOption("ks", ",".join(map(str, self.ks)), "must be positive integers")
        radius = self.prior_radius_m
        if radius is not None and not (radius > 0 and math.isfinite(radius)):
            raise InvalidOption("prior_radius_m", radius, "must be a positive number of metres")
        if self.workers < 1:
            raise InvalidOption("workers", self.workers, "must be at least 1")
        scheduler = self.query.search.scheduler or ""
        if scheduler.startswith("local:") and self.workers > 1:
            raise InvalidOption(
                "workers",
                self.workers,
                f"query processes cannot share a {scheduler} cluster (each would start its "
                "own): start one with `geolocate cluster start` and use --scheduler cluster",
            )


@dataclass
class Evaluation:
    outcomes: list[Outcome]
    summary: Summary
    ablation: dict[str, dict[str, Any]] | None  # stage -> {recall, precision}
    cell_set_id: int | None


def simulated_prior(case: QueryCase, radius_m: float, seed: int, ordinal: int) -> priors.Prior:
    """A circle of ``radius_m`` whose centre is uniform within ``radius_m`` of the truth.

    Seeded per query (seed, ordinal), so a query gets the same prior in every run with that
    seed, whatever else the run holds.
    """
    rng = np.random.default_rng([seed, ordinal])
    distance = radius_m * math.sqrt(rng.random())  # uniform over the disc, not the radius
    azimuth = rng.uniform(0.0, 360.0)
    lon, lat, _ = WGS84.fwd(case.lon, case.lat, azimuth, distance)
    # Rounded as stored and shown (0.1 mm), so a run is reproduced from its stored priors.
    return priors.circle_at(round(lat, 7), round(lon, 7), radius_m)


def evaluate(
    ws: Workspace, cases: list[QueryCase], options: EvalOptions, progress: Progress = silent
) -> Evaluation:
    """Localize each case; the progress bar starts once the collection is known to be ready."""
    options.validate()
    top = max(options.ks)
    # Query processes share the cores: each query's own threads get its share of them.
    # An ablation re-ranks every candidate, so it verifies them all.
    threads = options.query.threads or max(1, workers_or_all(0) // options.workers)
    query_options = replace(
        options.query,
        top=top,
        threads=threads,
        exhaustive=options.query.exhaustive or options.ablate,
    )
    localizer = Localizer(ws, query_options, options.cell_set_id)
    set_id = localizer.cell_set_id  # None: a partition set (ikdt/dkdt) was searched
    match_ids = _match_ids(ws, localizer.collection.id, cases)
    progress(Event(TASK, total=len(cases)))
    done: dict[int, tuple[Outcome, dict[str, list[Hit]] | None]] = {}
    started = time.perf_counter()
    tasks = [(i, c, match_ids.get(i)) for i, c in enumerate(cases)]
    for ordinal, result in localize_batch(localizer, _one, tasks, options, workers=options.workers):
        done[ordinal] = result
        progress(Event(TASK, advance=1))
    wall = time.perf_counter() - started
    outcomes = [done[i][0] for i in range(len(cases))]
    calibration = localizer.calibration if query_options.calibrated else None
    threshold = query_options.pool.unknown_below if calibration is None else calibration.threshold
    summary = summarize(outcomes, list(options.ks), options.within_m, threshold, wall)
    with ws.engine.connect() as conn:
        nearest = images.nearest_distances(
            conn, localizer.collection.id, localizer.collection.srid,
            [(c.lat, c.lon) for c in cases],
        )  # fmt: skip
    for o, d in zip(outcomes, nearest, strict=True):
        o.nearest_db_m = d
    summary.extra["confidence"] = forecast.confidence_section(
        outcomes,
        options.within_m,
        query_options.pool.unknown_below,
        None if calibration is None else calibration.as_dict(),
    )
    summary.extra["coverage"] = forecast.coverage_section(outcomes, list(options.ks),
                                                          options.within_m)  # fmt: skip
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
    task: tuple[int, QueryCase, set[int] | None],
    options: EvalOptions,
) -> tuple[int, tuple[Outcome, dict[str, list[Hit]] | None]]:
    """One query's ordinal and outcome, and with ``options.ablate`` its results at each
    stage."""
    ordinal, case, ids = task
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
    except ClusterError:
        raise  # the engine is gone, not this query: the run is incomplete, never stored
    except (RejectedItem, GeolocateError) as exc:
        return ordinal, (_failed(case, prior, str(exc), time.perf_counter() - t, bool(ids)), None)
    outcome = _outcome(case, prior, result, ids, time.perf_counter() - t)
    stages = None
    if options.ablate:
        top = localizer.options.top
        stages = ablation.stage_hits(result, case, ids, top)
    return ordinal, (outcome, stages)


def _match_ids(ws: Workspace, collection_id: int, cases: list[QueryCase]) -> dict[int, set[int]]:
    """ordinal -> ids of the query's true matches in the catalogue (known matches only)."""
    paths = sorted({p for c in cases if c.matches for p in c.matches})
    with ws.engine.connect() as conn:
        by_path = images.ids_by_path(conn, collection_id, paths)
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
        curve_confidence=est.curve,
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
