"""`geolocate cluster start|status|stop|certs`: a local Dask cluster that outlives the
command, and certificates for one across machines.

Dask is imported inside the commands: every other command starts without it.
"""

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate.cli.context import settings_of
from geolocate.cli.options import Insecure, Scheduler, dask_settings

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

app = typer.Typer(
    help="A local Dask cluster for batch jobs and resident indexes (TLS, on 127.0.0.1).\n\n"
    "Example: geolocate cluster start -j 2 && geolocate index build -c lund --scheduler cluster",
    no_args_is_help=True,
)


@app.command("start")
def start(
    ctx: typer.Context,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.", min=1)] = 2,
    port: Annotated[int, typer.Option("--port", help="Scheduler port (0: any free).")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Start a Dask scheduler and N one-thread workers that keep running after this command.

    Prints the scheduler's address (stdout). Commands use the cluster with --scheduler
    cluster (or the address, or GEOLOCATE_DASK_SCHEDULER); it is never used implicitly.
    Every process listens on 127.0.0.1 only and speaks TLS with certificates made for this
    start (<data folder>/cluster/tls, keys 0600); the database URL reaches the workers in
    their environment, never in a task. Pids and logs are in <data folder>/cluster/.
    For a cluster across machines see `geolocate cluster certs`.

    Example: geolocate cluster start -j 2 --json
    """
    from geolocate.distributed import cluster as local_cluster

    settings = settings_of(ctx)
    record = local_cluster.start(
        settings.data_dir,
        workers,
        port=port,
        cache_mb=settings.worker_cache_mb,
        database_url=settings.database_url,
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
    insecure: Insecure = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """List the workers and, per worker, the indexes it holds resident and their bytes.

    Default: the cluster `geolocate cluster start` runs for this data folder.

    Example: geolocate cluster status --json
    """
    from geolocate.distributed import cluster as local_cluster
    from geolocate.distributed.address import client_security, parse_scheduler

    settings = dask_settings(settings_of(ctx), scheduler, insecure)
    spec = scheduler or settings.dask_scheduler or "cluster"
    kind, value = parse_scheduler(spec)
    if kind == "local":
        raise typer.BadParameter(
            "status needs a running cluster, not local:N", param_hint="--scheduler"
        )
    address = local_cluster.recorded_address(settings.data_dir) if kind == "cluster" else str(value)
    security = client_security(address, settings.data_dir, settings.dask_insecure)
    report = local_cluster.status(address, settings.dask_connect_timeout_s, security)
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
    stopped = local_cluster.stop(settings.data_dir)
    if stopped is None:
        err.print(f"no cluster was started from {settings.data_dir}")
        return
    pids = ", ".join(map(str, stopped.pids)) or "none found"
    if stopped.record is None:
        err.print(f"the cluster record was damaged: ended its processes (pids {pids}), removed it")
        return
    err.print(f"stopped the cluster at {stopped.record.address} (pids {pids})")


@app.command("certs")
def certs(
    folder: Annotated[
        Path, typer.Argument(help="Folder to write into (created; made 0700).", show_default=False)
    ],
    force: Annotated[
        bool, typer.Option("--force", help="Replace credentials already in the folder.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Make a CA and certificates for a Dask cluster across machines (mutual TLS).

    Writes ca.pem (every process needs it), ca.key (keep it: it signs more), and
    scheduler/worker/client .pem + .key (keys 0600). Copy ca.pem and a role's pair to each
    machine; start them as the README's "The cluster's security model" shows, and point
    clients at them with DASK_DISTRIBUTED__COMM__TLS__CA_FILE, ..._CLIENT__CERT and
    ..._CLIENT__KEY (printed on stderr).

    Example: geolocate cluster certs /etc/geolocate/dask-tls
    """
    from geolocate.distributed import tls
    from geolocate.errors import ConfigError

    folder = folder.expanduser().absolute()
    if (folder / "ca.pem").exists() and not force:
        raise ConfigError(
            f"{folder} already holds credentials (ca.pem): give another folder, or --force to "
            "replace them (every machine then needs the new ones)"
        )
    made = tls.make_credentials(folder)
    files = {role: {"cert": str(f.cert), "key": str(f.key)} for role, f in made.items()}
    if as_json:
        typer.echo(json.dumps({"ca": str(folder / "ca.pem"), "roles": files}))
    else:
        typer.echo(str(folder))
    client = made["client"]
    err.print(
        f"for clients: export DASK_DISTRIBUTED__COMM__TLS__CA_FILE={client.ca} "
        f"DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT={client.cert} "
        f"DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY={client.key}"
    )
