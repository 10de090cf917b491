"""The split geometry of Section 4 of the paper, and an in-memory reference splitter.

A cell of radius r splits into four children of radius r/√2 whose centres lie r/√2 from
its centre at orientation + 0°, 90°, 180°, 270°. The offsets are written in closed form
(cardinal: (±r/√2, 0), (0, ±r/√2); diagonal: (±r/2, ±r/2)) so that every implementation
computes bit-identical centres from the same parent.

Membership is ``dx*dx + dy*dy <= (r + MEMBER_TOLERANCE_M)**2`` in planar metres. The
millimetre of tolerance matters on exact shared boundaries only: a parent's centre lies on
the rim of all four children, and without it rounding could leave an image standing there
in no child at all. The union of the children covers the parent's disc (tolerance
included), so every image stays covered down the tree.

:func:`reference_split` is an independent implementation of the same rules on numpy arrays
(a scipy kd-tree finds candidates, the exact test above decides). It exists to check the
SQL splitter and to time against; it holds every position in memory, which the SQL
splitter never does.
"""

import math
import random
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

SQRT2 = math.sqrt(2.0)
MEMBER_TOLERANCE_M = 0.001
"""An image belongs to a cell when it lies within radius + 1 mm of its centre."""
DUPLICATE_TOLERANCE_M = 0.01
"""Two cells of the same depth whose centres are within 1 cm are the same cell."""
ORIENTATIONS = (0, 45)


def child_radius(radius: float) -> float:
    return radius / SQRT2


def other_orientation(orientation: int) -> int:
    return 45 if orientation == 0 else 0


def child_centres(x: float, y: float, radius: float, orientation: int) -> list[tuple[float, float]]:
    """Centres of the four children, first at ``orientation``, then counter-clockwise."""
    if orientation == 0:
        d = radius / SQRT2
        return [(x + d, y), (x, y + d), (x - d, y), (x, y - d)]
    if orientation == 45:
        h = radius / 2.0
        return [(x + h, y + h), (x - h, y + h), (x - h, y - h), (x + h, y - h)]
    raise ValueError(f"orientation must be 0 or 45, not {orientation}")


def covered_radius(radius: float) -> float:
    """The radius the membership test uses: the cell's radius plus the tolerance."""
    return radius + MEMBER_TOLERANCE_M


def grid_offsets(radius: float, spacing: float) -> range:
    """The fixed grid's one enumeration: the offsets, in grid steps, from the square
    ``(floor(x / spacing), floor(y / spacing))`` holding a point to every grid centre
    ``(i * spacing, j * spacing)`` whose circle of ``radius`` can hold that point."""
    k = math.ceil(radius / spacing)
    return range(-k, k + 2)


def fixed_members(
    x: NDArray[np.float64], y: NDArray[np.float64], radius: float, spacing: float
) -> Iterator[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]]:
    """For each grid offset: every point's grid cell (i, j) at that offset, and whether the
    point lies inside it (the membership test of every cell build)."""
    q2 = covered_radius(radius) ** 2
    i0 = np.floor(x / spacing).astype(np.int64)
    j0 = np.floor(y / spacing).astype(np.int64)
    offsets = grid_offsets(radius, spacing)
    for di in offsets:
        ci = i0 + di
        dx = x - ci.astype(np.float64) * spacing
        for dj in offsets:
            cj = j0 + dj
            dy = y - cj.astype(np.float64) * spacing
            yield ci, cj, dx * dx + dy * dy <= q2


class CellRegistry:
    """Every cell generated so far, found again by radius and centre.

    Two cells are the same when their radii agree to the millimetre (within one tree they
    are bit-identical: every implementation divides by √2 the same number of times) and
    their centres lie within 1 cm.
    """

    def __init__(self, tolerance: float = DUPLICATE_TOLERANCE_M) -> None:
        self.tolerance = tolerance
        self._grid: dict[tuple[int, int, int], list[tuple[float, float]]] = {}

    def _key(self, radius: float, x: float, y: float) -> tuple[int, int, int]:
        return round(radius * 1000), math.floor(x / self.tolerance), math.floor(y / self.tolerance)

    def contains(self, radius: float, x: float, y: float) -> bool:
        rk, gx, gy = self._key(radius, x, y)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for ox, oy in self._grid.get((rk, gx + dx, gy + dy), ()):
                    if math.hypot(ox - x, oy - y) <= self.tolerance:
                        return True
        return False

    def add(self, radius: float, x: float, y: float) -> None:
        self._grid.setdefault(self._key(radius, x, y), []).append((x, y))

    def __len__(self) -> int:
        return sum(len(v) for v in self._grid.values())


