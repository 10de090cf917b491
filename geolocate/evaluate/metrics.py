"""What an evaluation measures, from per-query outcomes alone (so a stored run recomputes).

- **recall within X m @k** (the cell paper's Fig. 10): the fraction of *all* queries with a
  result within X metres of the truth among their top k. A failed query, or one with no
  result, is a miss.
- **precision@k** (the kd-tree paper): the fraction of the queries whose true database
  matches are known that have one of them among their top k.
- **error of the estimate**: median and 90th percentile, in geodesic metres, over the
  queries that got an estimate (how many is reported beside them).
- **confidence**: the fraction answered (confidence at or above the threshold), the
  precision of those answers (estimate within X m), and the curve of that precision against
  coverage as the threshold moves.

Every share comes with its 95% Wilson interval (:meth:`Summary.intervals`), derived from
the share and its denominator, so runs stored before intervals existed show them too.
"""

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from pyproj import Geod

from geolocate.evaluate.intervals import CONFIDENCE, Interval, share_interval

WGS84 = Geod(ellps="WGS84")


def metres(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Geodesic distance on the WGS84 ellipsoid."""
    return float(WGS84.inv(lon1, lat1, lon2, lat2)[2])


@dataclass(frozen=True)
class Hit:
    """One ranked result of a query."""

    rank: int
    image_id: int
    path: str
    lat: float
    lon: float
    score: int
    votes: int
    distance_m: float  # to the query's true position
    is_match: bool | None  # one of the query's true matches; None when those are unknown


@dataclass
class Outcome:
    """One query of a run: the truth, the answer, and how far off it was."""

    photo: str
    truth_lat: float
    truth_lon: float
    prior: str | None
    results: list[Hit]
    est_lat: float | None
    est_lon: float | None
    error_m: float | None
    confidence: float
    known: bool
    seconds: float
    n_cells: int
    matches_known: bool
    error: str | None = None  # the query failed (bad photo, no features): why
    top_match: list[list[float]] | None = None  # inlier pairs [qx, qy, dx, dy] of result 1
    # Not stored per query (the run's summary keeps what they measure):
    curve_confidence: float | None = None  # the inlier-lead curve, where confidence is calibrated
    nearest_db_m: float | None = None  # truth to the nearest database photo

    def first_within(self, within_m: float) -> int | None:
        """Rank of the first result within ``within_m`` of the truth."""
        return next((h.rank for h in self.results if h.distance_m <= within_m), None)

    def first_match(self) -> int | None:
        """Rank of the first true match."""
        return next((h.rank for h in self.results if h.is_match), None)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Outcome":
        data = dict(data)
        data["results"] = [Hit(**h) for h in data.get("results") or []]
        return cls(**data)


@dataclass
class Summary:
    n_queries: int
    n_failed: int
    within_m: float
    ks: list[int]
    recall: dict[int, float]  # k -> fraction of all queries
    precision: dict[int, float] | None  # k -> over the queries with known matches
    n_with_matches: int
    n_estimated: int
    error_median_m: float | None
    error_p90_m: float | None
    min_confidence: float
    answered: float  # fraction of all queries
    answered_precision: float | None  # fraction of answered within within_m
    latency_p50_s: float | None
    latency_p95_s: float | None
    throughput_qps: float | None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_answered(self) -> int:
        return round(self.answered * self.n_queries)

    def recall_interval(self, k: int) -> Interval | None:
        return share_interval(self.recall[k], self.n_queries)

    def precision_interval(self, k: int) -> Interval | None:
        if self.precision is None or k not in self.precision:
            return None
        return share_interval(self.precision[k], self.n_with_matches)

    def answered_interval(self) -> Interval | None:
        return share_interval(self.answered, self.n_queries)

    def answered_precision_interval(self) -> Interval | None:
        if self.answered_precision is None:
            return None
        return share_interval(self.answered_precision, self.n_answered)

    def intervals(self) -> dict[str, Any]:
        """The 95% Wilson interval [low, high] of every share, as JSON-able data."""

        def pair(i: Interval | None) -> list[float] | None:
            return None if i is None else i.as_list()

        return {
            "method": "wilson",
            "confidence": CONFIDENCE,
            "recall": {str(k): pair(self.recall_interval(k)) for k in self.recall},
            "precision": (
                None
                if self.precision is None
                else {str(k): pair(self.precision_interval(k)) for k in self.precision}
            ),
            "answered": pair(self.answered_interval()),
            "answered_precision": pair(self.answered_precision_interval()),
        }

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        # JSON object keys are strings; keep k order readable.
        out["recall"] = {str(k): v for k, v in self.recall.items()}
        if self.precision is not None:
            out["precision"] = {str(k): v for k, v in self.precision.items()}
        out["intervals"] = self.intervals()  # derived: recomputed, never read back
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Summary":
        data = dict(data)
        data.pop("intervals", None)
        data["recall"] = {int(k): float(v) for k, v in data["recall"].items()}
        if data.get("precision") is not None:
            data["precision"] = {int(k): float(v) for k, v in data["precision"].items()}
        return cls(**data)


def recall_at(outcomes: list[Outcome], k: int, within_m: float) -> float:
    if not outcomes:
        return 0.0
    hits = sum(1 for o in outcomes if (r := o.first_within(within_m)) is not None and r <= k)
    return hits / len(outcomes)


def precision_at(outcomes: list[Outcome], k: int) -> float | None:
    known = [o for o in outcomes if o.matches_known]
    if not known:
        return None
    return sum(1 for o in known if (r := o.first_match()) is not None and r <= k) / len(known)


def coverage_curve(outcomes: list[Outcome], within_m: float) -> list[tuple[float, float, float]]:
    """(threshold, coverage, precision) as the confidence threshold falls through each value.

    Coverage is the fraction of all queries answered at that threshold; precision the
    fraction of those answers within ``within_m``. Queries with no estimate never answer.
    """
    scored = sorted(
        (
            (o.confidence, o.error_m is not None and o.error_m <= within_m)
            for o in outcomes
            if o.est_lat is not None
        ),
        key=lambda c: -c[0],
    )
    curve: list[tuple[float, float, float]] = []
    correct = 0
    for i, (confidence, ok) in enumerate(scored, 1):
        correct += ok
        if i < len(scored) and scored[i][0] == confidence:
            continue  # one point per distinct threshold
        curve.append((confidence, i / len(outcomes), correct / i))
    return curve


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarize(
    outcomes: list[Outcome],
    ks: list[int],
    within_m: float,
    min_confidence: float,
    wall_seconds: float | None = None,
) -> Summary:
    errors = [o.error_m for o in outcomes if o.error_m is not None]
    answered = [o for o in outcomes if o.est_lat is not None and o.confidence >= min_confidence]
    latencies = [o.seconds for o in outcomes if o.error is None]
    precision = {k: p for k in ks if (p := precision_at(outcomes, k)) is not None}
    return Summary(
        n_queries=len(outcomes),
        n_failed=sum(1 for o in outcomes if o.error is not None),
        within_m=within_m,
        ks=list(ks),
        recall={k: recall_at(outcomes, k, within_m) for k in ks},
        precision=precision or None,
        n_with_matches=sum(1 for o in outcomes if o.matches_known),
        n_estimated=len(errors),
        error_median_m=_percentile(errors, 50),
        error_p90_m=_percentile(errors, 90),
        min_confidence=min_confidence,
        answered=len(answered) / len(outcomes) if outcomes else 0.0,
        answered_precision=(
            sum(1 for o in answered if o.error_m is not None and o.error_m <= within_m)
            / len(answered)
            if answered
            else None
        ),
        latency_p50_s=_percentile(latencies, 50),
        latency_p95_s=_percentile(latencies, 95),
        throughput_qps=(
            len(outcomes) / wall_seconds
            if wall_seconds and not math.isclose(wall_seconds, 0)
            else None
        ),
    )
