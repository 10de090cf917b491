"""The confidence judged as a forecast, and how many queries the database can answer at all.

- **confidence** (issue 14): for the calibrated score (where the collection has a
  calibration) and today's curve beside it — the reliability bins (mean confidence
  against the share right), the expected calibration error, the coverage-precision curve
  as the threshold falls, the share answered with its precision at each score's own
  threshold, and how many right estimates it answers against the most that *any*
  threshold on the same score could answer at the target precision (picked with the
  queries' own truth): where the two are equal, the ordering of the answers, not the
  calibration, is what keeps the rest unanswered;
- **coverage** (Fig. 2 of the cell paper): the distance from each query's true position
  to the nearest database photo (by the catalogue's KNN), its quantiles, and recall
  within X m @k over the *answerable* queries — those with a database photo within
  ``answerable_m``. A query with none cannot be found however good the matching.

Both go into the run's ``summary.extra``, so a stored run shows them without its
per-query scores (which the catalogue does not keep for the curve).
"""

from dataclasses import asdict, replace
from typing import Any

import numpy as np

from geolocate.evaluate import reliability
from geolocate.evaluate.metrics import Outcome, coverage_curve, recall_at

ANSWERABLE_M = 50.0
TARGET_PRECISION = 0.95  # an uncalibrated collection's (calibrate --precision's default)
CURVE_POINTS = 40  # the coverage curve is thinned to about this many points


def _right(o: Outcome, within_m: float) -> bool:
    return o.error_m is not None and o.error_m <= within_m


def best_right_answered(curve: list[tuple[float, float, float]], n: int, target: float) -> int:
    """The most right answers of any threshold on a coverage curve (:func:`coverage_curve`
    of ``n`` outcomes) whose answers are at least ``target`` right."""
    return max((round(c * n * p) for _, c, p in curve if p >= target), default=0)


def _score(
    outcomes: list[Outcome], within_m: float, threshold: float, target: float
) -> dict[str, Any]:
    """One score's measures; ``o.confidence`` holds the score of each outcome."""
    estimated = [o for o in outcomes if o.est_lat is not None]
    c = [o.confidence for o in estimated]
    y = [_right(o, within_m) for o in estimated]
    answered = [o for o in estimated if o.confidence >= threshold]
    curve = coverage_curve(outcomes, within_m)
    step = max(1, len(curve) // CURVE_POINTS)
    thinned = curve[::step] + ([curve[-1]] if curve and len(curve) % step != 1 else [])
    return {
        "threshold": threshold,
        "ece": reliability.ece(c, y),
        "bins": [asdict(b) for b in reliability.reliability(c, y)],
        "coverage_curve": [[round(v, 4) for v in point] for point in thinned],
        "answered": len(answered) / len(outcomes) if outcomes else 0.0,
        "answered_precision": (
            sum(_right(o, within_m) for o in answered) / len(answered) if answered else None
        ),
        "right": sum(y),
        "right_answered": sum(_right(o, within_m) for o in answered),
        "target_precision": target,
        "best_right_answered": best_right_answered(curve, len(outcomes), target),
    }


def confidence_section(
    outcomes: list[Outcome],
    within_m: float,
    curve_threshold: float,
    calibration: dict[str, Any] | None,
) -> dict[str, Any]:
    """``calibration``: the model the run's queries used (None: never calibrated)."""
    out: dict[str, Any] = {
        "calibration": None
        if calibration is None
        else {k: calibration[k] for k in ("version", "threshold", "target_precision", "within_m")}
    }
    if calibration is None:
        out["curve"] = _score(outcomes, within_m, curve_threshold, TARGET_PRECISION)
        return out
    target = float(calibration["target_precision"])
    out["calibrated"] = _score(outcomes, within_m, float(calibration["threshold"]), target)
    as_curve = [
        replace(o, confidence=o.curve_confidence or 0.0)
        for o in outcomes
        if o.est_lat is None or o.curve_confidence is not None
    ]
    out["curve"] = _score(as_curve, within_m, curve_threshold, target)
    return out


def coverage_section(
    outcomes: list[Outcome], ks: list[int], within_m: float, answerable_m: float = ANSWERABLE_M
) -> dict[str, Any]:
    """``o.nearest_db_m`` must be set on every outcome (None: an empty collection)."""
    near = [o.nearest_db_m for o in outcomes]
    known = np.array([d for d in near if d is not None], dtype=float)
    answerable = [
        o for o in outcomes if o.nearest_db_m is not None and o.nearest_db_m <= answerable_m
    ]
    quantiles = {
        str(q): (round(float(np.percentile(known, q)), 2) if len(known) else None)
        for q in (10, 25, 50, 75, 90, 100)
    }
    return {
        "answerable_m": answerable_m,
        "n_answerable": len(answerable),
        "nearest_m": [None if d is None else round(d, 2) for d in near],
        "nearest_quantiles": quantiles,
        "recall_answerable": {
            str(k): recall_at(answerable, k, within_m) if answerable else None for k in ks
        },
    }


def rows(extra: dict[str, Any], n_queries: int) -> list[tuple[str, str]]:
    """Summary-table rows for a run's confidence and coverage sections (absent: none)."""

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    out: list[tuple[str, str]] = []
    conf = extra.get("confidence")
    if conf:
        cal = conf.get("calibration")
        for key, name in (("calibrated", "calibrated confidence"), ("curve", "inlier-lead curve")):
            s = conf.get(key)
            if not s:
                continue
            ece = "-" if s["ece"] is None else f"{s['ece']:.3f}"
            where = f"v{cal['version']}, " if key == "calibrated" and cal else ""
            text = (
                f"answered {pct(s['answered'])}, precision {pct(s['answered_precision'])}, "
                f"ECE {ece}"
            )
            if "best_right_answered" in s:  # runs stored before it lack it
                text += (
                    f"; {s['right_answered']} of {s['right']} right estimates answered (any "
                    f"threshold at >= {100 * s['target_precision']:.0f}% precision: at most "
                    f"{s['best_right_answered']})"
                )
            out.append((f"{name} ({where}known >= {s['threshold']:.2f})", text))
    cov = extra.get("coverage")
    if cov:
        q = cov["nearest_quantiles"]
        out.append(
            (
                f"answerable (a db photo within {cov['answerable_m']:g} m)",
                f"{cov['n_answerable']} of {n_queries}; nearest db photo median "
                f"{q['50']} m, 90th percentile {q['90']} m",
            )
        )
        out += [
            (f"  recall @{k} over answerable", pct(v)) for k, v in cov["recall_answerable"].items()
        ]
    return out
