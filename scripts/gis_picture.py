"""Draw a collection's gis layers as a GIS user gets them: copied out with ogr2ogr, drawn
with matplotlib (the README's picture, docs/gis_layers.png).

    python scripts/gis_picture.py -c lund -o docs/gis_layers.png

The catalogue is the one geolocate would use (GEOLOCATE_DATABASE_URL, else the embedded
one); it should hold cells and an evaluation run of the collection.
"""

import argparse
import json
import math
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
from matplotlib.patches import Polygon

from geolocate.config import Settings
from geolocate.database import resolve_url

STATUS_COLOURS = {"built": "#2b8cbe", "stale": "#fdae61", "missing": "#d7191c"}
RIGHT, WRONG = "#1a9641", "#d7191c"


def pg_source() -> str:
    url = resolve_url(Settings())
    parts = {
        "dbname": url.database,
        "host": url.host or url.query.get("host"),
        "port": url.port or url.query.get("port"),
        "user": url.username,
        "password": url.password,
    }
    return "PG:" + " ".join(f"{k}={v}" for k, v in parts.items() if v)


def layer(source: str, name: str, collection: str, folder: Path) -> list[dict[str, Any]]:
    """The layer's features of one collection, through ogr2ogr as GeoJSON."""
    out = folder / f"{name}.geojson"
    subprocess.run(
        ["ogr2ogr", "-f", "GeoJSON", str(out), source, name, "-where",
         f"collection = '{collection}'"],
        check=True,
    )  # fmt: skip
    return list(json.loads(out.read_text())["features"])


def draw(collection: str, out: Path) -> None:
    source = pg_source()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cells = layer(source, "gis.cells", collection, folder)
        images = layer(source, "gis.images", collection, folder)
        queries = layer(source, "gis.query_results", collection, folder)
    fig, ax = plt.subplots(figsize=(7.2, 5.2), dpi=100)
    for cell in sorted(cells, key=lambda f: -f["properties"]["radius_m"]):
        ring = cell["geometry"]["coordinates"][0]
        colour = STATUS_COLOURS.get(cell["properties"]["index_status"], "grey")
        ax.add_patch(Polygon(ring, closed=True, fc=colour, ec=colour, alpha=0.12, lw=1.2))
    xs = [f["geometry"]["coordinates"][0] for f in images]
    ys = [f["geometry"]["coordinates"][1] for f in images]
    ax.scatter(xs, ys, s=14, c="black", zorder=3, label=f"gis.images ({len(images)})")
    within = None
    if queries:
        run = max(f["properties"]["run_id"] for f in queries)
        drawn = [f for f in queries if f["properties"]["run_id"] == run and f["geometry"]]
        within = drawn[0]["properties"]["within_m"] if drawn else None
        for f in drawn:
            (x0, y0), (x1, y1) = f["geometry"]["coordinates"]
            colour = RIGHT if f["properties"]["right_rank"] == 1 else WRONG
            ax.annotate(
                "", (x1, y1), (x0, y0), arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.3}
            )
            ax.plot([x0], [y0], "o", mfc="none", mec=colour, ms=5, zorder=4)
    lat = sum(ys) / len(ys)
    ax.set_aspect(1 / math.cos(math.radians(lat)))  # metres the same both ways
    ax.autoscale_view()
    built = STATUS_COLOURS["built"]
    ax.plot([], [], "s", color=built, alpha=0.4, label=f"gis.cells ({len(cells)})")
    if within is not None:
        for colour, what in ((RIGHT, "right"), (WRONG, "wrong")):
            ax.plot([], [], "o", mfc="none", mec=colour, label=f"query {what} (±{within:g} m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
    ax.set_xlabel("longitude (EPSG:4326)")
    ax.set_ylabel("latitude")
    ax.set_title(
        f"{collection}: gis.cells, gis.images, gis.query_results (truth → estimate)", fontsize=10
    )
    ax.ticklabel_format(useOffset=False)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100, bbox_inches="tight")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--collection", default="lund")
    parser.add_argument("-o", "--output", type=Path, default=Path("docs/gis_layers.png"))
    args = parser.parse_args()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    draw(args.collection, args.output)
    print(args.output)


if __name__ == "__main__":
    main()
