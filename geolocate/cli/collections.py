"""`geolocate collections`: list the catalogue's collections, delete one with its files."""

from typing import Annotated, Any

import typer
from rich.console import Console

from geolocate import jsonio
from geolocate.catalogue import collection_settings, collections
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError
from geolocate.housekeeping.delete import delete_collection
from geolocate.query.extract import MIN_SIDE
from geolocate.words import plural

app = typer.Typer(
    cls=Group,
    help="The catalogue's collections: list them, change a setting, delete one with "
    "everything it holds.\n\n"
    "Example: geolocate collections list",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


@app.command("list")
def list_(ctx: typer.Context, as_json: AsJson = False) -> None:
    """List every collection: images, features, failures, cells, indexes, runs, extent
    (west,south .. east,north).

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
    for c in found:  # one line each: readable at any width, and greppable
        failed = c["n_failed"] + c["n_ingest_failures"]
        box = c["extent_wgs84"]
        out.print(
            f"{c['name']}  EPSG:{c['srid']}  {plural(c['n_images'], 'image')} "
            f"({c['n_ready']:,} ready{f', {failed:,} failed' if failed else ''}), "
            f"{plural(c['n_features'], 'feature')}, {_cells(c)}, {plural(c['n_runs'], 'run')}"
            + ("" if c["upright"] else ", not upright")
            + _upright_note(c)
            + ("" if not c["query_params"] else f", queries {_query(c['query_params'])}")
            + (
                ""
                if box is None
                else f", extent {box[0]:.5f},{box[1]:.5f} .. {box[2]:.5f},{box[3]:.5f}"
            )
        )


@app.command("set")
def set_(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The collection to change.")],
    upright: Annotated[
        bool | None,
        typer.Option(
            "--upright/--no-upright",
            help="Whether its photos are upright: the rotation filter is absolute, or "
            "relative to each image pair (nadir drone photos, rotated phone photos).",
            show_default=False,
        ),
    ] = None,
    query_max_features: Annotated[
        int | None,
        typer.Option(
            "--query-max-features",
            help="SIFT features its queries keep (may exceed the database's: query time "
            "only); 0: as the database.",
            min=0,
            show_default=False,
        ),
    ] = None,
    query_max_side: Annotated[
        int | None,
        typer.Option(
            "--query-max-side",
            help="Long side (px) its query photos are downscaled to; 0: as the database.",
            min=0,
            show_default=False,
        ),
    ] = None,
    as_json: AsJson = False,
) -> None:
    """Change a collection's settings. They apply to the next query: no cell or index
    depends on them.

    Examples:

    \b
      geolocate collections set brighton --no-upright
      geolocate collections set lund --query-max-features 4000 --query-max-side 1600
    """
    query = {
        k: v
        for k, v in (("max_features", query_max_features), ("max_side", query_max_side))
        if v is not None
    }
    if upright is None and not query:
        raise ConfigError(
            "nothing to set: give --upright or --no-upright, or --query-max-features or "
            "--query-max-side"
        )
    if query.get("max_side", 0) and query["max_side"] < MIN_SIDE:
        raise ConfigError(f"--query-max-side {query['max_side']}: give at least {MIN_SIDE} px")
    engine = open_catalogue(settings_of(ctx))
    with engine.begin() as conn:
        col = collections.require(conn, name)
        if upright is not None:
            col = collection_settings.set_upright(conn, col, upright)
        if query:
            col = collection_settings.set_query_params(conn, col, query)
    said: list[str] = []
    if upright is not None:
        said.append(f"upright {'true' if col.upright else 'false'}")
    if query:
        said.append(f"queries {_query(col.query_params)}")
    if as_json:
        shown: dict[str, Any] = {"collection": col.name, "upright": col.upright}
        if query:
            shown["query_params"] = col.query_params
        typer.echo(jsonio.dumps(shown))
        return
    out.print(f"collection {col.name!r}: {', '.join(said)}")


def _query(params: dict[str, Any] | None) -> str:
    """How its queries extract, as `collections set` and `list` say it."""
    if not params:
        return "as the database"
    return ", ".join(f"{k.replace('_', ' ')} {v:,}" for k, v in params.items())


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
    with engine.connect() as conn:
        collections.require(conn, name)  # an unknown name is told before anyone is asked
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
    for folder in removed.left:
        err.print(
            f"warning: {folder} could not be removed (a read-only or busy filesystem?): no "
            "row points to it any more; remove it by hand"
        )


def _upright_note(c: dict[str, Any]) -> str:
    """Why a collection is not upright, or that the data disagrees with a user's choice
    (``--json`` has the evidence always)."""
    seen = c["upright_evidence"]
    if not seen or (c["upright"] and not seen.get("disagrees")):
        return ""
    share = f"{seen['rotated_share']:.0%} of {plural(seen['pairs'], 'verified pair')} rotated"
    if c["upright_source"] == "user":
        return f" (set by the user; the data disagrees: {share})" if seen.get("disagrees") else ""
    return f" ({share})"


def _count(n: int, many: str) -> str:
    """ "1 cell index", "3 cell indexes": the plural of the removed-things names."""
    one = many.removesuffix("es") if many.endswith("xes") else many.removesuffix("s")
    return plural(n, one, many)


def _cells(c: dict[str, Any]) -> str:
    if c["cell_set_version"] is None:
        return "no cells yet"
    return (
        f"{plural(c['n_cells'], 'cell')} (set version {c['cell_set_version']}, "
        f"{c['n_indexed_cells']:,} indexed)"
    )
