"""Options that several commands share, declared once so their names and help agree.

One meaning per letter across every command: ``-c/--collection``, ``-o/--output`` (a file
or folder written), ``-j/--workers`` (processes), ``-k/--top-k``, ``-q/--quiet``,
``-v/--verbose``, ``-n/--examples``, ``-h/--help``. ``tests/test_cli.py`` walks every
command and holds it so.
"""

from enum import StrEnum
from typing import Annotated

import typer

from geolocate.config import Settings
from geolocate.query.searchers import SearchOptions

# The catalogue's ids are PostgreSQL integers: a larger number is refused as a usage error
# naming the option, rather than overflowing inside a query (NumericValueOutOfRange).
ID_MAX = 2**31 - 1

Collection = Annotated[
    str | None,
    typer.Option(
        "--collection",
        "-c",
        help="Collection name. Default: the catalogue's only collection (an error lists "
        "them when there are several).",
        show_default=False,
    ),
]
Preselect = Annotated[
    int,
    typer.Option(
        "--preselect",
        help="Where the prior leaves 8 cells or more (none: all of them), search the coarse "
        "index first and then only the cells holding its N best images (10); 0: every cell.",
        min=0,
    ),
]
Checks = Annotated[
    int | None,
    typer.Option(
        "--checks",
        help="Search budget per feature: FLANN leaves visited (default: the index's own, 128 "
        "at 4 trees, 192 at 2); faiss: scales the lists probed.",
        min=1,
        show_default=False,
    ),
]
MaxDist = Annotated[
    float,
    typer.Option("--max-dist", help="Squared L2 descriptor distance threshold.", min=1.0),
]
MinConfidence = Annotated[
    float,
    typer.Option(
        "--min-confidence", help="Below this the place is 'unknown' (0 to 1).", min=0.0, max=1.0
    ),
]
MemoryBudget = Annotated[
    int, typer.Option("--memory-budget", help="MB of cell indexes kept loaded.", min=1)
]
Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Run on Dask: local:N (a LocalCluster of N one-thread workers), "
        "tls://HOST:PORT, tcp://HOST:PORT (loopback, or with --insecure), or cluster (the "
        "one `geolocate cluster start` runs). "
        "Default: GEOLOCATE_DASK_SCHEDULER, else the local process pool.",
        show_default=False,
    ),
]
Insecure = Annotated[
    bool,
    typer.Option(
        "--insecure",
        help="Allow a plain tcp:// scheduler on another host: anyone who reaches it can run "
        "code on its workers and read the tasks (prefer tls://).",
    ),
]
Workers = Annotated[int, typer.Option("--workers", "-j", help="Processes (0: all cores).", min=0)]
AsJson = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
Quiet = Annotated[
    bool, typer.Option("--quiet", "-q", help="No progress bars or notes on stderr (errors show).")
]
Verbose = Annotated[
    bool, typer.Option("--verbose", "-v", help="Also the detail notes of each step, on stderr.")
]


class Role(StrEnum):
    """Which rows of a manifest with a role column."""

    all = "all"
    db = "db"
    query = "query"


class Placement(StrEnum):
    """Where a query searches (the kd-tree paper's placements)."""

    cells = "cells"
    ikdt = "ikdt"
    dkdt = "dkdt"


SearchPlacement = Annotated[
    Placement,
    typer.Option(
        "--placement",
        help="cells: the cells the prior selects; ikdt/dkdt: a partition set built with "
        "`index build --placement` (Independent / Distributed Kd-Trees).",
    ),
]
Leaves = Annotated[
    int | None,
    typer.Option(
        "--leaves", "-m", help="ikdt/dkdt: the set with M partitions (default: the newest).", min=1
    ),
]
Budget = Annotated[
    int | None,
    typer.Option(
        "--budget",
        help="ikdt/dkdt: backtracking checks B per query feature, shared by the indexes it "
        "visits (default: --checks).",
        min=1,
        show_default=False,
    ),
]
DistanceThreshold = Annotated[
    float,
    typer.Option(
        "--st", help="dkdt: S_t, descriptor units (0-255) a feature may lie past a split.", min=0.0
    ),
]


def dask_settings(settings: Settings, scheduler: str | None, insecure: bool) -> Settings:
    """The settings with --insecure applied; the one-line warning when it lets plain TCP to
    another host through."""
    if not (insecure or settings.dask_insecure):  # the flag, or GEOLOCATE_DASK_INSECURE
        return settings
    from geolocate.distributed.address import insecure_warning, parse_scheduler, plain_remote

    spec = scheduler if scheduler is not None else settings.dask_scheduler
    if spec is not None:
        kind, value = parse_scheduler(spec)
        if kind == "address" and plain_remote(str(value)):
            typer.echo(insecure_warning(str(value)), err=True)
    return settings.model_copy(update={"dask_insecure": True})


def search_options(
    settings: Settings,
    placement: Placement,
    scheduler: str | None,
    leaves: int | None,
    budget: int | None,
    st: float,
) -> SearchOptions:
    """The search of query and evaluate; the scheduler defaults to GEOLOCATE_DASK_SCHEDULER."""
    engine = scheduler if scheduler is not None else settings.dask_scheduler
    return SearchOptions(
        placement.value,
        engine,
        leaves,
        budget,
        st,
        settings.dask_connect_timeout_s,
        settings.worker_cache_mb << 20,
        settings.dask_insecure,
    )


QueryMaxFeatures = Annotated[
    int | None,
    typer.Option(
        "--max-features",
        help="SIFT features the query photo keeps; may exceed the database's (query time "
        "only, no memory). Default: the collection's query setting, else its database's.",
        min=1,
        show_default=False,
    ),
]
QueryMaxSide = Annotated[
    int | None,
    typer.Option(
        "--max-side",
        help="Downscale the query photo to this long side (px) before SIFT; may exceed the "
        "database's. Default: the collection's query setting, else its database's.",
        min=64,
        show_default=False,
    ),
]
RotatedRetry = Annotated[
    bool,
    typer.Option(
        "--rotated-retry",
        help="On an upright collection, search a query that finds nothing known once more "
        "with the rotation filter relative to each pair (a photo turned without EXIF "
        "orientation); keeps that answer when it is known.",
    ),
]
