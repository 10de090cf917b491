"""`geolocate ingest` and `geolocate features`: photos into the catalogue and feature store."""

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate.catalogue import collections
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.progress import Reporter
from geolocate.errors import ConfigError
from geolocate.features.image import DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE
from geolocate.features.sift import DEFAULT_MAX_FEATURES
from geolocate.ingest import catalogue
from geolocate.ingest.pipeline import (
    EXIT_SOME_FAILED,
    IngestOptions,
    IngestSummary,
    extract_pending,
)
from geolocate.ingest.pipeline import ingest as run_ingest
from geolocate.parallel import workers_or_all
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

features_app = typer.Typer(
    cls=Group,
    help="Feature store: extract SIFT features for registered images, repair damaged "
    "shards.\n\nExample: geolocate features extract --collection lund",
    no_args_is_help=True,
)

Collection = Annotated[str, typer.Option("--collection", "-c", help="Collection name.")]
Workers = Annotated[int, typer.Option("--workers", "-j", help="Processes (0: all cores).", min=0)]
MaxSide = Annotated[
    int, typer.Option("--max-side", help="Downscale photos whose long side exceeds this.", min=16)
]
MaxFeatures = Annotated[int, typer.Option("--max-features", help="SIFT features per image.", min=1)]
MaxPixels = Annotated[
    int, typer.Option("--max-pixels", help="Refuse larger images (decompression bombs).", min=1)
]
BatchSize = Annotated[
    int, typer.Option("--batch-size", help="Images per feature shard and commit.", min=1)
]
AsJson = Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")]


def ingest(
    ctx: typer.Context,
    sources: Annotated[
        list[Path] | None,
        typer.Argument(help="Folders of geotagged photos (recursive), photos, or manifest CSVs."),
    ] = None,
    collection: Collection = "default",
    srid: Annotated[
        int | None,
        typer.Option("--srid", help="Metric SRID of a new collection (default: its UTM zone)."),
    ] = None,
    positions_only: Annotated[
        bool,
        typer.Option("--positions-only", help="Register positions now, extract features later."),
    ] = False,
    workers: Workers = 0,
    max_side: MaxSide = DEFAULT_MAX_SIDE,
    max_features: MaxFeatures = DEFAULT_MAX_FEATURES,
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS,
    batch_size: BatchSize = 64,
    allow_outside: Annotated[
        bool,
        typer.Option(
            "--allow-outside", help="Accept manifest paths outside the manifest's folder."
        ),
    ] = False,
    role: Annotated[
        str | None,
        typer.Option("--role", help="Manifests: only rows whose role column is this (e.g. db)."),
    ] = None,
    report: Annotated[
        bool, typer.Option("--report", help="List the collection's stored failures and exit.")
    ] = False,
    as_json: AsJson = False,
    quiet: Quiet = False,
) -> None:
    """Ingest geotagged photos: positions into the catalogue, SIFT features into shards.

    SOURCE is a folder (JPEG, PNG, TIFF with EXIF GPS), a photo, or a manifest CSV with
    columns path,lat,lon[,heading,alt_m] (paths relative to the manifest). Re-running is
    harmless: photos already stored (same content) are skipped. Exit code 0 when every
    item was ingested, 3 when some failed (the rest are stored; see --report).

    Example: geolocate ingest ~/photos/lund --collection lund
    """
    ws = Workspace.open(settings_of(ctx), collection)
    if report:
        with ws.engine.connect() as conn:
            col = collections.require(conn, collection)
            rows = catalogue.failure_report(conn, col.id)
        if as_json:
            typer.echo(json.dumps(rows))
            return
        for row in rows:
            out.print(f"{row['reason']:16} {row['path']}  {row['detail']}")
        out.print(f"{len(rows)} failure(s) stored for collection {collection!r}")
        return
    if not sources:
        raise ConfigError("give at least one SOURCE folder, photo or manifest (or --report)")
    options = IngestOptions(
        srid=srid,
        positions_only=positions_only,
        workers=workers,
        max_side=max_side,
        max_features=max_features,
        max_pixels=max_pixels,
        batch_size=batch_size,
        allow_outside=allow_outside,
        role=role,
    )
    with Reporter(quiet=quiet or as_json) as progress:
        summary = run_ingest(ws, sources, options, progress)
    _finish(summary, as_json)


