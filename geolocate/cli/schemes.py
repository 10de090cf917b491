"""`geolocate evaluate --schemes`: the same queries on dynamic, fixed and single-cell sets."""

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Column, Table

from geolocate import jsonio
from geolocate.cli.differences import print_differences
from geolocate.cli.progress import Reporter
from geolocate.evaluate import paired
from geolocate.evaluate import schemes as api
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.tables import comparison_rows
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def run_schemes(
    ws: Workspace,
    queries: Path,
    options: EvalOptions,
    schemes: list[str],
    label: str | None,
    out_dir: Path | None,
    plot_dir: Path | None,
    as_json: bool,
    quiet: bool = False,
    verbose: bool = False,
) -> None:
    """Run the comparison and print one table (or, with ``as_json``, the list of runs)."""
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        report = api.evaluate_schemes(
            ws,
            queries,
            options,
            schemes,
            progress,
            label=label,
            out_dir=out_dir,
            plot_dir=plot_dir,
            overwrite=True,
        )
    sides = [paired.Side(r.scheme, r.job.evaluation.outcomes, r.job.evaluation.summary)
             for r in report.runs]  # fmt: skip
    comparisons = paired.compare_all(sides)
    if as_json:
        against = {c.other: c.as_dict() for c in comparisons}
        typer.echo(
            jsonio.dumps(
                [
                    {**run, **({"difference": against[s.name]} if s.name in against else {})}
                    for run, s in zip(api.runs_json(report), sides, strict=True)
                ]
            )
        )
        return
    for line in report.notes:
        err.print(f"note: {line}")
    table = Table(
        Column("measure", no_wrap=True),
        *[r.scheme for r in report.runs],
        title=f"schemes on {ws.collection}",
    )
    rows = comparison_rows(report)
    for measure, values in rows:
        table.add_row(measure, *values)
    out.print(table)
    if comparisons:
        print_differences(out, comparisons, [m for m, _ in rows])
    for r in report.runs:
        out.print(f"{r.scheme}: run {r.job.run_id} ({r.label}), files in {r.job.out_dir}")
    for f in report.plots:
        out.print(f"plot: {f}")
