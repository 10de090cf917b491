"""`geolocate ingest` and `geolocate features`: photos into the catalogue and feature store."""

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from geolocate import jsonio
from geolocate.catalogue import collections
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson, Collection, Quiet, Role, Verbose, Workers
from geolocate.cli.progress import Reporter
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.errors import CollectionNotFound, ConfigError, InvalidOption, NotReady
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
from geolocate.words import plural
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

features_app = typer.Typer(
    cls=Group,
    help="Feature store: extract SIFT features for registered images, repair damaged "
    "shards.\n\nExample: geolocate features extract --collection lund",
    no_args_is_help=True,
)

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


def ingest(
    ctx: typer.Context,
    sources: Annotated[
        list[Path] | None,
        typer.Argument(help="Folders of geotagged photos (recursive), photos, or manifest CSVs."),
    ] = None,
    collection: Collection = None,
    srid: Annotated[
        int | None,
        typer.Option(
            "--srid", help="Metric SRID of a new collection (default: its UTM zone).", min=1
        ),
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
        Role | None,
        typer.Option(
            "--role",
            help="Manifests with a role column: which rows to ingest. Default: db (the query "
            "rows must not be in the database they are tested against).",
            show_default=False,
        ),
    ] = None,
    report: Annotated[
        bool, typer.Option("--report", help="List the collection's stored failures and exit.")
    ] = False,
    upright: Annotated[
        bool | None,
        typer.Option(
            "--upright/--no-upright",
            help="Whether the collection's photos are upright (street level): the rotation "
            "filter is absolute, or relative to each image pair (nadir drone photos). "
            "Default: as the collection is set (a new one: upright).",
            show_default=False,
        ),
    ] = None,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Ingest geotagged photos: positions into the catalogue, SIFT features into shards.

    SOURCE is a folder (JPEG, PNG, TIFF with EXIF GPS), a photo, or a manifest CSV with
    columns path,lat,lon[,heading,alt_m,role] (paths relative to the manifest; with a role
    column only the db rows unless --role says otherwise). Re-running is harmless: photos
    already stored (same content) are skipped. Exit code 0 when every item was ingested, 3
    when some failed (the rest are stored; see --report).

    Examples:

    \b
      geolocate ingest ~/photos/lund --collection lund
      geolocate ingest lund/manifest.csv -c lund            # its db rows
      geolocate ingest --report -c lund
    """
    settings = settings_of(ctx)
    if report:
        _report(settings, collection, as_json)
        return
    if not sources:
        raise ConfigError("give at least one SOURCE folder, photo or manifest (or --report)")
    try:
        ws = Workspace.open(settings, collection)
    except NotReady:  # no -c and no collection yet: the first ingest names one
        raise InvalidOption(
            "collection", None, "must be given: it names the collection this creates"
        ) from None
    options = IngestOptions(
        srid=srid,
        positions_only=positions_only,
        workers=workers,
        max_side=max_side,
        max_features=max_features,
        max_pixels=max_pixels,
        batch_size=batch_size,
        allow_outside=allow_outside,
        role=role.value if role else None,
        upright=upright,
    )
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        summary = run_ingest(ws, sources, options, progress)
    _finish(ws, summary, as_json)


def _report(settings: Settings, collection: str | None, as_json: bool) -> None:
    """The stored failures, also of a collection whose every photo failed (never created)."""
    engine = open_catalogue(settings)
    with engine.connect() as conn:
        name = collection or collections.default_name(conn)
        col = collections.find(conn, name)
        rows = catalogue.failure_report(conn, col.id if col else None, name)
        if col is None and not rows:
            raise CollectionNotFound(name, collections.names(conn))
    if as_json:
        typer.echo(jsonio.dumps(rows))
        return
    for row in rows:
        out.print(f"{row['reason']:16} {row['path']}  {row['detail']}")
    out.print(f"{plural(len(rows), 'failure')} stored for collection {name!r}")
    if col is None:
        out.print(f"collection {name!r} was not created: no photo of it could be ingested yet")


@features_app.command("extract")
def extract(
    ctx: typer.Context,
    collection: Collection = None,
    workers: Workers = 0,
    max_side: MaxSide = DEFAULT_MAX_SIDE,
    max_features: MaxFeatures = DEFAULT_MAX_FEATURES,
    max_pixels: MaxPixels = DEFAULT_MAX_PIXELS,
    batch_size: BatchSize = 64,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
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
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        summary = extract_pending(ws, options, progress)
    _finish(ws, summary, as_json)


@features_app.command("repair")
def repair(
    ctx: typer.Context,
    collection: Collection = None,
    workers: Workers = 0,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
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
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        report = run_repair(ws, workers_or_all(workers), progress)
    if as_json:
        typer.echo(jsonio.dumps(report.as_dict()))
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


def _finish(ws: Workspace, summary: IngestSummary, as_json: bool) -> None:
    created = ws.find() is not None
    if as_json:
        typer.echo(jsonio.dumps({**summary.as_dict(), "collection_exists": created}))
    else:
        table = Table(title=f"collection {summary.collection}", show_header=False)
        table.add_row("ingested", str(summary.ingested))
        table.add_row("already present", str(summary.present))
        table.add_row("duplicates (same content, other path)", str(len(summary.duplicates)))
        for reason, count in summary.failed_by_reason.items():
            table.add_row(f"failed: {reason}", str(count))
        for found, count in summary.skipped_by_role.items():
            table.add_row(f"skipped: role {found} (not {summary.role})", str(count))
        table.add_row("features stored", str(summary.features))
        out.print(table)
        if summary.skipped_rows:
            out.print(
                f"skipped {plural(summary.skipped_rows, 'manifest row')} whose role is not "
                f"{summary.role} (--role all takes every row)"
            )
        for path, other in summary.duplicates[:20]:
            out.print(f"duplicate: {path} = {other}")
        for _path, error in summary.failures[:20]:
            err.print(f"failed ({error.reason}): {error}")
        if len(summary.failures) > 20:
            err.print(
                f"... and {len(summary.failures) - 20} more: "
                f"geolocate ingest --report -c {summary.collection}"
            )
        if summary.failures and not created:
            err.print(
                f"no photo could be ingested, so collection {summary.collection!r} was not "
                "created; its failures are stored under its name (--report shows them)"
            )
        if summary.suggest_not_upright:
            err.print(
                f"note: {plural(summary.drone_photos, 'photo')} say in their EXIF that a drone "
                "took them; if they look straight down or turn freely, match them without the "
                f"upright assumption: geolocate collections set {summary.collection} --no-upright"
            )
        if "too-large" in summary.failed_by_reason:
            err.print("photos over the pixel limit: raise it with --max-pixels if they are genuine")
    if summary.exit_code:
        raise typer.Exit(EXIT_SOME_FAILED)
