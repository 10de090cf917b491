"""How sure a reported rate is: 95% intervals for one run, and for the difference of two.

- :func:`wilson`: the Wilson score interval of one share (k of n queries), from scipy's
  ``binomtest``. Unlike the normal approximation it stays inside [0, 1] and is not
  zero-width at 0/n or n/n, which small query sets hit often.
- :func:`paired_bootstrap`: the interval of ``statistic(x) - statistic(y)`` where ``x``
  and ``y`` hold one value per query of two runs *on the same queries* (0/1 for a hit,
  metres for an error, NaN where the query does not count for that measure). Queries are
  resampled with replacement, the same resample for both runs, so what the two runs share
  (an easy or impossible query) cancels and only their disagreements widen the interval.
  It is the percentile interval of :data:`RESAMPLES` resamples drawn from ``seed``: the
  same seed and the same number of queries give the same resamples, so every measure of
  one comparison is judged on the same draws and a re-run prints the same numbers. The
  percentile interval (not BCa) is defined for every data set, including two identical
  runs, whose difference is exactly 0 with a zero-width interval.
"""

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

CONFIDENCE = 0.95
RESAMPLES = 9_999
SEED = 0
CHUNK = 2_000  # resamples per batch: bounds memory at CHUNK x n values per run

Statistic = Callable[..., NDArray[np.float64]]
"""A per-query statistic: ``f(values, axis=...)`` reducing along ``axis`` (np.nanmean)."""


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def as_list(self) -> list[float]:
        return [self.low, self.high]


@dataclass(frozen=True)
class Difference:
    """statistic(x) - statistic(y) over ``n`` paired queries, with its interval."""

    estimate: float
    low: float
    high: float
    n: int

    @property
    def defined(self) -> bool:
        return all(math.isfinite(v) for v in (self.estimate, self.low, self.high))

    @property
    def significant(self) -> bool:
        """The interval excludes 0 (a zero-width interval at 0 does not)."""
        return self.defined and not (self.low <= 0.0 <= self.high)

    def as_dict(self) -> dict[str, float | int | bool | None]:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "estimate": num(self.estimate),
            "low": num(self.low),
            "high": num(self.high),
            "queries": self.n,
            "significant": self.significant,
        }


def wilson(successes: int, n: int, confidence: float = CONFIDENCE) -> Interval | None:
    """The Wilson score interval of ``successes`` out of ``n``; None when ``n`` is 0."""
    if n <= 0:
        return None
    if not 0 <= successes <= n:
        raise ValueError(f"successes {successes} outside 0..{n}")
    from scipy.stats import binomtest  # 1.2 s to import: every command would pay it

    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return Interval(float(ci.low), float(ci.high))


def share_interval(share: float, n: int, confidence: float = CONFIDENCE) -> Interval | None:
    """:func:`wilson` of a share already computed as k / n (k is recovered exactly)."""
    return wilson(round(share * n), n, confidence) if n > 0 else None


def paired_bootstrap(
    x: ArrayLike,
    y: ArrayLike,
    statistic: Statistic = np.nanmean,
    *,
    resamples: int = RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> Difference:
    """The difference ``statistic(x) - statistic(y)`` of two runs on the same queries.

    ``x[i]`` and ``y[i]`` belong to the same query. Resamples in which the statistic is
    undefined for a run (every value NaN) are left out of the percentiles.
    """
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(
            f"paired values need two 1-d arrays of one length, got {a.shape}, {b.shape}"
        )
    n = len(a)
    if n == 0:
        return Difference(math.nan, math.nan, math.nan, 0)
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():  # an all-NaN resample is expected, and left out
        warnings.simplefilter("ignore", RuntimeWarning)
        estimate = float(statistic(a, axis=0) - statistic(b, axis=0))
        draws = []
        for start in range(0, resamples, CHUNK):
            idx = rng.integers(0, n, size=(min(CHUNK, resamples - start), n))
            draws.append(statistic(a[idx], axis=1) - statistic(b[idx], axis=1))
        diffs = np.concatenate(draws)
        diffs = diffs[np.isfinite(diffs)]
    if not len(diffs):
        return Difference(estimate, math.nan, math.nan, n)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(diffs, [tail, 100 - tail])
    return Difference(estimate, float(low), float(high), n)


def nanp90(values: NDArray[np.float64], axis: int = 0) -> NDArray[np.float64]:
    """The 90th percentile ignoring NaN (as the summary computes it over estimated queries)."""
    return np.asarray(np.nanpercentile(values, 90, axis=axis), dtype=np.float64)
