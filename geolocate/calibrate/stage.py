"""`geolocate calibrate`: learn the confidence from the collection's own photos.

The database photos have positions, so they are labelled queries for free. A seeded
sample of them is queried against the collection, each with its own image and its
near-duplicates (within ``duplicate_m`` and facing within ``duplicate_deg``) left out of
the candidates, so that an answer is found only as a new photo's would be. A share
(``place_out``) is queried once more with every photo within ``within_m`` left out: the
place is then not in the database at all, as for a photo of somewhere else, and the model
learns what such answers look like. Each query is from the photo's stored features (no
decoding, no SIFT), through one :class:`Localizer` (one per process with ``workers``).

The model (:mod:`geolocate.calibrate.fit`) is fitted on every answer; the threshold for
``target_precision`` (never below 0.5) and the reported ECE come from held-out halves.
"""

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from geolocate.calibrate import fit as fitting
from geolocate.catalogue import calibrations, collections
from geolocate.catalogue.calibrations import SampledImage
from geolocate.errors import GeolocateError, InvalidOption
from geolocate.evaluate import reliability
from geolocate.evaluate.metrics import metres
from geolocate.features.store import open_shard
from geolocate.parallel import workers_or_all
from geolocate.progress import Event, Progress, note, silent
from geolocate.query.batch import localize_batch
from geolocate.query.calibrated import FEATURES, Calibration
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace, writes

TASK = "calibrating"
MIN_EACH = 3  # right and wrong answers needed to fit anything
# "known" never below this: an answer the model thinks more likely wrong than right is not
# known, however precise the answers above it are together (small samples can put the
# target's threshold far down when the wrong answers are few and easy).
MIN_THRESHOLD = 0.5


@dataclass(frozen=True)
class CalibrateOptions:
    sample: int = 100
    seed: int = 0
    within_m: float = 80.0
    target_precision: float = 0.95
    duplicate_m: float = 5.0
    duplicate_deg: float = 20.0
    place_out: float = 0.25  # share of the sample also queried with its place left out
    workers: int = 1
    query: QueryOptions = field(default_factory=QueryOptions)

    def validate(self) -> None:
        if self.sample < 2 * MIN_EACH:
            raise InvalidOption("sample", self.sample, f"must be at least {2 * MIN_EACH}")
        if not (self.within_m > 0 and math.isfinite(self.within_m)):
            raise InvalidOption("within_m", self.within_m, "must be a positive number of metres")
        if not 0 < self.target_precision < 1:
            raise InvalidOption("target_precision", self.target_precision, "must be in (0, 1)")
        if not 0 <= self.place_out <= 1:
            raise InvalidOption("place_out", self.place_out, "must be a share in [0, 1]")
        if self.workers < 1:
            raise InvalidOption("workers", self.workers, "must be at least 1")


@dataclass(frozen=True)
class Case:
    image: SampledImage
    exclude: frozenset[int]
    place_out: bool


@dataclass
class Answer:
    """One calibration query: what its answer offered and whether it was right."""

    image_id: int
    place_out: bool
    features: dict[str, float]  # empty: no result at all
    curve: float  # today's confidence
    error_m: float | None
    candidates: list[int]  # every image verified (the leak test reads it)


@dataclass
class CalibrationReport:
    collection: str
    version: int
    model: Calibration
    summary: dict[str, Any]
    answers: list[Answer]


