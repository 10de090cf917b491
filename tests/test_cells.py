"""The dynamic splitter against the paper's geometry and an independent in-memory splitter."""

import math

import numpy as np
import pytest
from cells_helpers import (
    add_collection,
    add_positions,
    clustered,
    current_cells,
    dynamic,
    fixed,
    stored_positions,
    uniform_disc,
)
from sqlalchemy import Engine, text

from geolocate.cells import cell_stats, union_area
from geolocate.cells.geometry import (
    MEMBER_TOLERANCE_M,
    child_centres,
    reference_split,
)

RHO_1 = 2 * math.pi / (math.pi + 2)  # rho after one split: 1.2220


def root_of(engine: Engine, collection: int) -> tuple[float, float, float]:
    with engine.connect() as conn:
        row = conn.execute(
            text(
                "SELECT (params->'root'->>'x')::float8, (params->'root'->>'y')::float8, "
                "(params->'root'->>'radius_m')::float8 FROM cell_sets "
                "WHERE collection_id = :c ORDER BY version DESC LIMIT 1"
            ),
            {"c": collection},
        ).one()
    return float(row[0]), float(row[1]), float(row[2])


def test_child_geometry_is_the_papers() -> None:
    r = 1000.0
    cardinal = child_centres(0.0, 0.0, r, 0)
    diagonal = child_centres(0.0, 0.0, r, 45)
    for (x, y), angle in zip(cardinal, (0, 90, 180, 270), strict=True):
        assert math.hypot(x, y) == pytest.approx(r / math.sqrt(2), rel=1e-15)
        assert math.degrees(math.atan2(y, x)) % 360 == pytest.approx(angle, abs=1e-9)
    for (x, y), angle in zip(diagonal, (45, 135, 225, 315), strict=True):
        assert math.hypot(x, y) == pytest.approx(r / math.sqrt(2), rel=1e-15)
        assert math.degrees(math.atan2(y, x)) % 360 == pytest.approx(angle, abs=1e-9)


def test_root_is_the_smallest_enclosing_circle(engine: Engine) -> None:
    col = add_collection(engine)
    xs, ys = clustered(3000, seed=3)
    add_positions(engine, col, xs, ys)
    dynamic(engine, "c", n_max=100_000)
    x, y, r = root_of(engine, col)
    with engine.connect() as conn:
        ex, ey, er = conn.execute(
            text(
                "SELECT ST_X(center), ST_Y(center), radius FROM (SELECT (ST_MinimumBoundingRadius("
                "ST_Collect(geom))).* FROM images WHERE collection_id = :c) m"
            ),
            {"c": col},
        ).one()
    assert (x, y, r) == pytest.approx((ex, ey, er), abs=1e-6)
    cells = current_cells(engine, col)
    assert len(cells) == 1 and cells[0]["n_images"] == 3000 and cells[0]["orientation"] == 0


def test_depth_two_gives_four_cells_and_rho_2pi_over_pi_plus_2(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *uniform_disc(2000, 5000.0))
    report = dynamic(engine, "c", n_max=1000, min_radius=1)
    assert report.n_cells == 4 and report.max_depth == 1
    cells = current_cells(engine, col)
    assert {c["orientation"] for c in cells} == {45}  # children of a 0° root take 45°
    stats = cell_stats(engine, "c")
    assert stats["rho"] == pytest.approx(RHO_1, rel=1e-9)


def test_depth_three_gives_twelve_cells_with_alternation(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *uniform_disc(4000, 5000.0, seed=1))
    report = dynamic(engine, "c", n_max=1200, min_radius=1)
    assert report.n_cells == 12  # 16 grandchildren, 4 duplicates
    cells = current_cells(engine, col)
    assert {c["depth"] for c in cells} == {2}
    assert {c["orientation"] for c in cells} == {0}
    # the 4 grandchildren generated twice sit at (±r/2√2, ±r/2√2) from the root: stored once
    x0, y0, r0 = root_of(engine, col)
    inner = [c for c in cells if math.hypot(c["x"] - x0, c["y"] - y0) < 0.6 * r0]
    assert len(inner) == 4


def test_depth_three_without_alternation_gives_sixteen_cells(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *uniform_disc(4000, 5000.0, seed=1))
    report = dynamic(engine, "c", n_max=1200, min_radius=1, alternate=False)
    assert report.n_cells == 16
    rho = cell_stats(engine, "c")["rho"]
    assert RHO_1**2 < rho < 4
    # and more overlap than with alternation, as the paper argues
    assert rho > union_ratio_with_alternation(engine)


def union_ratio_with_alternation(engine: Engine) -> float:
    dynamic(engine, "c", n_max=1200, min_radius=1, alternate=True)
    return float(cell_stats(engine, "c")["rho"])


