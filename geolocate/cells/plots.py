"""PNG figures of a cell set: the size histogram (the paper's Fig. 4) and the map (Fig. 7).

The map is drawn in metres (kilometres beyond a few km) east and north of the cell set's
centre, in the collection's metric SRID (named in the axis labels), so its numbers read as
distances. The image
positions are dots when there are few enough to see one by one, else a density raster
computed in SQL (a fixed number of bins, whatever the collection's size); the circles are
drawn on top.
"""

from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import cellsets
from geolocate.catalogue.collections import USABLE, Collection
from geolocate.catalogue.sql import DB, driver, one
from geolocate.cells.stats import CellRow, cells_of, resolve
from geolocate.errors import ConfigError
from geolocate.words import plural

BINS = 600
MAX_DOTS = 20_000  # more image positions than this are drawn as a density raster


def write_plots(engine: Engine, folder: Path, collection: str | None = None) -> list[Path]:
    """Write ``cell_sizes.png`` and ``cell_map.png`` into ``folder``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the plot folder {folder} ({exc.strerror})") from None
    with engine.connect() as conn:
        col = resolve(conn, collection)
        current = cellsets.require_current(conn, col)
        cells = cells_of(conn, current.id)
        frame = _Frame.of(conn, col, cells)
        positions = _positions(conn, col, frame)
    title = f"{col.name}: {current.scheme} cells, version {current.version}"
    return [
        _histogram(cells, folder / "cell_sizes.png", title),
        _map(cells, positions, frame, folder / "cell_map.png", title),
    ]


class _Frame:
    """The map's square frame around the cells, its centre, and the centre in WGS84."""

    def __init__(self, col: Collection, x0: float, x1: float, y0: float, y1: float) -> None:
        self.srid = col.srid
        self.cx, self.cy = (x0 + x1) / 2, (y0 + y1) / 2
        self.half = max(x1 - x0, y1 - y0) / 2 * 1.04  # a little room around the circles
        self.scale, self.unit = (1.0, "metres") if self.half < 1500 else (1000.0, "km")
        self.lat = self.lon = 0.0

    @classmethod
    def of(cls, conn: DB, col: Collection, cells: list[CellRow]) -> "_Frame":
        frame = cls(
            col,
            min(c.x - c.radius_m for c in cells),
            max(c.x + c.radius_m for c in cells),
            min(c.y - c.radius_m for c in cells),
            max(c.y + c.radius_m for c in cells),
        )
        row = one(
            conn,
            "SELECT ST_Y(p) AS lat, ST_X(p) AS lon FROM (SELECT ST_Transform("
            "ST_SetSRID(ST_MakePoint(%(x)s, %(y)s), %(s)s), 4326) AS p) q",
            {"x": frame.cx, "y": frame.cy, "s": col.srid},
        )
        assert row is not None
        frame.lat, frame.lon = float(row.lat), float(row.lon)
        return frame

    def local(self, x: Any, y: Any) -> tuple[Any, Any]:
        """Planar metres to the map's units from its centre."""
        return (np.asarray(x) - self.cx) / self.scale, (np.asarray(y) - self.cy) / self.scale


def _positions(conn: DB, col: Collection, frame: _Frame) -> tuple[str, Any]:
    """("dots", (n, 2) metres) for a few images, else ("raster", (grid, extent))."""
    n = one(
        conn,
        f"SELECT count(*) AS n FROM images WHERE collection_id = %(c)s AND {USABLE} "
        "AND geom IS NOT NULL",
        {"c": col.id},
    )
    if n is not None and n.n <= MAX_DOTS:
        found = driver(conn).execute(
            f"SELECT ST_X(geom), ST_Y(geom) FROM images WHERE collection_id = %(c)s AND {USABLE} "
            "AND geom IS NOT NULL",
            {"c": col.id},
        )
        return "dots", np.array(found.fetchall(), dtype=float).reshape(-1, 2)
    x0, y0 = frame.cx - frame.half, frame.cy - frame.half
    step = 2 * frame.half / BINS
    rows = (
        driver(conn)
        .execute(
            "SELECT floor((ST_X(geom) - %(x0)s) / %(s)s)::int, "
            "floor((ST_Y(geom) - %(y0)s) / %(s)s)::int, "
            f"count(*) FROM images WHERE collection_id = %(c)s AND {USABLE} GROUP BY 1, 2",
            {"x0": x0, "y0": y0, "s": step, "c": col.id},
        )
        .fetchall()
    )
    grid = np.zeros((BINS, BINS))
    for i, j, count in rows:
        if 0 <= i < BINS and 0 <= j < BINS:
            grid[j, i] = count
    return "raster", grid


