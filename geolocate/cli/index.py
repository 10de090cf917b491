"""`geolocate index`: the per-cell FLANN indexes of a collection."""

from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson, Collection, Quiet, Verbose, Workers
from geolocate.cli.progress import Reporter
from geolocate.errors import ConfigError
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.index.flann import IndexParams
from geolocate.words import plural
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)

app = typer.Typer(
    cls=Group,
    help="Per-cell FLANN indexes.\n\nExample: geolocate index build --collection lund",
    no_args_is_help=True,
)


@app.command("build")
def build(
    ctx: typer.Context,
    collection: Collection = None,
    cells: Annotated[
        str, typer.Option("--cells", help="stale (default), all, or cell ids: 3,7,12")
    ] = "stale",
    trees: Annotated[int, typer.Option("--trees", help="Randomized kd-trees per cell.", min=1)] = 4,
    workers: Workers = 1,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Build the FLANN index of every cell whose index is missing, stale or damaged.

    An index is stale when its cell's members or the parameters changed; a damaged one
    (checked against its manifest) is rebuilt, never used. A build killed midway leaves the
    previous index in service. Each cell's workers hold its descriptors in memory.

    Example: geolocate index build --collection lund --workers 2
    """
    ws = Workspace.open(settings_of(ctx), collection)
    which: str | tuple[int, ...]
    if cells in ("stale", "all"):
        which = cells
    else:
        try:
            which = tuple(int(c) for c in cells.split(",") if c.strip())
        except ValueError:
            raise ConfigError(
                f"--cells {cells!r}: expected stale, all, or ids like 3,7,12"
            ) from None
    options = IndexOptions(which=which, params=IndexParams(trees=trees), workers=workers)
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        results = build_indexes(ws, options, progress)
    if as_json:
        typer.echo(jsonio.dumps([r.__dict__ for r in results]))
        return
    table = Table(
        "cell",
        "status",
        "reason",
        "features",
        "seconds",
        title=f"indexes of {ws.collection}: {plural(len(results), 'cell')}",
    )
    for r in results:
        table.add_row(str(r.cell_id), r.status, r.reason, f"{r.n_features:,}", f"{r.seconds:.1f}")
    out.print(table if results else f"all indexes of {ws.collection!r} are up to date")
