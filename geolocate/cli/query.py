"""`geolocate index` and `geolocate query`: per-cell indexes, and localizing photos."""

import json
import os
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table
from sqlalchemy import Engine

from geolocate.cli.context import settings_of
from geolocate.cli.options import Checks, Collection, MaxDist, MemoryBudget, MinConfidence
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError, GeolocateError, RejectedItem
from geolocate.index import build as index_build
from geolocate.index.folder import Params, params_for
from geolocate.ingest import catalogue
from geolocate.ingest.sources import IMAGE_SUFFIXES
from geolocate.parallel import progress_bar
from geolocate.query import prior as priors
from geolocate.query.draw import save_matches
from geolocate.query.match import DEFAULT_MAX_DIST_SQ, MatchParams
from geolocate.query.pipeline import DEFAULT_MEMORY_BUDGET, Localizer, QueryOptions, QueryResult
from geolocate.query.pool import PoolParams

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

index_app = typer.Typer(
    help="Per-cell nearest-neighbour indexes (FLANN kd-trees, or faiss IVF-SQ8).\n\n"
    "Example: geolocate index build --collection lund",
    no_args_is_help=True,
)


@index_app.command("build")
def build(
    ctx: typer.Context,
    collection: Collection = "default",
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
        int | None, typer.Option("--trees", help="flann: randomized kd-trees per cell (4).", min=1)
    ] = None,
    nprobe: Annotated[
        int | None,
        typer.Option("--nprobe", help="faiss-ivfsq8: inverted lists probed (24).", min=1),
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", "-j", help="Cells built at once (0: all cores).", min=0)
    ] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Build the index of every cell whose index is missing, stale or damaged.

    An index is stale when its cell's members, the backend or the parameters changed; a
    damaged one (checked against its manifest) is rebuilt, never used. A build killed
    midway leaves the previous index in service. Each cell's workers hold its descriptors
    in memory. Without --backend a collection keeps the backend its indexes use (FLANN
    for a new one).

    Example: geolocate index build --collection lund --workers 2 --backend faiss-ivfsq8
    """
    settings = settings_of(ctx)
    engine = open_catalogue(settings)
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
    which: str | list[int]
    if cells in ("stale", "all"):
        which = cells
    else:
        try:
            which = [int(c) for c in cells.split(",") if c.strip()]
        except ValueError:
            raise ConfigError(
                f"--cells {cells!r}: expected stale, all, or ids like 3,7,12"
            ) from None
    params = _index_params(engine, col.id, backend, trees, nprobe)
    todo = index_build.plan(engine, settings.data_dir, col.id, which, params)
    results = []
    with progress_bar(not as_json) as progress:
        task = progress.add_task("building indexes", total=len(todo))
        for result in index_build.build_many(
            engine, settings.data_dir, col.id, todo, params, workers or os.cpu_count() or 1
        ):
            results.append(result)
            progress.advance(task)
    if as_json:
        typer.echo(json.dumps([r.__dict__ for r in results]))
        return
    table = Table(
        "cell", "status", "reason", "features", "seconds", title=f"indexes of {collection}"
    )
    for r in results:
        table.add_row(str(r.cell_id), r.status, r.reason, str(r.n_features), f"{r.seconds:.1f}")
    out.print(table if results else f"all indexes of {collection!r} are up to date")


def _index_params(
    engine: Engine, collection_id: int, backend: str | None, trees: int | None, nprobe: int | None
) -> Params:
    """The --backend's parameters; without one, the collection's own (else FLANN's)."""
    if backend is not None:
        params_for(backend)  # an unknown name fails first, and alone
    if backend is None:
        with engine.connect() as conn:
            kept = index_build.collection_params(conn, collection_id)
        if kept is not None and trees is None and nprobe is None:
            return kept
        backend = "faiss-ivfsq8" if kept is not None and kept.backend == "faiss-ivfsq8" else "flann"
    if trees is not None and backend != "flann":
        raise ConfigError(f"--trees is for --backend flann, not {backend}")
    if nprobe is not None and backend != "faiss-ivfsq8":
        raise ConfigError(f"--nprobe is for --backend faiss-ivfsq8, not {backend}")
    return params_for(backend, trees=trees, nprobe=nprobe)


def query(
    ctx: typer.Context,
    photo: Annotated[Path | None, typer.Argument(help="The photo to localize.")] = None,
    collection: Collection = "default",
    prior: Annotated[
        str | None, typer.Option("--prior", help="Circle prior: LAT,LON,RADIUS_M.")
    ] = None,
    prior_bbox: Annotated[
        str | None, typer.Option("--prior-bbox", help="Box prior: WEST,SOUTH,EAST,NORTH.")
    ] = None,
    prior_geojson: Annotated[
        Path | None, typer.Option("--prior-geojson", help="GeoJSON file with the prior region.")
    ] = None,
    prior_exif: Annotated[
        float | None,
        typer.Option("--prior-exif", help="Circle of this radius (m) around the photo's EXIF GPS."),
    ] = None,
    top: Annotated[int, typer.Option("--top", help="Results to show.", min=1)] = 10,
    checks: Checks = MatchParams.checks,
    max_dist: MaxDist = DEFAULT_MAX_DIST_SQ,
    min_confidence: MinConfidence = PoolParams.unknown_below,
    batch: Annotated[
        Path | None,
        typer.Option("--batch", help="A folder of photos or a file listing one path a line."),
    ] = None,
    memory_budget_mb: MemoryBudget = DEFAULT_MEMORY_BUDGET >> 20,
    as_json: Annotated[
        bool, typer.Option("--json", help="JSON (JSON Lines with --batch).")
    ] = False,
    explain: Annotated[bool, typer.Option("--explain", help="Per-stage times and counts.")] = False,
    save_matches_png: Annotated[
        Path | None,
        typer.Option("--save-matches", help="PNG of the query beside its best match."),
    ] = None,
) -> None:
    """Localize a photo: where was it taken?

    Matches the photo's SIFT features in the cells that intersect the prior (all cells
    without one), verifies the best candidates with fundamental-matrix RANSAC, pools the
    cells and ranks the database images. Prints the estimated position and its confidence
    ("unknown" below --min-confidence) and the ranked images.

    Example: geolocate query photo.jpg -c lund --prior 55.698,13.195,300 --json
    """
    settings = settings_of(ctx)
    given = [p for p in (prior, prior_bbox, prior_geojson, prior_exif) if p is not None]
    if len(given) > 1:
        raise ConfigError(
            "give at most one of --prior, --prior-bbox, --prior-geojson, --prior-exif"
        )
    if (photo is None) == (batch is None):
        raise ConfigError("give one PHOTO, or --batch FOLDER|LIST")
    options = QueryOptions(
        top=top,
        match=MatchParams(checks=checks, max_dist_sq=max_dist),
        pool=PoolParams(unknown_below=min_confidence),
        memory_budget=memory_budget_mb << 20,
    )
    engine = open_catalogue(settings)
    localizer = Localizer(engine, settings.data_dir, collection, options)
    photos = [photo] if photo is not None else _batch_photos(batch)  # type: ignore[arg-type]
    failed = 0
    for path in photos:
        the_prior = _prior(path, prior, prior_bbox, prior_geojson, prior_exif)
        try:
            if not path.is_file():
                raise RejectedItem("missing", f"{path}: no such photo")
            result = localizer.localize(path, the_prior)
        except (RejectedItem, GeolocateError) as exc:
            if batch is None:
                raise
            failed += 1
            typer.echo(
                json.dumps({"photo": str(path), "error": str(exc)}) if as_json else f"{path}: {exc}"
            )
            continue
        if save_matches_png is not None and result.ranked:
            best = result.ranked[0]
            target = save_matches_png if batch is None else save_matches_png / f"{path.stem}.png"
            save_matches(
                path, result.query_xy, Path(best.place.path), best.match, target, localizer.max_side
            )
        if as_json:
            typer.echo(json.dumps(result.as_dict(explain)))
        else:
            _print(result, explain)
    if failed:
        raise typer.Exit(3)


def _batch_photos(batch: Path) -> list[Path]:
    if batch.is_dir():
        return sorted(p for p in batch.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if batch.is_file():
        return [Path(line.strip()) for line in batch.read_text().splitlines() if line.strip()]
    raise ConfigError(f"--batch {batch}: not a folder or a file listing photos")


def _prior(
    photo: Path, circle: str | None, bbox: str | None, geojson: Path | None, exif: float | None
) -> priors.Prior | None:
    if circle is not None:
        return priors.circle(circle)
    if bbox is not None:
        return priors.bbox(bbox)
    if geojson is not None:
        return priors.geojson_file(geojson)
    if exif is not None:
        return priors.from_exif(photo, exif)
    return None


def _print(result: QueryResult, explain: bool) -> None:
    est = result.estimate
    where = f"{est.lat:.6f}, {est.lon:.6f}" if est.lat is not None else "-"
    verdict = "" if est.known else "  (unknown: below the confidence threshold)"
    out.print(f"{result.photo}: {where}  confidence {est.confidence:.2f}{verdict}")
    for note in result.notes:
        out.print(f"  note: {note}")
    table = Table("rank", "score", "votes", "lat", "lon", "cells", "path")
    for i, r in enumerate(result.ranked, 1):
        table.add_row(
            str(i),
            str(r.inliers),
            str(r.votes),
            f"{r.place.lat:.6f}",
            f"{r.place.lon:.6f}",
            ",".join(map(str, r.cells)),
            r.place.path,
        )
    if result.ranked:
        out.print(table)
    if explain:
        out.print(json.dumps(result.as_dict(True)["explain"], indent=1))
