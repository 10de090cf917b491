"""`geolocate cells`: build, update, inspect and export a collection's geographic cells."""

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from geolocate import cells as api
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.progress import Reporter
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError
from geolocate.workspace import Workspace

app = typer.Typer(
    cls=Group,
    help="Geographic cells: overlapping circles that split a collection's images.\n\n"
    "Example: geolocate cells build --collection lund --n-max 10000",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

Collection = Annotated[
    str | None,
    typer.Option("--collection", "-c", help="Collection name (default: the only one with cells)."),
]
AsJson = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


def _print_report(report: api.BuildReport, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(report.as_dict()))
        return
    out.print(
        f"collection {report.collection}: {report.scheme} cell set version {report.version} "
        f"(set {report.set_id}), {report.n_cells:,} cells covering {report.n_images:,} images"
    )
    out.print(
        f"radius {report.min_radius_m:,.1f} .. {report.max_radius_m:,.1f} m, "
        f"depth up to {report.max_depth}"
    )
    if report.over_limit:
        out.print(
            f"{len(report.over_limit)} cells hold more than n_max at the minimum radius "
            f"(not split): {', '.join(map(str, report.over_limit[:20]))}"
            + (" ..." if len(report.over_limit) > 20 else "")
        )
    if report.changed:
        added, removed = report.changed.get("added", []), report.changed.get("removed", [])
        out.print(f"changed: {len(added)} cells added, {len(removed)} replaced")
        if added:
            out.print("rebuild the indexes of cells " + ", ".join(map(str, added)))
    if report.seconds:
        out.print("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in report.seconds.items()))


@app.command()
def build(
    ctx: typer.Context,
    collection: Annotated[str, typer.Option("--collection", "-c", help="Collection name.")],
    scheme: Annotated[
        str, typer.Option(help="dynamic (the paper's splitter) or fixed (grid baseline).")
    ] = "dynamic",
    n_max: Annotated[
        int, typer.Option("--n-max", help="Most images (or features) per cell.")
    ] = 10000,
    count: Annotated[str, typer.Option(help="What n_max counts: images or features.")] = "images",
    min_radius: Annotated[
        float, typer.Option("--min-radius", help="Never split below this radius (metres).")
    ] = 25.0,
    no_alternate: Annotated[
        bool,
        typer.Option("--no-alternate", help="Keep the split orientation (no 0/45 alternation)."),
    ] = False,
    radius: Annotated[
        float | None, typer.Option(help="Fixed scheme: cell radius in metres.")
    ] = None,
    spacing: Annotated[
        float | None, typer.Option(help="Fixed scheme: grid spacing in metres (default r*sqrt 2).")
    ] = None,
    connections: Annotated[
        int,
        typer.Option(
            "--connections", "--workers", help="Database connections working in parallel."
        ),
    ] = 2,
    as_json: AsJson = False,
) -> None:
    """Build a new cell set version of a collection (the previous stays until it commits).

    Example: geolocate cells build --collection lund --scheme dynamic --n-max 10000
    """
    if scheme not in ("dynamic", "fixed"):
        raise ConfigError(f"--scheme must be dynamic or fixed, got {scheme!r}")
    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=as_json) as progress:
        if scheme == "dynamic":
            options = api.DynamicOptions(
                n_max=n_max,
                count=count,
                min_radius=min_radius,
                alternate=not no_alternate,
                connections=connections,
            )
            report = api.build_dynamic(ws, options, progress, overwrite=True)
        else:
            grid = api.FixedOptions(radius=radius, spacing=spacing, connections=connections)
            report = api.build_fixed(ws, grid, progress, overwrite=True)
    _print_report(report, as_json)


@app.command()
def update(
    ctx: typer.Context,
    collection: Annotated[str, typer.Option("--collection", "-c", help="Collection name.")],
    as_json: AsJson = False,
) -> None:
    """Fold new images into the current cells; reports the cells that changed.

    Example: geolocate cells update --collection lund
    """
    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=as_json) as progress:
        report = api.update(ws, progress)
    _print_report(report, as_json)


@app.command()
def stats(
    ctx: typer.Context,
    collection: Collection = None,
    as_json: AsJson = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write cell_sizes.png and cell_map.png here.")
    ] = None,
) -> None:
    """Count, radii, size distribution and overlap ratio rho of the current cells.

    Example: geolocate cells stats --json --plot plots/
    """
    engine = open_catalogue(settings_of(ctx))
    report: dict[str, Any] = api.cell_stats(engine, collection)
    if plot is not None:
        report["plots"] = [str(p) for p in api.write_plots(engine, plot, report["collection"])]
    if as_json:
        typer.echo(json.dumps(report))
        return
    out.print(
        f"collection {report['collection']}: {report['scheme']} cells, version "
        f"{report['version']}, {report['n_cells']:,} cells over "
        f"{report['n_images_covered']:,} images"
    )
    if report["n_cells"]:
        r, s = report["radius_m"], report["n_images"]
        out.print(f"radius m: min {r['min']:,.1f}, median {r['median']:,.1f}, max {r['max']:,.1f}")
        out.print(
            f"images per cell: min {s['min']}, p10 {s['p10']:.0f}, median {s['median']:.0f}, "
            f"p90 {s['p90']:.0f}, max {s['max']}"
        )
        hist = report["size_histogram"]
        for lo, hi, n in zip(hist["edges"], hist["edges"][1:], hist["counts"], strict=False):
            out.print(f"  {lo:10,.0f} .. {hi:10,.0f}  {n}")
        out.print(
            f"overlap ratio rho = {report['rho']:.4f} (sum of areas "
            f"{report['area_sum_km2']:,.2f} km2 / union {report['area_union_km2']:,.2f} km2)"
        )
        if report["over_limit"]:
            out.print(f"{len(report['over_limit'])} cells over n_max at the minimum radius")
    for p in report.get("plots", []):
        out.print(f"wrote {p}")


@app.command()
def export(
    ctx: typer.Context,
    fmt: Annotated[str, typer.Option("--format", help="geojson (polygons) or json.")] = "geojson",
    collection: Collection = None,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="Write here instead of stdout.")
    ] = None,
) -> None:
    """Export the current cells as GeoJSON circles (QGIS) or centre/radius JSON records.

    Example: geolocate cells export --format geojson -o cells.geojson
    """
    engine = open_catalogue(settings_of(ctx))
    text = api.export(engine, fmt, collection)
    if output is None:
        typer.echo(text)
    else:
        output.write_text(text + "\n")
        out.print(f"wrote {output}")