def _integer_ticks(ax: Any) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def _size_bins(values: list[int]) -> Any:
    """Whole-number bins: one per size when there are few sizes, else ~40 equal ones."""
    lo, hi = min(values), max(values)
    width = max(1, int(np.ceil((hi - lo + 1) / 40)))
    return np.arange(lo, hi + width + 1, width) - 0.5


def _histogram(cells: list[CellRow], path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    sizes = [c.n_images for c in cells]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.hist(sizes, bins=_size_bins(sizes), color="#3b6ea8", edgecolor="white")
    _integer_ticks(ax)
    ax.set_xlabel("images per cell")
    ax.set_ylabel("cells")
    ax.set_title(f"{title}: cell sizes ({plural(len(cells), 'cell')})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _map(
    cells: list[CellRow], positions: tuple[str, Any], frame: _Frame, path: Path, title: str
) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8, 8.4))
    half = frame.half / frame.scale
    kind, data = positions
    handles: list[Any] = []
    if kind == "dots":
        x, y = frame.local(data[:, 0], data[:, 1])
        size = 12 if len(data) < 500 else 4 if len(data) < 5000 else 1
        ax.scatter(x, y, s=size, color="#222222", linewidths=0, zorder=3)
        label = f"image positions ({len(data):,})"
        handles.append(Line2D([], [], marker="o", color="#222222", linestyle="", label=label))
    else:
        ax.imshow(np.log1p(data), origin="lower", extent=(-half, half, -half, half),
                  cmap="Greys", interpolation="nearest")  # fmt: skip
        handles.append(Line2D([], [], marker="s", color="#777777", linestyle="",
                              label="image density (log scale)"))  # fmt: skip
    xs, ys = frame.local([c.x for c in cells], [c.y for c in cells])
    patches = [
        Circle((x, y), c.radius_m / frame.scale) for x, y, c in zip(xs, ys, cells, strict=True)
    ]
    ax.add_collection(
        PatchCollection(patches, facecolor="none", edgecolor="#d0452b", linewidth=0.6, alpha=0.8)
    )
    handles.append(Line2D([], [], color="#d0452b", label=f"cells ({len(cells):,})"))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_xlabel(f"{frame.unit} east of the centre (EPSG:{frame.srid})")
    ax.set_ylabel(f"{frame.unit} north of the centre (EPSG:{frame.srid})")
    ax.set_title(
        f"{title}: {plural(len(cells), 'circle')} over the image positions\n"
        f"centre {frame.lat:.5f}, {frame.lon:.5f} (lat, lon)",
        fontsize="medium",
    )
    ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def write_size_histograms(
    engine: Engine, set_ids: dict[str, int], path: Path, title: str = "images per cell"
) -> Path:
    """The paper's Fig. 4 for several cell sets: one panel per set, the same bins and scale.

    ``set_ids`` maps a panel title (e.g. "fixed, r = 400 m") to a cell set id. The bins are
    logarithmic when the sizes span more than a factor of 20, as fixed cells over towns and
    countryside do, so both the small and the crowded cells stay visible.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the plot folder {path.parent} ({exc.strerror})") from None
    with engine.connect() as conn:
        sizes = {name: [c.n_images for c in cells_of(conn, sid)] for name, sid in set_ids.items()}
    every = [n for values in sizes.values() for n in values] or [1]
    lo, hi = max(1, min(every)), max(every)
    log = hi > 20 * lo
    bins = np.geomspace(lo, hi + 1, 30) if log else np.linspace(0, hi + 1, 30)
    fig, axes = plt.subplots(
        1, len(sizes), figsize=(4.2 * len(sizes), 3.8), sharex=True, squeeze=False
    )
    for ax, (name, values) in zip(axes[0], sizes.items(), strict=True):
        ax.hist(values, bins=bins, color="#3b6ea8", edgecolor="white")
        if log:
            ax.set_xscale("log")
        else:
            _integer_ticks(ax)
        ax.set_xlabel("images per cell")
        ax.set_ylabel("cells")
        biggest = max(values) if values else 0
        counted = f"{plural(len(values), 'cell')}, largest {biggest:,}"
        ax.set_title(f"{name}\n{counted}", fontsize="medium")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
