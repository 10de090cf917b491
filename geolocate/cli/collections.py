"""`geolocate collections`: list the catalogue's collections, delete one with its files."""

from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate import jsonio
from geolocate.catalogue import collections
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError
from geolocate.housekeeping.delete import delete_collection
from geolocate.words import plural

app = typer.Typer(
    cls=Group,
    help="The catalogue's collections: list them, delete one with everything it holds.\n\n"
    "Example: geolocate collections list",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)


@app.command("list")
def list_(ctx: typer.Context, as_json: AsJson = False) -> None:
    """List every collection: images, features, failures, cells, indexes, runs, extent.

    Example: geolocate collections list --json
    """
    engine = open_catalogue(settings_of(ctx))
    with engine.connect() as conn:
        found = collections.overview(conn)
    if as_json:
        typer.echo(jsonio.dumps(found))
        return
    if not found:
        out.print("no collections yet: `geolocate ingest PHOTOS -c NAME` creates one")
        return
    table = Table("collection", "srid", "images", "ready", "failed", "features", "cells",
                  "indexed", "runs", "extent (W,S,E,N)")  # fmt: skip
    for c in found:
        box = c["extent_wgs84"]
        table.add_row(
            c["name"],
            str(c["srid"]),
            f"{c['n_images']:,}",
            f"{c['n_ready']:,}",
            f"{c['n_failed'] + c['n_ingest_failures']:,}",
            f"{c['n_features']:,}",
            _cells(c),
            f"{c['n_indexed_cells']:,}",
            str(c["n_runs"]),
            "-" if box is None else ",".join(f"{v:.5f}" for v in box),
        )
    out.print(table)


@app.command()
def delete(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The collection to delete.")],
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation.")] = False,
    as_json: AsJson = False,
) -> None:
    """Delete a collection: its images, cells, indexes, evaluation runs, feature shards and
    index folders. Refuses while another job (ingest, cells build, index build) holds the
    collection's lock. Evaluation folders are removed only inside the data folder.

    Example: geolocate collections delete lund --yes
    """
    settings = settings_of(ctx)
    engine = open_catalogue(settings)
    if not yes:
        if as_json:
            raise ConfigError("--json needs --yes: there is no one to ask")
        typer.confirm(f"delete collection {name!r} and all its files?", abort=True, err=True)
    removed = delete_collection(engine, settings.data_dir, name)
    if as_json:
        typer.echo(jsonio.dumps(removed.as_dict()))
        return
    rows = ", ".join(_count(n, what) for what, n in removed.rows.items()
                     if n and what != "collections")  # fmt: skip
    files = ", ".join(_count(n, what) for what, n in removed.files.items() if n)
    out.print(f"deleted collection {name!r}")
    out.print(f"rows: {rows or 'none'}")
    out.print(f"files: {files or 'none'} ({removed.bytes / 2**20:,.1f} MiB)")


def _count(n: int, many: str) -> str:
    """ "1 cell index", "3 cell indexes": the plural of the removed-things names."""
    one = many.removesuffix("es") if many.endswith("xes") else many.removesuffix("s")
    return plural(n, one, many)


def _cells(c: dict[str, object]) -> str:
    version = c["cell_set_version"]
    return "-" if version is None else f"{c['n_cells']:,} (v{version})"
