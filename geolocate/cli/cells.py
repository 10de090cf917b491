"""`geolocate cells`: build, update, inspect and export a collection's geographic cells."""

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from geolocate import cells as api
from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.cli.options import AsJson, Collection, Quiet, Verbose
from geolocate.cli.progress import Reporter
from geolocate.words import plural
from geolocate.workspace import Workspace

app = typer.Typer(
    cls=Group,
    help="Geographic cells: overlapping circles that split a collection's images.\n\n"
    "Example: geolocate cells build --collection lund --n-max 10000",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


class Scheme(StrEnum):
    dynamic = "dynamic"
    fixed = "fixed"


class Count(StrEnum):
    images = "images"
    features = "features"


class Format(StrEnum):
    geojson = "geojson"
    json = "json"


def _print_report(report: api.BuildReport, as_json: bool) -> None:
    if as_json:
        typer.echo(jsonio.dumps(report.as_dict()))
        return
    out.print(
        f"collection {report.collection}: {report.scheme} cell set version {report.version} "
        f"(set {report.set_id}), {plural(report.n_cells, 'cell')} covering "
        f"{plural(report.n_images, 'image')}"
    )
    out.print(
        f"radius {report.min_radius_m:,.1f} .. {report.max_radius_m:,.1f} m, "
        f"depth up to {report.max_depth}"
    )
    if report.over_limit:
        out.print(
            f"{plural(len(report.over_limit), 'cell holds', 'cells hold')} more than n_max at "
            "the minimum radius "
            f"(not split): {', '.join(map(str, report.over_limit[:20]))}"
            + (" ..." if len(report.over_limit) > 20 else "")
        )
    if report.changed:
        added, removed = report.changed.get("added", []), report.changed.get("removed", [])
        out.print(f"changed: {plural(len(added), 'cell')} added, {len(removed)} replaced")
        if added:
            out.print("rebuild the indexes of cells " + ", ".join(map(str, added)))
    if report.seconds:
        out.print("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in report.seconds.items()))


@app.command()
def build(
    ctx: typer.Context,
    collection: Collection = None,
    scheme: Annotated[
        Scheme,
        typer.Option("--scheme", help="dynamic (the paper's splitter) or fixed (grid baseline)."),
    ] = Scheme.dynamic,
    n_max: Annotated[
        int, typer.Option("--n-max", help="Most images (or features) per cell.")
    ] = 10000,
    count: Annotated[
        Count, typer.Option("--count", help="What n_max counts: images or features.")
    ] = Count.images,
    min_radius: Annotated[
        float, typer.Option("--min-radius", help="Never split below this radius (metres).")
    ] = 25.0,
    no_alternate: Annotated[
        bool,
        typer.Option("--no-alternate", help="Keep the split orientation (no 0/45 alternation)."),
    ] = False,
    radius: Annotated[
        float | None, typer.Option("--radius", help="Fixed scheme: cell radius in metres.")
    ] = None,
    spacing: Annotated[
        float | None,
        typer.Option("--spacing", help="Fixed scheme: grid spacing in metres (default r*sqrt 2)."),
    ] = None,
    connections: Annotated[
        int,
        typer.Option(
            "--connections",
            help="Database connections working in parallel (was --workers).",
            min=1,
        ),
    ] = 2,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Build a new cell set version of a collection (the previous stays until it commits).

    Example: geolocate cells build --collection lund --scheme dynamic --n-max 10000
    """
    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        if scheme is Scheme.dynamic:
            options = api.DynamicOptions(
                n_max=n_max,
                count=count.value,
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
    collection: Collection = None,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Fold new images into the current cells; reports the cells that changed.

    Example: geolocate cells update --collection lund
    """
    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=quiet or as_json, verbose=verbose) as progress:
        report = api.update(ws, progress)
    _print_report(report, as_json)


@app.command()
def stats(
    ctx: typer.Context,
    collection: Collection = None,
    as_json: AsJson = False,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", help="Write cell_sizes.png and cell_map.png into this folder."
        ),
    ] = None,
) -> None:
    """Count, radii, size distribution and overlap ratio rho of the current cells.

    Example: geolocate cells stats -c lund --json -o plots/
    """
    ws = Workspace.open(settings_of(ctx), collection)
    report: dict[str, Any] = api.cell_stats(ws.engine, ws.collection)
    if output is not None:
        report["plots"] = [str(p) for p in api.write_plots(ws.engine, output, ws.collection)]
    if as_json:
        typer.echo(jsonio.dumps(report))
        return
    out.print(
        f"collection {report['collection']}: {report['scheme']} cells, version "
        f"{report['version']}, {plural(report['n_cells'], 'cell')} over "
        f"{plural(report['n_images_covered'], 'image')}"
    )
    if report["n_cells"]:
        r, s = report["radius_m"], report["n_images"]
        out.print(f"radius m: min {r['min']:,.1f}, median {r['median']:,.1f}, max {r['max']:,.1f}")
        out.print(
            f"images per cell: min {s['min']}, p10 {s['p10']:.0f}, median {s['median']:.0f}, "
            f"p90 {s['p90']:.0f}, max {s['max']}"
        )
        for line in api.histogram_lines(report["size_histogram"]):
            out.print(line)
        out.print(
            f"overlap ratio rho = {report['rho']:.4f} (sum of areas "
            f"{report['area_sum_km2']:,.2f} km2 / union {report['area_union_km2']:,.2f} km2)"
        )
        if report["over_limit"]:
            out.print(
                f"{plural(len(report['over_limit']), 'cell')} over n_max at the minimum radius"
            )
    for p in report.get("plots", []):
        out.print(f"wrote {p}")


@app.command()
def export(
    ctx: typer.Context,
    fmt: Annotated[
        Format,
        typer.Option(
            "--format", help="geojson (RFC 7946 polygons, lon/lat) or json (centre/radius)."
        ),
    ] = Format.geojson,
    collection: Collection = None,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="Write here instead of stdout.")
    ] = None,
) -> None:
    """Export the current cells as GeoJSON circles (QGIS) or centre/radius JSON records.

    Example: geolocate cells export -c lund --format geojson -o cells.geojson
    """
    ws = Workspace.open(settings_of(ctx), collection)
    text = api.export(ws.engine, fmt.value, ws.collection)
    if output is None:
        typer.echo(text)
    else:
        output.write_text(text + "\n")
        out.print(f"wrote {output}")
