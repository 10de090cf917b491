"""`geolocate index`: the per-cell FLANN indexes of a collection."""

from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate import jsonio
from geolocate.catalogue import cellsets, collections
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import (
    AsJson,
    Collection,
    Insecure,
    Quiet,
    Scheduler,
    Verbose,
    Workers,
    dask_settings,
)
from geolocate.cli.partitions import build_partitions, say_retries
from geolocate.cli.progress import Reporter
from geolocate.distributed.executor import executor_for
from geolocate.distributed.partitions import PartitionSpec
from geolocate.errors import ConfigError
from geolocate.index.build import IndexOptions, build_indexes, set_params
from geolocate.index.flann import PARTITION_TREES, IndexParams
from geolocate.index.folder import Params, params_for
from geolocate.parallel import workers_or_all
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
    backend: Annotated[
        str | None,
        typer.Option(
            "--backend",
            help="flann (kd-trees, the default) or faiss-ivfsq8 (compact: ~150 B/feature). "
            "Default: what the collection's indexes use.",
        ),
    ] = None,
    trees: Annotated[
        int | None,
        typer.Option(
            "--trees",
            help="flann: randomized kd-trees per cell (2; searched at 192 checks) or per "
            "partition (4).",
            min=1,
        ),
    ] = None,
    nprobe: Annotated[
        int | None,
        typer.Option("--nprobe", help="faiss-ivfsq8: inverted lists probed (24).", min=1),
    ] = None,
    workers: Workers = 1,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
    placement: Annotated[
        str, typer.Option("--placement", help="cells (one index per cell), ikdt or dkdt.")
    ] = "cells",
    leaves: Annotated[
        int, typer.Option("--leaves", "-m", help="ikdt/dkdt: partitions M.", min=1)
    ] = 4,
    split: Annotated[str, typer.Option("--split", help="dkdt: median or mean.")] = "median",
    skip: Annotated[
        int, typer.Option("--skip", help="dkdt: top tree from 1 feature in K.", min=1)
    ] = 10,
    seed: Annotated[int, typer.Option("--seed", help="dkdt: split dimension draws.")] = 1,
    cell_set: Annotated[
        int | None,
        typer.Option("--cell-set", help="ikdt/dkdt: the images of this cell set (default: all)."),
    ] = None,
    fresh: Annotated[
        bool, typer.Option("--fresh", help="ikdt/dkdt: a new set even if one is built.")
    ] = False,
    scheduler: Scheduler = None,
    insecure: Insecure = False,
) -> None:
    """Build the index of every cell whose index is missing, stale or damaged.

    An index is stale when its cell's members, the backend or the parameters changed; a
    damaged one (checked against its manifest) is rebuilt, never used. A build killed
    midway leaves the previous index in service. Each cell's workers hold its descriptors
    in memory. Without --backend a collection keeps the backend its indexes use (FLANN
    for a new one).

    --placement ikdt|dkdt builds a partition set instead (the kd-tree paper): the images
    split into M partitions by image id mod M (ikdt), or by the leaves of a top tree (dkdt),
    one FLANN forest per partition. --scheduler runs the builds on Dask.

    Example: geolocate index build --collection lund --workers 2 --backend faiss-ivfsq8

    Example: geolocate index build -c lund --placement dkdt --leaves 8 --scheduler local:2
    """
    settings = dask_settings(settings_of(ctx), scheduler, insecure)
    ws = Workspace.open(settings, collection)
    if placement not in ("cells", "ikdt", "dkdt"):
        raise ConfigError(f"--placement {placement!r}: expected cells, ikdt or dkdt")
    n_workers = workers_or_all(workers)
    if placement != "cells":
        spec = PartitionSpec(
            placement, leaves, cell_set, skip, split, seed, IndexParams(trees or PARTITION_TREES)
        )
        build_partitions(settings, ws, spec, scheduler, n_workers, fresh, as_json, quiet)
        return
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
    params = _index_params(ws, backend, trees, nprobe)
    options = IndexOptions(which=which, params=params, workers=n_workers)
    _site, opened = executor_for(settings, scheduler, n_workers, ws.url, need_db=True)
    with opened as executor, Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        results = build_indexes(ws, options, progress, executor=executor)
        say_retries(executor)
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


def _index_params(
    ws: Workspace, backend: str | None, trees: int | None, nprobe: int | None
) -> Params | None:
    """The --backend's parameters; without one, the collection's own (None), or theirs
    with --trees/--nprobe changed."""
    if backend is not None:
        params_for(backend)  # an unknown name fails first, and alone
    elif trees is None and nprobe is None:
        return None  # the index stage keeps what the set's indexes use
    else:
        with ws.engine.connect() as conn:
            cell_set = cellsets.get(conn, collections.require(conn, ws.collection))
            kept = set_params(conn, cell_set.id)
        backend = "faiss-ivfsq8" if kept is not None and kept.backend == "faiss-ivfsq8" else "flann"
    if trees is not None and backend != "flann":
        raise ConfigError(f"--trees is for --backend flann, not {backend}")
    if nprobe is not None and backend != "faiss-ivfsq8":
        raise ConfigError(f"--nprobe is for --backend faiss-ivfsq8, not {backend}")
    return params_for(backend, trees=trees, nprobe=nprobe)
