"""Paired differences between runs on the same queries: is run B really better than run A?

Two runs are paired query by query (by photo path; a photo listed twice pairs its first
occurrence with the other run's first, and so on). For every measure both summaries report
under the same name (so the same ``within_m`` and k), each run's per-query values are
taken from its own outcomes and parameters, and :func:`~geolocate.evaluate.intervals.
paired_bootstrap` bounds the difference of the two. Shares are differences in percentage
points; errors in metres. Queries only one run holds are left out, and the comparison
says how many.
"""

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from geolocate.evaluate import tables
from geolocate.evaluate.intervals import (
    RESAMPLES,
    SEED,
    Difference,
    Statistic,
    nanp90,
    paired_bootstrap,
)
from geolocate.evaluate.metrics import Outcome, Summary

NO_DIFFERENCE = "no significant difference"


@dataclass(frozen=True)
class Measure:
    values: NDArray[np.float64]  # one per query, NaN where the query does not count
    statistic: Statistic
    unit: str  # "pts" (the values are 0/1, shown x100) or "m"


@dataclass
class Side:
    """One run of a comparison: a name for the columns, its outcomes and summary."""

    name: str
    outcomes: list[Outcome]
    summary: Summary


@dataclass
class Comparison:
    base: str
    other: str
    n_shared: int
    only_base: int  # queries of the base run the other lacks
    only_other: int
    differences: dict[str, Difference] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)

    @property
    def title(self) -> str:
        return f"{self.other} - {self.base}"

    def note(self) -> str | None:
        """What the reader must know when the two runs did not see the same queries."""
        if not self.only_base and not self.only_other:
            return None
        if not self.n_shared:
            return f"{self.other} and {self.base} share no query: no paired difference"
        return (
            f"{self.other} and {self.base} ran different queries ({self.only_other} only in "
            f"{self.other}, {self.only_base} only in {self.base}): their differences are over "
            f"the {self.n_shared} queries both ran, not the rates shown"
        )

    def cell(self, measure: str) -> str:
        d = self.differences.get(measure)
        return "" if d is None else format_difference(d, self.units[measure])

    def as_dict(self) -> dict[str, Any]:
        return {
            "base": self.base,
            "other": self.other,
            "shared_queries": self.n_shared,
            "only_base": self.only_base,
            "only_other": self.only_other,
            "method": f"paired bootstrap over queries, {RESAMPLES} resamples, seed {SEED}, 95%",
            "measures": {
                m: {**d.as_dict(), "unit": self.units[m]} for m, d in self.differences.items()
            },
        }


def measures(outcomes: list[Outcome], s: Summary) -> dict[str, Measure]:
    """The per-query values of every measure the summary reports, keyed like its rows."""
    nan = np.nan
    out: dict[str, Measure] = {}
    for k in s.recall:
        hit = [1.0 if (r := o.first_within(s.within_m)) is not None and r <= k else 0.0
               for o in outcomes]  # fmt: skip
        out[tables.recall_label(s.within_m, k)] = Measure(np.array(hit), np.nanmean, "pts")
    for k in s.precision or {}:
        known = [
            (1.0 if (r := o.first_match()) is not None and r <= k else 0.0)
            if o.matches_known
            else nan
            for o in outcomes
        ]
        out[tables.precision_label(k)] = Measure(np.array(known), np.nanmean, "pts")
    errors = np.array([nan if o.error_m is None else o.error_m for o in outcomes])
    out[tables.ERROR_MEDIAN] = Measure(errors, np.nanmedian, "m")
    out[tables.ERROR_P90] = Measure(errors, nanp90, "m")
    answered = [o.est_lat is not None and o.confidence >= s.min_confidence for o in outcomes]
    out[tables.answered_label(s.min_confidence)] = Measure(
        np.array(answered, dtype=np.float64), np.nanmean, "pts"
    )
    right = [
        (1.0 if o.error_m is not None and o.error_m <= s.within_m else 0.0) if a else nan
        for o, a in zip(outcomes, answered, strict=True)
    ]
    out[tables.answered_precision_label(s.within_m)] = Measure(np.array(right), np.nanmean, "pts")
    return out


def _keys(outcomes: list[Outcome]) -> list[tuple[str, int]]:
    seen: Counter[str] = Counter()
    keys = []
    for o in outcomes:
        keys.append((o.photo, seen[o.photo]))
        seen[o.photo] += 1
    return keys


def pair_indices(
    base: list[Outcome], other: list[Outcome]
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Positions in ``base`` and in ``other`` of the queries both hold, in ``base`` order."""
    where = {key: i for i, key in enumerate(_keys(other))}
    pairs = [(i, where[key]) for i, key in enumerate(_keys(base)) if key in where]
    return (
        np.array([i for i, _ in pairs], dtype=np.intp),
        np.array([j for _, j in pairs], dtype=np.intp),
    )


def compare(base: Side, other: Side, seed: int = SEED) -> Comparison:
    """``other`` minus ``base`` for every measure both report, over their shared queries."""
    ib, io = pair_indices(base.outcomes, other.outcomes)
    n = len(ib)
    result = Comparison(base.name, other.name, n, len(base.outcomes) - n, len(other.outcomes) - n)
    if not n:
        return result
    mb, mo = measures(base.outcomes, base.summary), measures(other.outcomes, other.summary)
    for name, b in mb.items():
        o = mo.get(name)
        if o is None:
            continue
        d = paired_bootstrap(o.values[io], b.values[ib], b.statistic, seed=seed)
        if b.unit == "pts":
            d = Difference(100 * d.estimate, 100 * d.low, 100 * d.high, d.n)
        result.differences[name] = d
        result.units[name] = b.unit
    return result


def compare_all(sides: Sequence[Side], seed: int = SEED) -> list[Comparison]:
    """Each run after the first against the first."""
    return [compare(sides[0], s, seed) for s in sides[1:]]


def format_difference(d: Difference, unit: str) -> str:
    """``+4.0 pts [-2.0, +10.0] no significant difference`` or ``-12.5 m [-20.1, -3.0]``."""
    if not d.defined:
        return "-"
    text = f"{d.estimate:+.1f} {unit} [{d.low:+.1f}, {d.high:+.1f}]"
    return text if d.significant else f"{text} {NO_DIFFERENCE}"


def difference_columns(
    comparisons: Sequence[Comparison],
) -> tuple[list[str], dict[str, list[str]], list[str]]:
    """For a table of runs side by side: one column per comparison (:func:`compare_all`).

    Returns the column titles, measure -> cells (measures without a difference are absent)
    and the notes to print under the table.
    """
    titles = [f"{c.title} [95% paired interval]" for c in comparisons]
    names = dict.fromkeys(m for c in comparisons for m in c.differences)
    cells = {m: [c.cell(m) for c in comparisons] for m in names}
    notes = [n for c in comparisons if (n := c.note())]
    if comparisons:
        notes.append(method_note())
    return titles, cells, notes


def method_note() -> str:
    return (
        f"differences: paired bootstrap over the shared queries ({RESAMPLES:,} resamples, "
        f"seed {SEED}), 95% percentile interval; '{NO_DIFFERENCE}' where it spans 0"
    )
