"""Confidence intervals: Wilson against published values, the paired bootstrap, the summary."""

import math

import numpy as np
import pytest

from geolocate.evaluate import paired
from geolocate.evaluate.intervals import paired_bootstrap, share_interval, wilson
from geolocate.evaluate.metrics import Hit, Outcome, Summary, summarize
from geolocate.evaluate.tables import summary_rows


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # The 95% Wilson score interval (z = 1.96) worked by hand: 0/10 has centre
        # (z²/20) / (1 + z²/10) = 0.13876 and half-width the same, so [0, 0.2775].
        (0, 10, 0.0, 0.27753),
        (5, 10, 0.23659, 0.76341),
        (10, 10, 0.72247, 1.0),
    ],
)
def test_wilson_matches_known_values(k: int, n: int, low: float, high: float) -> None:
    interval = wilson(k, n)
    assert interval is not None
    assert interval.low == pytest.approx(low, abs=5e-5)
    assert interval.high == pytest.approx(high, abs=5e-5)


def test_wilson_by_its_formula_and_edge_cases() -> None:
    z, k, n = 1.959963984540054, 37, 120
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    interval = wilson(k, n)
    assert interval is not None
    assert (interval.low, interval.high) == pytest.approx((centre - half, centre + half))
    assert share_interval(k / n, n) == interval  # the count is recovered from the share
    assert wilson(0, 0) is None
    with pytest.raises(ValueError):
        wilson(11, 10)


def test_bootstrap_reproduces_with_its_seed_and_differs_with_another() -> None:
    rng = np.random.default_rng(3)
    x = (rng.random(200) < 0.45).astype(float)
    y = (rng.random(200) < 0.35).astype(float)
    first = paired_bootstrap(x, y, seed=7)
    assert paired_bootstrap(x, y, seed=7) == first
    other = paired_bootstrap(x, y, seed=8)
    assert (other.low, other.high) != (first.low, first.high)
    assert first.estimate == pytest.approx(x.mean() - y.mean())
    assert first.low < first.estimate < first.high and first.n == 200
    # The interval is about as wide as the normal approximation of a paired difference.
    d = x - y
    half = 1.96 * d.std() / math.sqrt(len(d))
    assert (first.high - first.low) / 2 == pytest.approx(half, rel=0.15)


def test_two_identical_runs_differ_by_zero_with_a_zero_width_interval() -> None:
    x = (np.random.default_rng(1).random(50) < 0.3).astype(float)
    same = paired_bootstrap(x, x.copy())
    assert (same.estimate, same.low, same.high) == (0.0, 0.0, 0.0)
    assert not same.significant and same.defined
    # A per-query statistic other than the mean: median error, NaN where no estimate.
    errors = np.where(x > 0, np.nan, np.arange(50.0))
    median = paired_bootstrap(errors, errors.copy(), np.nanmedian)
    assert (median.estimate, median.low, median.high) == (0.0, 0.0, 0.0)


def test_a_clear_difference_is_significant() -> None:
    x = np.ones(40)
    y = np.r_[np.ones(10), np.zeros(30)]
    d = paired_bootstrap(x, y)
    assert d.estimate == pytest.approx(0.75) and d.significant and d.low > 0.5


def _outcome(photo: str, distance: float | None, matches: bool | None = None) -> Outcome:
    hits = [] if distance is None else [Hit(1, 1, "db.jpg", 0.0, 0.0, 30, 40, distance, matches)]
    return Outcome(
        photo, 0.0, 0.0, None, hits, 0.0 if hits else None, 0.0 if hits else None,
        distance, 0.9 if hits else 0.0, bool(hits), 0.1, 2, matches is not None,
    )  # fmt: skip


def test_summary_intervals_survive_a_round_trip_and_old_runs_get_them() -> None:
    outcomes = [_outcome(f"q{i}.jpg", 10.0 if i < 5 else 500.0) for i in range(10)]
    s = summarize(outcomes, [1], 80.0, 0.5)
    assert s.recall[1] == 0.5 and s.recall_interval(1) == wilson(5, 10)
    data = s.as_dict()
    assert data["intervals"]["recall"]["1"] == pytest.approx([0.23659, 0.76341], abs=5e-5)
    assert data["intervals"]["answered_precision"] == wilson(5, 10).as_list()  # type: ignore[union-attr]
    old = {k: v for k, v in data.items() if k != "intervals"}  # a run stored before
    assert Summary.from_dict(old).intervals() == Summary.from_dict(data).intervals()
    rows = dict(summary_rows(s))
    assert rows["within 80 m @1"] == "50.0% [23.7, 76.3]"


@pytest.mark.slow
def test_paired_comparison_aligns_queries_by_photo() -> None:
    base = [_outcome(f"q{i}.jpg", 10.0 if i % 2 else 500.0) for i in range(20)]
    # the same queries in another order, all right; plus one the base run lacks
    other = [_outcome(f"q{i}.jpg", 10.0) for i in reversed(range(20))]
    other.append(_outcome("extra.jpg", 10.0))
    sides = [
        paired.Side("a", base, summarize(base, [1], 80.0, 0.5)),
        paired.Side("b", other, summarize(other, [1], 80.0, 0.5)),
    ]
    (c,) = paired.compare_all(sides)
    assert (c.n_shared, c.only_base, c.only_other) == (20, 0, 1)
    d = c.differences["within 80 m @1"]
    assert d.estimate == pytest.approx(50.0) and d.significant
    assert "different queries" in (c.note() or "")
    assert c.cell("within 80 m @1").startswith("+50.0 pts [")
    same = paired.compare(sides[0], paired.Side("a again", base, sides[0].summary))
    assert same.note() is None
    assert same.cell("within 80 m @1") == "+0.0 pts [+0.0, +0.0] no significant difference"