@dataclass
class RefCell:
    """A cell of the reference splitter."""

    x: float
    y: float
    radius: float
    depth: int
    orientation: int
    size: int
    over_limit: bool = False
    members: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, np.int64))


class _Points:
    """Positions with a kd-tree, answering exact membership queries."""

    def __init__(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        from scipy.spatial import cKDTree

        self.x = np.ascontiguousarray(x, dtype=np.float64)
        self.y = np.ascontiguousarray(y, dtype=np.float64)
        self.tree = cKDTree(np.column_stack([self.x, self.y]), balanced_tree=False)

    def count(self, cx: float, cy: float, radius: float) -> int:
        """The kd-tree's own count (its distance test; may differ from the exact test in
        the last bit, which only the bench's fast mode accepts)."""
        return int(self.tree.query_ball_point((cx, cy), covered_radius(radius), return_length=True))

    def members(self, cx: float, cy: float, radius: float) -> NDArray[np.int64]:
        reach = covered_radius(radius)
        # Candidates from the tree with a margin, then the exact test every splitter shares.
        idx = np.asarray(self.tree.query_ball_point((cx, cy), reach * (1 + 1e-9) + 1e-9))
        idx = idx.astype(np.int64, copy=False)
        dx = self.x[idx] - cx
        dy = self.y[idx] - cy
        return np.sort(idx[dx * dx + dy * dy <= reach * reach])


def reference_split(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    root: tuple[float, float, float],
    *,
    n_max: int,
    weights: NDArray[np.int64] | None = None,
    min_radius: float = 0.0,
    alternate: bool = True,
    order: str = "bfs",
    seed: int = 0,
    exact_counts: bool = True,
) -> list[RefCell]:
    """Split ``root`` = (x, y, radius) by the paper's rules, all in memory.

    ``order`` picks which pending cell is split next: ``bfs`` (level by level, as the SQL
    splitter does), ``dfs`` (newest first) or ``random`` — the resulting cells must not
    depend on it. Returns the cells kept (those not split), sorted by depth and centre,
    with their members. ``exact_counts=False`` (images only) decides splits from the
    kd-tree's counts and lists members only for the cells kept — the fast mode the bench
    times; the tests use the exact test everywhere.
    """
    points = _Points(x, y)
    w = None if weights is None else np.asarray(weights, dtype=np.int64)
    fast = not exact_counts and w is None
    empty = np.empty(0, np.int64)

    def measure(cx: float, cy: float, r: float) -> tuple[int, NDArray[np.int64] | None]:
        if fast:
            n = points.count(cx, cy, r)
            return n, (points.members(cx, cy, r) if n <= n_max else None)
        idx = points.members(cx, cy, r)
        return (int(idx.size) if w is None else int(w[idx].sum())), idx

    rx, ry, r0 = root
    size, idx = measure(rx, ry, r0)
    registry = CellRegistry()
    cells = [RefCell(rx, ry, r0, 0, 0, size, members=empty if idx is None else idx)]
    registry.add(r0, rx, ry)
    pending: deque[int] = deque([0])
    rng = random.Random(seed)
    kept: list[RefCell] = []
    while pending:
        if order == "bfs":
            i = pending.popleft()
        elif order == "dfs":
            i = pending.pop()
        elif order == "random":
            pending.rotate(-rng.randrange(len(pending)))
            i = pending.popleft()
        else:
            raise ValueError(f"unknown order {order!r}")
        cell = cells[i]
        if cell.size <= n_max:
            kept.append(cell)
            continue
        r = child_radius(cell.radius)
        if r < min_radius:
            cell.over_limit = True
            if fast:
                cell.members = points.members(cell.x, cell.y, cell.radius)
            kept.append(cell)
            continue
        cell.members = empty  # split: its members are not needed any more
        orientation = other_orientation(cell.orientation) if alternate else cell.orientation
        for cx, cy in child_centres(cell.x, cell.y, cell.radius, cell.orientation):
            if registry.contains(r, cx, cy):
                continue
            registry.add(r, cx, cy)
            size, idx = measure(cx, cy, r)
            if size == 0 and (idx is None or idx.size == 0):
                continue  # empty children are dropped
            cells.append(
                RefCell(
                    cx,
                    cy,
                    r,
                    cell.depth + 1,
                    orientation,
                    size,
                    members=empty if idx is None else idx,
                )
            )
            pending.append(len(cells) - 1)
    return sorted(kept, key=lambda c: (c.depth, round(c.x, 2), round(c.y, 2)))
