"""PNG figures of a cell set: the size histogram (the paper's Fig. 4) and the map (Fig. 7).

The map draws the image positions as a density raster computed in SQL (a fixed number of
bins, whatever the collection's size), with the circles on top, in the collection's metres.
"""

from pathlib import Path

import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import cellsets
from geolocate.catalogue.collections import USABLE
from geolocate.catalogue.sql import DB, driver
from geolocate.cells.stats import CellRow, cells_of, resolve
from geolocate.errors import ConfigError

BINS = 600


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
        density, extent = _density(conn, col.id, cells)
    title = f"{col.name}: {current.scheme} cells, version {current.version}"
    return [
        _histogram(cells, folder / "cell_sizes.png", title),
        _map(cells, density, extent, folder / "cell_map.png", title),
    ]


def _density(
    conn: DB, collection_id: int, cells: list[CellRow]
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    x0 = min(c.x - c.radius_m for c in cells)
    x1 = max(c.x + c.radius_m for c in cells)
    y0 = min(c.y - c.radius_m for c in cells)
    y1 = max(c.y + c.radius_m for c in cells)
    step = max(x1 - x0, y1 - y0) / BINS
    rows = (
        driver(conn)
        .execute(
            "SELECT floor((ST_X(geom) - %(x0)s) / %(s)s)::int, "
            "floor((ST_Y(geom) - %(y0)s) / %(s)s)::int, "
            f"count(*) FROM images WHERE collection_id = %(c)s AND {USABLE} GROUP BY 1, 2",
            {"x0": x0, "y0": y0, "s": step, "c": collection_id},
        )
        .fetchall()
    )
    grid = np.zeros((BINS + 1, BINS + 1))
    for i, j, n in rows:
        if 0 <= i <= BINS and 0 <= j <= BINS:
            grid[j, i] = n
    return grid, (x0, x0 + step * (BINS + 1), y0, y0 + step * (BINS + 1))


def _histogram(cells: list[CellRow], path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.hist([c.n_images for c in cells], bins=40, color="#3b6ea8", edgecolor="white")
    ax.set_xlabel("images per cell")
    ax.set_ylabel("cells")
    ax.set_title(f"{title}: cell sizes ({len(cells)} cells)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _map(
    cells: list[CellRow],
    density: np.ndarray,
    extent: tuple[float, float, float, float],
    path: Path,
    title: str,
) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8, 8))
    ax.imshow(
        np.log1p(density), origin="lower", extent=extent, cmap="Greys", interpolation="nearest"
    )
    patches = [Circle((c.x, c.y), c.radius_m) for c in cells]
    ax.add_collection(
        PatchCollection(patches, facecolor="none", edgecolor="#d0452b", linewidth=0.4, alpha=0.8)
    )
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title}: {len(cells)} circles over the image positions")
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
        ax.set_xlabel("images per cell")
        ax.set_ylabel("cells")
        biggest = max(values) if values else 0
        ax.set_title(f"{name}\n{len(values)} cells, largest {biggest:,}", fontsize="medium")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
