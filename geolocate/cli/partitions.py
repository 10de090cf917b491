"""`geolocate index build --placement ikdt|dkdt`: partition sets of the kd-tree paper."""

import json
from dataclasses import asdict

import typer
from rich.console import Console
from rich.table import Table

from geolocate.cli.progress import Reporter
from geolocate.config import Settings
from geolocate.distributed import partitions as parts
from geolocate.distributed.build import build_partition_set, check_spec
from geolocate.distributed.executor import Executor, executor_for
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def say_retries(executor: Executor) -> None:
    for retry in executor.retries:
        err.print(f"note: {retry}")


def build_partitions(
    settings: Settings,
    ws: Workspace,
    spec: parts.PartitionSpec,
    scheduler: str | None,
    workers: int,
    fresh: bool,
    as_json: bool,
    quiet: bool,
) -> None:
    check_spec(spec)
    ws.require()
    site, opened = executor_for(settings, scheduler, workers, ws.url, need_db=True)
    with opened as executor:
        with Reporter(quiet=quiet or as_json) as progress:
            progress.note(f"building on {executor.description}")
            report = build_partition_set(ws, site, spec, executor, progress, overwrite=fresh)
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
