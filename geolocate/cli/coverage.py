"""`geolocate coverage`: where the database is blind (the cell paper's Fig. 2)."""

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.options import AsJson, Collection
from geolocate.database import open_catalogue
from geolocate.plan.coverage_run import measure

out = Console(highlight=False, soft_wrap=True)


def coverage(
    ctx: typer.Context,
    collection: Collection = None,
    region: Annotated[
        Path | None,
        typer.Option(
            "--region",
            help="GeoJSON Polygon(s) to measure coverage over (WGS84).",
            show_default=False,
        ),
    ] = None,
    plan: Annotated[
        str | None,
        typer.Option(
            "--plan",
            help="A capture plan: measure over its points, each widened "
            "by --within; rank its points for capture next.",
            show_default=False,
        ),
    ] = None,
    queries: Annotated[
        Path | None,
        typer.Option(
            "--queries",
            help="Query positions: a CSV path,lat,lon[,role] (with a "
            "role column, only 'query' rows) or a folder of geotagged photos.",
            show_default=False,
        ),
    ] = None,
    within_m: Annotated[
        float,
        typer.Option("--within", help="A place is covered with a database photo this close (m)."),
    ] = 50.0,
    resolution_m: Annotated[
        float | None,
        typer.Option(
            "--resolution",
            help="Grid cell size (m) over the area. Default: --within / 5.",
            show_default=False,
        ),
    ] = None,
    top: Annotated[
        int, typer.Option("--top", help="How many 'capture next' points to list.", min=1)
    ] = 20,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Folder for distances.csv/png, uncovered.geojson, "
            "coverage.png and capture-next.csv.",
            show_default=False,
        ),
    ] = None,
    as_json: AsJson = False,
) -> None:
    """How far each query is from its nearest database photo, and which part of a region
    or plan has no photo within --within m: uncovered polygons, a map, and the points to
    capture next.

    Example: geolocate coverage -c lund --queries lund/manifest.csv --region lund.geojson -o cov/
    """
    engine = open_catalogue(settings_of(ctx))
    try:
        report = measure(
            engine,
            collection,
            region=region,
            plan=plan,
            queries=queries,
            within_m=within_m,
            resolution_m=resolution_m,
            top=top,
            out_dir=output,
        )
    finally:
        engine.dispose()
    if as_json:
        typer.echo(jsonio.dumps(report))
        return
    _print(report)


def _print(report: dict[str, Any]) -> None:
    within = report["within_m"]
    if q := report.get("queries"):
        median = q["median_distance_m"]
        out.print(
            f"queries: {q['n_within']} of {q['n']} ({q['share_within']:.0%}) have a database "
            f"photo within {within:g} m" + ("" if median is None else f"; median {median:.1f} m")
        )
    if a := report.get("area"):
        out.print(
            f"area ({a['source']}): {a['area_m2'] / 1e6:,.3f} km², {1 - a['uncovered_share']:.1%} "
            f"within {within:g} m of a photo; {a['n_uncovered_polygons']} uncovered "
            f"polygon(s), {a['uncovered_m2'] / 1e6:,.3f} km²"
        )
        for rank, n in enumerate(a["capture_next"][:5], 1):
            out.print(
                f"  capture next {rank}: {n['lat']:.6f},{n['lon']:.6f} "
                f"({n['source']} {n['ordinal']}, {n['gain_m2']:,.0f} m² uncovered)"
            )
    for name, path in report.get("files", {}).items():
        out.print(f"{name}: {path}")