@features_app.command("extract")
def extract(
    ctx: typer.Context,
    collection: Collection = "default",
    workers: Workers = 0,
    max_side: MaxSide = DEFAULT_MAX_SIDE,
    max_features: MaxFeatures = DEFAULT_MAX_FEATURES,
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS,
    batch_size: BatchSize = 64,
    as_json: AsJson = False,
    quiet: Quiet = False,
) -> None:
    """Extract features for every image of the collection registered without them.

    Example: geolocate features extract --collection lund --workers 2
    """
    ws = Workspace.open(settings_of(ctx), collection)
    options = IngestOptions(
        workers=workers,
        max_side=max_side,
        max_features=max_features,
        max_pixels=max_pixels,
        batch_size=batch_size,
    )
    with Reporter(quiet=quiet or as_json) as progress:
        summary = extract_pending(ws, options, progress)
    _finish(summary, as_json)


@features_app.command("repair")
def repair(
    ctx: typer.Context,
    collection: Collection = "default",
    workers: Workers = 0,
    as_json: AsJson = False,
    quiet: Quiet = False,
) -> None:
    """Re-extract the features of images whose feature shard is missing or damaged.

    Every shard of the collection is checked against its checksum; the images of a bad
    one are read again from their photos with the collection's feature settings (same
    image ids, so cells and indexes stay valid) and the bad shard is dropped. Photos that
    are gone or changed are listed and keep no features (exit code 3): restore them and
    run `geolocate features extract`. Then `geolocate index build --cells all` rebuilds.

    Example: geolocate features repair --collection lund
    """
    from geolocate.ingest.repair import repair as run_repair

    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=quiet or as_json) as progress:
        report = run_repair(ws, workers_or_all(workers), progress)
    if as_json:
        typer.echo(json.dumps(report.as_dict()))
    else:
        for path, why in report.damaged.items():
            out.print(f"shard {path}: {why}")
        if not report.damaged:
            out.print(f"every feature shard of {collection!r} matches its checksum")
        else:
            out.print(
                f"re-extracted {report.repaired} images ({report.features} features); "
                f"{len(report.gone)} photos gone"
            )
        for path, why in report.gone:
            err.print(f"photo gone: {path}: {why}")
        if report.gone:
            err.print(
                "those images keep their rows without features: restore the photos and run "
                f"`geolocate features extract -c {collection}`"
            )
    if report.gone:
        raise typer.Exit(EXIT_SOME_FAILED)


def _finish(summary: IngestSummary, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(summary.as_dict()))
    else:
        table = Table(title=f"collection {summary.collection}", show_header=False)
        table.add_row("ingested", str(summary.ingested))
        table.add_row("already present", str(summary.present))
        table.add_row("duplicates (same content, other path)", str(len(summary.duplicates)))
        for reason, count in summary.failed_by_reason.items():
            table.add_row(f"failed: {reason}", str(count))
        table.add_row("features stored", str(summary.features))
        out.print(table)
        for path, other in summary.duplicates[:20]:
            out.print(f"duplicate: {path} = {other}")
        for _path, error in summary.failures[:20]:
            err.print(f"failed ({error.reason}): {error}")
        if len(summary.failures) > 20:
            err.print(f"... and {len(summary.failures) - 20} more: geolocate ingest --report")
        if "too-large" in summary.failed_by_reason:
            err.print("photos over the pixel limit: raise it with --max-pixels if they are genuine")
    if summary.exit_code:
        raise typer.Exit(EXIT_SOME_FAILED)
