"""The paired-difference table under a table of runs (evaluate --compare, --schemes)."""

from collections.abc import Sequence

from rich.console import Console
from rich.table import Column, Table

from geolocate.evaluate.paired import Comparison, difference_columns


def difference_table(comparisons: Sequence[Comparison], measures: Sequence[str]) -> Table:
    """One row per measure that has a difference, one column per comparison.

    Printed under the table of the runs themselves, so that one stays as narrow as it was.
    """
    titles, cells, _ = difference_columns(comparisons)
    base = comparisons[0].base if comparisons else ""
    table = Table(
        Column("measure", no_wrap=True), *titles, title=f"paired differences against {base}"
    )
    for m in measures:
        if m in cells:
            table.add_row(m, *cells[m])
    return table


def print_differences(
    out: Console, comparisons: Sequence[Comparison], measures: Sequence[str]
) -> None:
    """The table and its notes (which runs share which queries, how the intervals are made)."""
    out.print(difference_table(comparisons, measures))
    for line in difference_columns(comparisons)[2]:
        out.print(f"note: {line}", markup=False)