@pytest.mark.parametrize("count", ["images", "features"])
def test_coverage_and_the_n_max_bound(engine: Engine, count: str) -> None:
    col = add_collection(engine)
    xs, ys = clustered(4000, seed=5)
    rng = np.random.default_rng(5)
    nf = rng.integers(0, 40, len(xs))
    # a stack of 150 images at one spot cannot be split below the minimum radius
    xs = np.concatenate([xs, np.full(150, xs[0])])
    ys = np.concatenate([ys, np.full(150, ys[0])])
    nf = np.concatenate([nf, np.full(150, 30)])
    ids = add_positions(engine, col, xs, ys, n_features=nf)
    n_max = 120 if count == "images" else 120 * 20
    report = dynamic(engine, "c", n_max=n_max, count=count, min_radius=30)
    cells = current_cells(engine, col)
    covered = set().union(*(set(c["members"]) for c in cells))
    assert covered == set(ids)  # every image lies in at least one cell
    over = [c for c in cells if (c["n_images"] if count == "images" else c["n_features"]) > n_max]
    assert over and all(c["over_limit"] and c["radius"] / math.sqrt(2) < 30 for c in over)
    assert sorted(c["id"] for c in over) == sorted(report.over_limit)
    for c in cells:
        assert c["n_images"] == len(c["members"]) > 0
        assert c["members"] == sorted(c["members"])
        assert c["radius"] >= 30 or c["depth"] == 0


def as_keyed(
    cells: list[tuple[float, float, float, list[int]]],
) -> dict[tuple[int, int, int], list[int]]:
    return {(round(r * 1000), round(x * 10), round(y * 10)): m for x, y, r, m in cells}


@pytest.mark.parametrize("alternate", [True, False])
def test_sql_splitter_equals_the_in_memory_reference(engine: Engine, alternate: bool) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *clustered(3000 if alternate else 1500, seed=11))
    dynamic(engine, "c", n_max=150, min_radius=5, alternate=alternate)
    sql = as_keyed(
        [(c["x"], c["y"], c["radius"], c["members"]) for c in current_cells(engine, col)]
    )
    ids, x, y = stored_positions(engine, col)
    orders = {}
    for order in ("bfs", "dfs", "random"):
        ref = reference_split(
            x, y, root_of(engine, col), n_max=150, min_radius=5, alternate=alternate, order=order
        )
        orders[order] = as_keyed([(c.x, c.y, c.radius, ids[c.members].tolist()) for c in ref])
    # the result does not depend on the order in which cells are split ...
    assert orders["bfs"] == orders["dfs"] == orders["random"]
    # ... and the SQL splitter finds exactly the same cells with the same members
    assert len({key[0] for key in sql}) >= 3  # cells of several depths
    assert sql.keys() == orders["bfs"].keys()
    assert sql == orders["bfs"]


def test_membership_is_the_circle_plus_a_millimetre(engine: Engine) -> None:
    col = add_collection(engine)
    add_positions(engine, col, *uniform_disc(3000, 2000.0, seed=2))
    dynamic(engine, "c", n_max=400, min_radius=1)
    ids, x, y = stored_positions(engine, col)
    for c in current_cells(engine, col):
        d2 = (x - c["x"]) ** 2 + (y - c["y"]) ** 2
        q = c["radius"] + MEMBER_TOLERANCE_M
        assert ids[d2 <= q * q].tolist() == c["members"]


def test_union_area_is_exact() -> None:
    assert union_area([(0, 0, 1)]) == pytest.approx(math.pi, rel=1e-12)
    # two unit circles at distance 1: 2π - lens, lens = 2π/3 - √3/2
    assert union_area([(0, 0, 1), (1, 0, 1)]) == pytest.approx(
        2 * math.pi - (2 * math.pi / 3 - math.sqrt(3) / 2), rel=1e-12
    )
    assert union_area([(0, 0, 1), (0, 0, 1), (0.1, 0, 0.2)]) == pytest.approx(math.pi)
    # the four children of a unit circle: π + 2 (Appendix A)
    h = 1 / math.sqrt(2)
    four = [(h, 0, h), (0, h, h), (-h, 0, h), (0, -h, h)]
    assert union_area(four) == pytest.approx(math.pi + 2, rel=1e-12)


def test_union_area_matches_postgis_union(engine: Engine) -> None:
    rng = np.random.default_rng(4)
    circles = [
        (float(a), float(b), float(c))
        for a, b, c in rng.uniform([0, 0, 50], [2000, 2000, 400], (60, 3))
    ]
    with engine.connect() as conn:
        area = conn.execute(
            text(
                "SELECT ST_Area(ST_Union(ST_Buffer(ST_MakePoint(x, y), r, 256))) FROM "
                "unnest(CAST(:x AS float8[]), CAST(:y AS float8[]), CAST(:r AS float8[])) "
                "AS u(x, y, r)"
            ),
            {
                "x": [c[0] for c in circles],
                "y": [c[1] for c in circles],
                "r": [c[2] for c in circles],
            },
        ).scalar_one()
    assert union_area(circles) == pytest.approx(area, rel=1e-4)


def test_fixed_scheme_is_a_covering_grid(engine: Engine) -> None:
    col = add_collection(engine)
    ids = add_positions(engine, col, *clustered(2000, seed=8))
    report = fixed(engine, "c", radius=1500.0)
    cells = current_cells(engine, col)
    assert report.n_cells == len(cells) > 10
    spacing = 1500.0 * math.sqrt(2)
    for c in cells:
        assert c["radius"] == 1500.0 and c["n_images"] > 0
        assert c["x"] / spacing == pytest.approx(round(c["x"] / spacing), abs=1e-9)
        assert c["y"] / spacing == pytest.approx(round(c["y"] / spacing), abs=1e-9)
    assert set().union(*(set(c["members"]) for c in cells)) == set(ids)
