"""The pictures of `geolocate coverage`: Fig. 2's histogram and a map with a scale bar."""

import json
import math
from pathlib import Path
from typing import Any


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def histogram(panels: dict[str, list[float | None]], within_m: float, path: Path) -> None:
    """How far each query is from its nearest database photo (the paper's Fig. 2): one
    panel per set of photos; a query with no such photo at all is counted in the title."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(6.4, 3.2 * len(panels)), dpi=110, squeeze=False
    )
    known = [d for ds in panels.values() for d in ds if d is not None]
    top = max([*known, within_m * 2])
    step = max(1.0, within_m / 5)
    bins = [k * step for k in range(math.ceil(top / step) + 1)]
    for ax, (name, distances) in zip(axes[:, 0], panels.items(), strict=True):
        shown = [d for d in distances if d is not None]
        inside = sum(d <= within_m for d in shown)
        ax.hist(shown, bins=bins, color="#4878a8", edgecolor="white")
        ax.axvline(within_m, color="#c0392b", linestyle="--", label=f"{within_m:g} m")
        ax.set_ylabel("queries")
        ax.set_title(f"{name}: {inside} of {len(distances)} queries have one within {within_m:g} m")
        ax.legend()
    axes[-1, 0].set_xlabel("distance to the nearest database photo (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _nice(length: float) -> float:
    """The largest 1, 2 or 5 x 10^k at most `length`."""
    power = 10.0 ** math.floor(math.log10(length))
    return float(max(m * power for m in (1, 2, 5) if m * power <= length))


def _path(geojson: str) -> Any:
    """A matplotlib Path of a (Multi)Polygon with its holes (even-odd filled)."""
    from matplotlib.path import Path as MplPath

    g = json.loads(geojson)
    if g["type"] not in ("Polygon", "MultiPolygon"):
        return None
    polygons = g["coordinates"] if g["type"] == "MultiPolygon" else [g["coordinates"]]
    vertices: list[list[float]] = []
    codes: list[Any] = []
    for polygon in polygons:
        for ring in polygon:
            vertices.extend(ring)
            codes.extend(
                [MplPath.MOVETO] + [MplPath.LINETO] * (len(ring) - 2) + [MplPath.CLOSEPOLY]
            )
    return MplPath(vertices, codes) if vertices else None


def coverage_map(
    found: dict[str, Any],
    images: list[tuple[float, float]],
    queries: list[tuple[float, float, bool]],
    within_m: float,
    srid: int,
    path: Path,
) -> None:
    """Covered area green, uncovered red, photos as dots, queries as crosses; metres on axes."""
    from matplotlib.patches import PathPatch

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    outline = _path(found["outline_local"])
    if outline is not None:
        ax.add_patch(
            PathPatch(
                outline,
                facecolor="#cfe8c8",
                edgecolor="#3a7d2c",
                lw=1,
                label=f"covered (a photo within {within_m:g} m)",
            )
        )
    for n, polygon in enumerate(found["polygons"]):
        shape = _path(polygon["local"])
        if shape is not None:
            ax.add_patch(
                PathPatch(
                    shape,
                    facecolor="#e8806f",
                    edgecolor="#a33",
                    lw=0.6,
                    label="uncovered" if n == 0 else None,
                )
            )
    if images:
        xs, ys = zip(*images, strict=True)
        ax.scatter(xs, ys, s=2, color="#1f4e79", label="database photos", zorder=3)
    for covered, colour, name in ((True, "#111", "query, covered"), (False, "#c00", "query, not")):
        chosen = [(x, y) for x, y, c in queries if c == covered]
        if chosen:
            qx, qy = zip(*chosen, strict=True)
            ax.scatter(qx, qy, marker="x", s=40, color=colour, label=name, zorder=4)
    nxt = found["capture_next"][:10]
    if nxt and "local" in nxt[0]:
        ax.scatter(
            *zip(*[n["local"] for n in nxt], strict=True),
            marker="*",
            s=80,
            color="#f39c12",
            edgecolor="#333",
            label="capture next (top 10)",
            zorder=5,
        )
    ax.set_aspect("equal")
    if outline is not None:  # the area, not every photo or query of the collection
        (x0, y0), (x1, y1) = outline.get_extents().get_points()
        pad = 0.04 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
    else:
        ax.autoscale_view()
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    bar = _nice((x1 - x0) / 4)
    bx, by = x0 + (x1 - x0) * 0.05, y0 + (y1 - y0) * 0.05
    ax.plot([bx, bx + bar], [by, by], color="black", lw=3, solid_capstyle="butt", zorder=6)
    label = f"{bar / 1000:g} km" if bar >= 1000 else f"{bar:g} m"
    ax.text(bx + bar / 2, by + (y1 - y0) * 0.015, label, ha="center", va="bottom", zorder=6)
    share = 1 - found["uncovered_share"]
    ax.set_title(f"{share:.0%} of the area has a database photo within {within_m:g} m")
    ax.set_xlabel(f"x (m, EPSG:{srid})")
    ax.set_ylabel(f"y (m, EPSG:{srid})")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
