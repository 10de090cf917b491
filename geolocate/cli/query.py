"""`geolocate query`: where were these photos taken?"""

from pathlib import Path
from typing import Annotated

import typer
from PIL import Image
from rich.console import Console
from rich.table import Table

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.options import (
    Budget,
    Checks,
    Collection,
    DistanceThreshold,
    Insecure,
    Leaves,
    MaxDist,
    MemoryBudget,
    MinConfidence,
    Placement,
    Preselect,
    QueryMaxFeatures,
    QueryMaxSide,
    Quiet,
    RotatedRetry,
    Scheduler,
    SearchPlacement,
    Verbose,
    dask_settings,
    search_options,
)
from geolocate.cli.progress import Reporter
from geolocate.errors import ClusterError, ConfigError, GeolocateError, RejectedItem
from geolocate.evaluate.metrics import metres
from geolocate.features.image import check_regular
from geolocate.ingest.exif import gps_position
from geolocate.ingest.sources import IMAGE_SUFFIXES
from geolocate.progress import Event
from geolocate.query import prior as priors
from geolocate.query.answer import answer
from geolocate.query.draw import save_matches
from geolocate.query.match import DEFAULT_MAX_DIST_SQ, MatchParams
from geolocate.query.pipeline import DEFAULT_MEMORY_BUDGET, Localizer, QueryOptions, QueryResult
from geolocate.query.pool import PoolParams
from geolocate.query.searchers import DEFAULT_ST
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def query(
    ctx: typer.Context,
    photo: Annotated[Path | None, typer.Argument(help="The photo to localize.")] = None,
    collection: Collection = None,
    prior: Annotated[
        str | None,
        typer.Option(
            "--prior",
            help="Circle prior LAT,LON,RADIUS_M: latitude first, degrees and metres "
            "(unlike --prior-bbox, which is longitude first).",
        ),
    ] = None,
    prior_bbox: Annotated[
        str | None,
        typer.Option(
            "--prior-bbox",
            help="Box prior WEST,SOUTH,EAST,NORTH in degrees: longitude first "
            "(unlike --prior's LAT,LON).",
        ),
    ] = None,
    prior_geojson: Annotated[
        Path | None,
        typer.Option("--prior-geojson", help="GeoJSON file with the prior region (WGS84)."),
    ] = None,
    prior_exif: Annotated[
        float | None,
        typer.Option("--prior-exif", help="Circle of this radius (m) around the photo's EXIF GPS."),
    ] = None,
    top_k: Annotated[int, typer.Option("--top-k", "-k", help="Results to show.", min=1)] = 10,
    checks: Checks = MatchParams.checks,
    preselect: Preselect = MatchParams.preselect,
    max_dist: MaxDist = DEFAULT_MAX_DIST_SQ,
    min_confidence: MinConfidence = PoolParams.unknown_below,
    max_features: QueryMaxFeatures = None,
    max_side: QueryMaxSide = None,
    rotated_retry: RotatedRetry = False,
    batch: Annotated[
        Path | None,
        typer.Option("--batch", help="A folder of photos or a file listing one path a line."),
    ] = None,
    memory_budget_mb: MemoryBudget = DEFAULT_MEMORY_BUDGET >> 20,
    as_json: Annotated[
        bool, typer.Option("--json", help="JSON (JSON Lines with --batch).")
    ] = False,
    explain: Annotated[bool, typer.Option("--explain", help="Per-stage times and counts.")] = False,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Write a PNG of the query beside its best match with the RANSAC inliers "
            "(a folder, with --batch or when it exists: PHOTO-NAME.png in it).",
        ),
    ] = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
    placement: SearchPlacement = Placement.cells,
    leaves: Leaves = None,
    budget: Budget = None,
    st: DistanceThreshold = DEFAULT_ST,
    scheduler: Scheduler = None,
    insecure: Insecure = False,
) -> None:
    """Localize a photo: where was it taken?

    Matches the photo's SIFT features in the cells that intersect the prior (all cells
    without one), verifies the best candidates with fundamental-matrix RANSAC, pools the
    cells and ranks the database images. Prints the estimated position and its confidence
    and the ranked images. On a calibrated collection (`geolocate calibrate`) the
    confidence is the probability that the position is right, and "unknown" below the
    calibration's threshold; else it is the inlier-lead curve, "unknown" below
    --min-confidence. With --batch, a photo that
    fails is named on stderr (an error line with --json) and the rest go on; exit code 3.

    Examples:

    \b
      geolocate query photo.jpg -c lund --prior 55.698,13.195,300 --json
      geolocate query photo.jpg -c lund --prior-bbox 13.18,55.69,13.21,55.71
      geolocate query --batch photos/ -c lund --json > answers.jsonl
      geolocate query photo.jpg -c city --preselect 0 --explain   # every cell, no coarse index
      geolocate query photo.jpg -c lund --placement dkdt --budget 128 --scheduler cluster
      geolocate query photo.jpg -c lund --max-features 4000 --max-side 1600   # query pays

    --placement ikdt|dkdt searches a partition set (the whole collection split over M
    indexes, see `index build --placement`) instead of the cells, with the prior applied
    to the answers only; --scheduler searches on a Dask cluster, where indexes stay
    resident between queries.
    """
    settings = dask_settings(settings_of(ctx), scheduler, insecure)
    given = [p for p in (prior, prior_bbox, prior_geojson, prior_exif) if p is not None]
    if len(given) > 1:
        raise ConfigError(
            "give at most one of --prior, --prior-bbox, --prior-geojson, --prior-exif"
        )
    if (photo is None) == (batch is None):
        raise ConfigError("give one PHOTO, or --batch FOLDER|LIST")
    options = QueryOptions(
        top=top_k,
        match=MatchParams(checks=checks, max_dist_sq=max_dist, preselect=preselect),
        pool=PoolParams(unknown_below=min_confidence),
        memory_budget=memory_budget_mb << 20,
        search=search_options(settings, placement, scheduler, leaves, budget, st),
        max_features=max_features,
        max_side=max_side,
        rotated_retry=rotated_retry,
    )
    # A bad prior is bad arguments: refused before the catalogue is opened or any photo.
    fixed_prior = _prior(prior, prior_bbox, prior_geojson)
    photos = [photo] if photo is not None else _batch_photos(batch)  # type: ignore[arg-type]
    failed = 0
    with (
        Localizer(Workspace.open(settings, collection), options) as localizer,
        Reporter(quiet=quiet or batch is None, verbose=verbose) as progress,
    ):
        if localizer.calibration is None and not quiet:
            err.print(
                f"note: collection {localizer.ws.collection!r} is not calibrated: the confidence "
                f"is the inlier-lead curve, not a probability (`geolocate calibrate -c "
                f"{localizer.ws.collection}` learns one)"
            )
        for line in [] if quiet else localizer.setup_notes:
            err.print(f"note: {line}")
        progress(Event(TASK, total=len(photos)))
        for path in photos:
            try:
                if not path.exists():
                    raise RejectedItem("missing", f"{path}: no such photo")
                check_regular(path)  # a folder, FIFO or device says what it is
                the_prior = fixed_prior
                if prior_exif is not None:
                    the_prior = priors.from_exif(path, prior_exif)
                result = localizer.localize(path, the_prior)
            except (RejectedItem, GeolocateError) as exc:
                if batch is None or isinstance(exc, ClusterError):
                    raise  # a lost cluster ends the batch: the rest would fail alike
                failed += 1
                _failed(path, exc, as_json)
                continue
            finally:
                progress(Event(TASK, advance=1))
            drawn = _draw(localizer, path, result, output, batch is not None)
            if as_json:
                typer.echo(jsonio.dumps(answer(result, explain, matches_png=drawn).document()))
            else:
                _print(result, explain, drawn)
        for retry in localizer.retries:
            err.print(f"note: {retry}")
    if failed:
        raise typer.Exit(3)


