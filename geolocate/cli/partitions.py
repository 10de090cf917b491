"""`geolocate index build --placement ikdt|dkdt`: partition sets of the kd-tree paper."""

import json
from dataclasses import asdict

import typer
from rich.console import Console
from rich.table import Table

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.distributed import partitions as parts
from geolocate.distributed.build import build_partition_set, check_spec
from geolocate.distributed.executor import Executor, open_executor
from geolocate.distributed.site import make_site
from geolocate.ingest import catalogue
from geolocate.parallel import progress_bar

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def executor_for(settings: Settings, scheduler: str | None, workers: int, url: str, need_db: bool):  # type: ignore[no-untyped-def]
    """The engine the user asked for: --scheduler, else GEOLOCATE_DASK_SCHEDULER, else the pool."""
    site = make_site(settings.data_dir, url)
    return site, open_executor(
        scheduler if scheduler is not None else settings.dask_scheduler,
        workers,
        site,
        need_database=need_db,
        connect_timeout_s=settings.dask_connect_timeout_s,
        worker_cache_bytes=settings.worker_cache_mb << 20,
    )


def say_retries(executor: Executor) -> None:
    for retry in executor.retries:
        err.print(f"note: {retry}")


def build_partitions(
    settings: Settings,
    collection: str,
    spec: parts.PartitionSpec,
    scheduler: str | None,
    workers: int,
    fresh: bool,
    as_json: bool,
) -> None:
    check_spec(spec)
    engine = open_catalogue(settings)
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
    url = engine.url.render_as_string(hide_password=False)
    site, opened = executor_for(settings, scheduler, workers, url, need_db=True)
    with opened as executor:
        err.print(f"building on {executor.description}")
        with progress_bar(not as_json) as progress:
            task = progress.add_task("building partitions", total=None)
            report = build_partition_set(
                engine,
                site,
                col.id,
                spec,
                executor,
                fresh=fresh,
                on_planned=lambda n: progress.update(task, total=n),
                on_done=lambda _b: progress.advance(task),
            )
        say_retries(executor)
    for note in report.notes:
        err.print(f"note: {note}")
    if as_json:
        body = asdict(report)
        body["retries"] = [str(r) for r in report.retries]
        typer.echo(json.dumps(body))
        return
    title = (
        f"partition set {report.set_id}: {report.placement}, M={report.n_partitions}, "
        f"{report.source}, {report.n_images} images, {report.n_features} features"
    )
    table = Table("partition", "status", "reason", "features", "images", "seconds", title=title)
    for b in report.built:
        table.add_row(
            str(b.partition), b.status, b.reason, str(b.n_features), str(b.n_images),
            f"{b.seconds:.1f}",
        )  # fmt: skip
    if report.built:
        out.print(table)
    if report.up_to_date:
        out.print(f"up to date: partitions {', '.join(map(str, report.up_to_date))}")
    if report.top_tree_sha256:
        out.print(f"top tree sha256 {report.top_tree_sha256}")
