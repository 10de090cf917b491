"""`geolocate report`: one self-contained HTML page of a stored evaluation run."""

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.options import ID_MAX, AsJson
from geolocate.database import open_catalogue
from geolocate.evaluate.report import DEFAULT_EXAMPLES, write_report

out = Console(highlight=False, soft_wrap=True)


def report(
    ctx: typer.Context,
    run: Annotated[
        int,
        typer.Argument(
            metavar="RUN", help="Evaluation run id (`geolocate evaluate --list`).", max=ID_MAX
        ),
    ],
    out_dir: Annotated[
        Path | None,
        typer.Option("--output", "-o", help="Folder for index.html. Default: ./report-<RUN>."),
    ] = None,
    examples: Annotated[
        int,
        typer.Option("--examples", "-n", help="Best and worst queries drawn, each.", min=0),
    ] = DEFAULT_EXAMPLES,
    as_json: AsJson = False,
) -> None:
    """Write one HTML page of a stored evaluation run, for looking rather than reading.

    The page holds the run's parameters, its summary (and ablation) tables, the recall,
    precision and coverage plots, a table of every query, and the best and worst queries
    drawn beside their top result with the inlier correspondences. Images are embedded,
    so index.html stands alone. A photo no longer on disk is named instead of drawn.

    Examples:

    \b
      geolocate report 3 -o reports/run-3
      geolocate report 3 --examples 5 --json
    """
    settings = settings_of(ctx)
    engine = open_catalogue(settings)
    made = write_report(engine, run, out_dir or Path(f"report-{run}"), examples)
    if as_json:
        typer.echo(
            jsonio.dumps(
                {
                    "run": made.run_id,
                    "path": str(made.path),
                    "plots": made.plots,
                    "examples": [
                        {
                            "kind": e.kind,
                            "photo": e.photo,
                            "error_m": e.error_m,
                            "drawn": e.drawn,
                            "note": e.note,
                        }
                        for e in made.examples
                    ],
                }
            )
        )
        return
    for e in made.examples:
        if e.note:
            out.print(f"{e.kind} {Path(e.photo).name}: {e.note}")
    out.print(f"report: {made.path}")