TASK = "localizing"


def _failed(path: Path, exc: GeolocateError, as_json: bool) -> None:
    """A batch photo that failed: a JSON line on stdout, else one line on stderr."""
    message = str(exc)
    if as_json:
        typer.echo(jsonio.dumps({"photo": str(path), "error": message}))
        return
    # Rejections name their file already ("photos/bad.jpg: not an image"): not twice.
    err.print(message if str(path) in message else f"{path}: {message}")


def _draw(
    localizer: Localizer, path: Path, result: QueryResult, output: Path | None, batch: bool
) -> str | None:
    """Draw the best match into ``output`` (a folder with --batch); the PNG's path."""
    if output is None or not result.ranked:
        return None
    best = result.ranked[0]
    # A folder given for one photo is used as --batch uses it (it was an IsADirectoryError).
    target = output / f"{path.stem}.png" if batch or output.is_dir() else output
    truth = _exif_position(path)
    truth_m = None if truth is None else metres(truth[0], truth[1], best.place.lat, best.place.lon)
    save_matches(path, result.query_xy, Path(best.place.path), best.match, target,
                 localizer.max_side, truth_m=truth_m, truth="its GPS")  # fmt: skip
    return str(target)


def _exif_position(photo: Path) -> tuple[float, float] | None:
    """The photo's own EXIF GPS position (the truth, when it has one)."""
    try:
        with Image.open(photo) as img:
            position = gps_position(img, photo)
    except (RejectedItem, OSError):
        return None
    return position.lat, position.lon


def _batch_photos(batch: Path) -> list[Path]:
    if batch.is_dir():
        found = sorted(p for p in batch.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not found:
            kinds = ", ".join(sorted(IMAGE_SUFFIXES))
            raise ConfigError(
                f"--batch {batch}: the folder holds no photo (no {kinds} file in it or below it)"
            )
        return found
    if batch.is_file():
        return [Path(line.strip()) for line in batch.read_text().splitlines() if line.strip()]
    raise ConfigError(f"--batch {batch}: not a folder or a file listing photos")


def _prior(circle: str | None, bbox: str | None, geojson: Path | None) -> priors.Prior | None:
    """The prior every photo shares (an EXIF prior is each photo's own)."""
    if circle is not None:
        return priors.circle(circle)
    if bbox is not None:
        return priors.bbox(bbox)
    if geojson is not None:
        return priors.geojson_file(geojson)
    return None


def _print(result: QueryResult, explain: bool, drawn: str | None) -> None:
    est = result.estimate
    where = f"{est.lat:.6f}, {est.lon:.6f}" if est.lat is not None else "-"
    if est.known:
        verdict = ""
    elif not result.cells:
        verdict = "  (unknown: no cell to search, see the note)"
    elif not result.ranked:
        verdict = "  (unknown: no database image matched)"
    else:
        verdict = "  (unknown: below the confidence threshold)"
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
        out.print(jsonio.dumps(result.as_dict(True)["explain"], indent=1))
    if drawn:
        out.print(f"wrote the best match's inliers to {drawn}")