@writes
def calibrate(
    ws: Workspace, options: CalibrateOptions, progress: Progress = silent
) -> CalibrationReport:
    options.validate()
    started = time.perf_counter()
    threads = options.query.threads or max(1, workers_or_all(0) // options.workers)
    query = replace(options.query, calibrated=False, threads=threads)
    # In use until the model is stored: the batch closes its Localizer (or, with workers,
    # the pool's processes open their own), and no delete may come in between.
    with collections.in_use(ws.engine, ws.collection) as collection:
        localizer = Localizer(ws, query)
        cases = _cases(ws, collection.id, options)
        progress(Event(TASK, total=len(cases)))
        answers: list[Answer] = []
        for answer in localize_batch(
            localizer, _ask, cases, ws.data_dir, options.within_m, workers=options.workers
        ):
            answers.append(answer)
            progress(Event(TASK, advance=1))
        answers.sort(key=lambda a: (a.image_id, a.place_out))
        model, summary = _fit(answers, options)
        summary["seconds"] = round(time.perf_counter() - started, 2)
        with ws.engine.begin() as conn:
            version = calibrations.store(conn, collection.id, model.as_dict(), summary)
    note(progress, f"calibration {version} of {ws.collection!r} stored", detail=True)
    return CalibrationReport(ws.collection, version, replace(model, version=version), summary,
                             answers)  # fmt: skip


def _cases(ws: Workspace, collection_id: int, options: CalibrateOptions) -> list[Case]:
    with ws.engine.connect() as conn:
        images = calibrations.sample(conn, collection_id, options.sample, options.seed)
        ids = [i.id for i in images]
        twins = calibrations.neighbours(conn, ids, options.duplicate_m, options.duplicate_deg)
        n_out = round(options.place_out * len(images))
        away = calibrations.neighbours(conn, ids[:n_out], options.within_m) if n_out else {}
    cases = [Case(i, frozenset(twins.get(i.id, set()) | {i.id}), False) for i in images]
    cases += [Case(i, frozenset(away.get(i.id, set()) | {i.id}), True) for i in images[:n_out]]
    return cases


def _ask(localizer: Localizer, case: Case, data_dir: Path, within_m: float) -> Answer:
    image = case.image
    shard = open_shard(data_dir, image.shard_path)
    features = np.array(shard[image.shard_offset : image.shard_offset + image.n_features])
    try:
        result = localizer.localize_features(features, f"image {image.id}", None, case.exclude)
    except GeolocateError:
        return Answer(image.id, case.place_out, {}, 0.0, None, [])
    est = result.estimate
    error = None
    if est.lat is not None and est.lon is not None:
        error = metres(est.lat, est.lon, image.lat, image.lon)
    return Answer(image.id, case.place_out, result.answer, est.confidence, error,
                  sorted(result.verified))  # fmt: skip


def _fit(answers: list[Answer], options: CalibrateOptions) -> tuple[Calibration, dict[str, Any]]:
    scored = [a for a in answers if a.features]
    right = np.array([a.error_m is not None and a.error_m <= options.within_m for a in scored])
    n_right = int(right.sum())
    if min(n_right, len(scored) - n_right) < MIN_EACH:
        raise GeolocateError(
            f"calibration needs at least {MIN_EACH} right and {MIN_EACH} wrong answers; of "
            f"{len(answers)} queries {len(scored)} had a result and {n_right} were right: "
            "calibrate with a larger sample or a larger place-out share"
        )
    x = np.array([[a.features[f] for f in FEATURES] for a in scored])
    y = right.astype(float)
    model = fitting.fit(x, y)
    held = fitting.held_out(x, y, options.seed)
    threshold = max(
        MIN_THRESHOLD, reliability.threshold_for(list(held), list(right), options.target_precision)
    )
    calibration = Calibration(
        version=0,
        within_m=options.within_m,
        target_precision=options.target_precision,
        threshold=round(threshold, 4),
        features=list(FEATURES),
        mean=[float(v) for v in model.mean],
        scale=[float(v) for v in model.scale],
        coef=[round(float(v), 6) for v in model.coef],
        intercept=round(model.intercept, 6),
    )
    # The held-out answers at the threshold, beside today's curve at its 0.5.
    n = len(answers)
    known = held >= threshold
    curve = np.array([a.curve >= options.query.pool.unknown_below for a in scored])
    summary = {
        "queries": n,
        "place_out": sum(a.place_out for a in answers),
        "with_result": len(scored),
        "right": n_right,
        "held_out_ece": reliability.ece(list(held), list(right)),
        "answered": float(known.sum() / n),
        "answered_precision": float(right[known].mean()) if known.any() else None,
        "curve_answered": float(curve.sum() / n),
        "curve_precision": float(right[curve].mean()) if curve.any() else None,
        "params": {
            "sample": options.sample,
            "seed": options.seed,
            "duplicate_m": options.duplicate_m,
            "duplicate_deg": options.duplicate_deg,
            "place_out": options.place_out,
        },
    }
    return calibration, summary
