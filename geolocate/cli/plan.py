"""`geolocate plan`: where to capture — points along roads, then a grid away from them."""

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError
from geolocate.plan.build import Views, plan_grid, plan_roads

app = typer.Typer(
    cls=Group,
    help="Plan a capture campaign: points every 80 m along roads with 12 views each, then "
    "a grid over the region away from them (the cell paper's Fig. 3). Stored in the "
    "catalogue (capture_plans, plan_points, gis.plan_points) and written as DIR/points.csv "
    "(one row per view) and DIR/points.geojson.\n\n"
    "Example: geolocate plan roads roads.geojson -o plan/ && "
    "geolocate plan grid region.geojson -o plan/ --plan roads",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)

OutDir = Annotated[
    Path, typer.Option("--output", "-o", help="Folder for points.csv and points.geojson.")
]
Spacing = Annotated[
    float, typer.Option("--spacing", help="Metres between points (in the local UTM zone).")
]
PlanName = Annotated[
    str | None,
    typer.Option(
        "--plan",
        help="The plan to make or extend. Default: the input file's name without extension.",
        show_default=False,
    ),
]
Headings = Annotated[
    int | None,
    typer.Option(
        "--headings",
        help="Views per point, evenly over 360° (default: the plan's, else 12).",
        show_default=False,
    ),
]
Fov = Annotated[
    float | None,
    typer.Option(
        "--fov",
        help="Field of view of each view, degrees (default: the plan's, else 67).",
        show_default=False,
    ),
]
Size = Annotated[
    str | None,
    typer.Option(
        "--size",
        help="WIDTHxHEIGHT of each view (default: the plan's, else 640x640).",
        show_default=False,
    ),
]
MaxPoints = Annotated[
    int, typer.Option("--max-points", help="Refuse a plan that would make more points.")
]


def _views(headings: int | None, fov: float | None, size: str | None) -> Views:
    width = height = None
    if size is not None:
        parts = size.lower().split("x")
        if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
            raise ConfigError(f"--size {size!r} is not WIDTHxHEIGHT in pixels, e.g. 640x640")
        width, height = int(parts[0]), int(parts[1])
    return Views(headings=headings, fov_deg=fov, width=width, height=height)


def _print(report: dict[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(jsonio.dumps(report))
        return
    out.print(
        f"plan {report['plan']} (EPSG:{report['srid']}): {report['n_road_points']:,} road "
        f"points, {report['n_grid_points']:,} grid points, {report['n_views']:,} views of "
        f"{report['width']}x{report['height']} at {report['fov_deg']:g}°: {report['csv']}, "
        f"{report['geojson']}"
    )


@app.command("roads")
def roads(
    ctx: typer.Context,
    roads_file: Annotated[
        Path,
        typer.Argument(
            metavar="ROADS",
            help="GeoJSON of LineStrings/MultiLineStrings (WGS84), or an OpenStreetMap "
            "extract (.osm.pbf: its highway=* ways).",
        ),
    ],
    output: OutDir,
    spacing_m: Spacing = 80.0,
    headings: Headings = None,
    fov: Fov = None,
    size: Size = None,
    highway: Annotated[
        str | None,
        typer.Option(
            "--highway",
            help="OSM extracts: only these highway classes, comma separated "
            "(e.g. primary,secondary,residential). Default: every highway=* way.",
            show_default=False,
        ),
    ] = None,
    plan: PlanName = None,
    max_points: MaxPoints = 1_000_000,
    as_json: AsJson = False,
) -> None:
    """Points every --spacing metres along every road, one where roads meet, none closer
    than half the spacing to another (roads side by side). Replaces the plan's points.

    Example: geolocate plan roads lund.osm.pbf -o plan/ --highway residential,tertiary
    """
    classes = None
    if highway is not None:
        classes = frozenset(c.strip() for c in highway.split(",") if c.strip())
        if not classes:
            raise ConfigError("--highway is empty: give classes such as primary,residential")
    engine = open_catalogue(settings_of(ctx))
    try:
        report = plan_roads(
            engine,
            roads_file,
            output,
            name=plan,
            spacing_m=spacing_m,
            views=_views(headings, fov, size),
            highway=classes,
            max_points=max_points,
        )
    finally:
        engine.dispose()
    _print(report, as_json)


@app.command("grid")
def grid(
    ctx: typer.Context,
    region: Annotated[
        Path,
        typer.Argument(metavar="REGION", help="GeoJSON with the Polygon(s) to cover (WGS84)."),
    ],
    output: OutDir,
    spacing_m: Spacing = 80.0,
    away_m: Annotated[
        float,
        typer.Option(
            "--away-from-roads", help="Leave out grid points this close (m) to a road point."
        ),
    ] = 40.0,
    headings: Headings = None,
    fov: Fov = None,
    size: Size = None,
    plan: PlanName = None,
    max_points: MaxPoints = 1_000_000,
    as_json: AsJson = False,
) -> None:
    """A square grid over the region, minus the points within --away-from-roads of the
    plan's road points. Replaces the plan's grid; its road points stay.

    Example: geolocate plan grid region.geojson -o plan/ --plan lund --spacing 80
    """
    engine = open_catalogue(settings_of(ctx))
    try:
        report = plan_grid(
            engine,
            region,
            output,
            name=plan,
            spacing_m=spacing_m,
            away_m=away_m,
            views=_views(headings, fov, size),
            max_points=max_points,
        )
    finally:
        engine.dispose()
    _print(report, as_json)
