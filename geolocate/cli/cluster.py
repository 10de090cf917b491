"""`geolocate cluster start|status|stop`: a local Dask cluster that outlives the command.

Dask is imported inside the commands: every other command starts without it.
"""

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate.cli.context import settings_of
from geolocate.cli.options import Scheduler

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

app = typer.Typer(
    help="A local Dask cluster for batch jobs and resident indexes.\n\n"
    "Example: geolocate cluster start -j 2 && geolocate index build -c lund --scheduler cluster",
    no_args_is_help=True,
)


@app.command("start")
def start(
    ctx: typer.Context,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.", min=1)] = 2,
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="Scheduler port (0: any free).")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Start a Dask scheduler and N one-thread workers that keep running after this command.

    Prints the scheduler's address (stdout). Commands use the cluster with --scheduler
    cluster (or the address, or GEOLOCATE_DASK_SCHEDULER); it is never used implicitly.
    Pids and logs are in <data folder>/cluster/.

    Example: geolocate cluster start -j 2 --json
    """
    from geolocate.distributed import cluster as local_cluster

    settings = settings_of(ctx)
    record = local_cluster.start(
        settings.data_dir, workers, host=host, port=port, cache_mb=settings.worker_cache_mb
    )
    if as_json:
        typer.echo(json.dumps(record.__dict__))
        return
    typer.echo(record.address)
    err.print(
        f"{record.n_workers} workers; use it with --scheduler cluster or "
        f"export GEOLOCATE_DASK_SCHEDULER={record.address}; stop it with `geolocate cluster stop`"
    )


@app.command("status")
def status(
    ctx: typer.Context,
    scheduler: Scheduler = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """List the workers and, per worker, the indexes it holds resident and their bytes.

    Default: the cluster `geolocate cluster start` runs for this data folder.

    Example: geolocate cluster status --json
    """
    from geolocate.distributed import cluster as local_cluster
    from geolocate.distributed.dask_engine import parse_scheduler

    settings = settings_of(ctx)
    spec = scheduler or settings.dask_scheduler or "cluster"
    kind, value = parse_scheduler(spec)
    if kind == "local":
        raise typer.BadParameter(
            "status needs a running cluster, not local:N", param_hint="--scheduler"
        )
    address = local_cluster.recorded_address(settings.data_dir) if kind == "cluster" else str(value)
    report = local_cluster.status(address, settings.dask_connect_timeout_s)
    if as_json:
        typer.echo(json.dumps(report))
        return
    table = Table("worker", "address", "pid", "resident", "bytes", "loads", "hits", title=address)
    for w in report["workers"]:
        names = ", ".join(i["index"] for i in w.get("indexes", [])) or "-"
        table.add_row(
            w["name"], w["address"], str(w.get("pid", "?")), names,
            str(w.get("resident_bytes", 0)), str(w.get("loads", 0)), str(w.get("hits", 0)),
        )  # fmt: skip
    out.print(table)


@app.command("stop")
def stop(ctx: typer.Context) -> None:
    """Stop the cluster `geolocate cluster start` runs: scheduler, workers, every pid.

    Example: geolocate cluster stop
    """
    from geolocate.distributed import cluster as local_cluster

    settings = settings_of(ctx)
    record = local_cluster.stop(settings.data_dir)
    if record is None:
        err.print(f"no cluster was started from {settings.data_dir}")
        return
    err.print(
        f"stopped the cluster at {record.address} (pids {', '.join(map(str, record.pids()))})"
    )
