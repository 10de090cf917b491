"""`geolocate synth`: a synthetic geotagged city with ground truth, or positions only."""

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from geolocate.cli.group import Group
from geolocate.cli.options import Quiet, Verbose
from geolocate.cli.progress import Reporter
from geolocate.errors import ConfigError
from geolocate.synth.geo import parse_origin

app = typer.Typer(
    cls=Group,
    help="Synthetic geotagged worlds with known answers, for tests at any scale.\n\n"
    "Example: geolocate synth city /tmp/city --images 1000 --queries 100 --seed 1",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)

Origin = Annotated[str, typer.Option("--origin", help="Centre of the region, LAT,LON in degrees.")]
Extent = Annotated[
    float | None,
    typer.Option(
        "--extent-km",
        min=0.01,
        help="Side of the square region in km. Default: sized so that urban cores cover ~3%.",
        show_default=False,
    ),
]
Seed = Annotated[
    int, typer.Option("--seed", help="Random seed: same seed and arguments, same bytes.", min=0)
]
Contrast = Annotated[
    float | None,
    typer.Option(
        "--density-contrast",
        help="Images per km² in the towns over the countryside (the cell paper's urban/rural "
        "Taiwan: ~2000). Default: ~180, 85% of the images in the towns.",
        show_default=False,
        min=1.0,
    ),
]


@app.command()
def city(
    out_dir: Annotated[
        Path,
        typer.Argument(help="Folder for db/, query/, manifest.csv, world.json, roads.geojson."),
    ],
    images: Annotated[
        int, typer.Option("--images", help="Database images (12 per sample point).")
    ] = 1000,
    queries: Annotated[int, typer.Option("--queries", help="Query images.")] = 100,
    seed: Seed = 0,
    origin: Origin = "55.7047,13.1910",
    extent_km: Extent = None,
    density_contrast: Contrast = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            help="Rendering processes. Default: all cores.",
            show_default=False,
            min=1,
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the outputs of an earlier run in OUT_DIR.")
    ] = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Render a synthetic city: geotagged JPEG database and query images with ground truth.

    Examples:

    \b
      geolocate synth city /tmp/city --images 1000 --queries 100 --seed 1
      geolocate synth city /tmp/taiwan --images 10000 --queries 500 --density-contrast 2000
    """
    from geolocate.synth.city import CityParams, make_city  # cv2, scipy: only when used

    params = CityParams(
        images, queries, seed, parse_origin(origin), extent_km, workers, density_contrast
    )
    params.validate()
    with Reporter(quiet=quiet, verbose=verbose) as progress:
        result = make_city(out_dir, params, overwrite, progress)
    urban, rural = result.density_per_km2
    kinds = ", ".join(f"{n} {k}" for k, n in result.query_kinds.items()) or "none"
    out.print(
        f"{result.n_db} db and {result.n_queries} query images ({kinds}) in {out_dir} "
        f"in {result.seconds:.1f} s; images per km²: {urban:.0f} urban, {rural:.1f} rural "
        f"(contrast {urban / rural if rural else float('inf'):.0f})"
    )


@app.command()
def positions(
    out_csv: Annotated[Path, typer.Argument(help="CSV to write: path,lat,lon,heading.")],
    count: Annotated[
        int, typer.Option("--count", help="Rows (images), 12 per sample point.", min=1)
    ] = 1_000_000,
    seed: Seed = 0,
    origin: Origin = "55.7047,13.1910",
    extent_km: Extent = None,
    density_contrast: Contrast = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Write realistic database image positions without pixels, streamed in chunks.

    Example: geolocate synth positions /tmp/positions.csv --count 10000000 --seed 1
    """
    from geolocate.synth.positions import density_per_km2, write_positions

    where = parse_origin(origin)
    with Reporter(quiet=quiet, verbose=verbose) as progress:
        try:
            layout = write_positions(
                out_csv, count, seed, where, extent_km, progress, density_contrast
            )
        except OSError as exc:
            raise ConfigError(
                f"cannot write {out_csv} ({exc.strerror or exc}): check that its folder exists"
            ) from None
    urban, rural = density_per_km2(layout)
    out.print(
        f"{count} positions on {layout.n_points} sample points in a "
        f"{layout.extent_m / 1000:g} km square, {len(layout.cores)} urban cores: {out_csv}; "
        f"images per km²: {urban:.0f} urban, {rural:.1f} rural"
    )
