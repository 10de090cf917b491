"""The `geolocate` command: a thin typer shell over the package's functions."""

from pathlib import Path
from typing import Annotated, Any

import typer

from geolocate import __version__
from geolocate.cli.group import Group
from geolocate.config import Settings

app = typer.Typer(
    cls=Group,
    name="geolocate",
    help="Tell where a photo was taken by matching it against geotagged photos.\n\n"
    "Command groups, one example each:\n\n"
    "\b\n"
    "  geolocate db status                 bring up the catalogue, show its schema\n"
    "  geolocate collections list          the collections, their images and cells\n"
    "  geolocate ingest PHOTOS -c lund     photos with GPS into the catalogue\n"
    "  geolocate features extract -c lund  features for images registered without\n"
    "  geolocate cells build -c lund       split a collection into circular cells\n"
    "  geolocate index build -c lund       a FLANN index per cell\n"
    "  geolocate cluster start -j 2        a local Dask cluster for builds and searches\n"
    "  geolocate query photo.jpg -c lund   where was this photo taken?\n"
    "  geolocate calibrate -c lund         learn the confidence from the collection's photos\n"
    "  geolocate evaluate -c lund --queries DIR  recall within 80 m @k on known positions\n"
    "  geolocate report 3 -o DIR           an HTML page of evaluation run 3\n"
    "  geolocate ogc --port 8081           the GIS layers as OGC API - Features\n"
    "  geolocate plan roads R -o plan/     where to capture: points along roads, a grid\n"
    "  geolocate coverage -c lund --region R  where the database has no photo within 50 m\n"
    "  geolocate serve -c lund             an HTTP API (and map page) on the indexes\n"
    "  geolocate synth city /tmp/city      render a synthetic test city\n"
    "  geolocate demo                      the whole flow on a synthetic city",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,  # database URLs carry passwords
    pretty_exceptions_short=True,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"geolocate {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    database_url: Annotated[
        str | None,
        typer.Option(
            "--database-url",
            help="PostGIS database URL (postgresql://USER:PASS@HOST:PORT/DB). "
            "Default: GEOLOCATE_DATABASE_URL, else the embedded database in the data folder.",
            show_default=False,
        ),
    ] = None,
    data_dir: Annotated[
        Path | None,
        typer.Option(
            "--data-dir",
            help="Data folder (features, indexes, embedded database). "
            "Default: GEOLOCATE_DATA_DIR, else a per-user folder.",
            show_default=False,
        ),
    ] = None,
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    overrides: dict[str, Any] = {"database_url": database_url, "data_dir": data_dir}
    ctx.obj = Settings(**{k: v for k, v in overrides.items() if v is not None})


from geolocate.cli import calibrate as _calibrate  # noqa: E402
from geolocate.cli import cells as _cells  # noqa: E402
from geolocate.cli import cluster as _cluster  # noqa: E402
from geolocate.cli import collections as _collections  # noqa: E402
from geolocate.cli import coverage as _coverage  # noqa: E402
from geolocate.cli import db as _db  # noqa: E402
from geolocate.cli import demo as _demo  # noqa: E402
from geolocate.cli import evaluate as _evaluate  # noqa: E402
from geolocate.cli import index as _index  # noqa: E402
from geolocate.cli import ingest as _ingest  # noqa: E402
from geolocate.cli import ogc as _ogc  # noqa: E402
from geolocate.cli import plan as _plan  # noqa: E402
from geolocate.cli import query as _query  # noqa: E402
from geolocate.cli import report as _report  # noqa: E402
from geolocate.cli import serve as _serve  # noqa: E402
from geolocate.cli import synth as _synth  # noqa: E402

app.add_typer(_db.app, name="db")
app.add_typer(_collections.app, name="collections")
app.command("ingest")(_ingest.ingest)
app.add_typer(_ingest.features_app, name="features")
app.add_typer(_cells.app, name="cells")
app.add_typer(_index.app, name="index")
app.add_typer(_cluster.app, name="cluster")
app.command("query")(_query.query)
app.command("calibrate")(_calibrate.calibrate)
app.command("evaluate")(_evaluate.evaluate)
app.command("report")(_report.report)
app.command("ogc")(_ogc.ogc)
app.add_typer(_plan.app, name="plan")
app.command("coverage")(_coverage.coverage)
app.command("demo")(_demo.demo)
app.command("serve")(_serve.serve)
app.add_typer(_synth.app, name="synth")


def main() -> None:
    app()
