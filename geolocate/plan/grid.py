"""A square grid over a region, away from the plan's road points (the paper's Fig. 3b).

Grid points sit on multiples of `spacing` in the plan's UTM coordinates, so the grid of a
region does not move when the region grows, and a re-run makes the same points. Points
within `away` metres of a road point of the same plan are left out (the road views
already see there); the GiST index on plan_points.geom answers each ST_DWithin.
"""

from sqlalchemy import Connection, text

from geolocate.errors import ConfigError
from geolocate.plan.store import Plan

REGION = """
CREATE TEMPORARY TABLE plan_area ON COMMIT DROP AS
SELECT ST_MakeValid(ST_Transform(ST_Union(geom), :srid)) AS g FROM plan_region
"""

POINTS = """
WITH box AS (
    SELECT g, floor(ST_XMin(g) / :s)::bigint AS i0, ceil(ST_XMax(g) / :s)::bigint AS i1,
           floor(ST_YMin(g) / :s)::bigint AS j0, ceil(ST_YMax(g) / :s)::bigint AS j1
    FROM plan_area
), pts AS (
    SELECT ST_SetSRID(ST_MakePoint(i * :s, j * :s), :srid) AS p
    FROM box, generate_series(i0, i1) i, generate_series(j0, j1) j
    WHERE ST_Intersects(box.g, ST_SetSRID(ST_MakePoint(i * :s, j * :s), :srid))
)
INSERT INTO plan_points (plan_id, srid, source, ordinal, geom_wgs84)
SELECT :plan, :srid, 'grid', row_number() OVER (ORDER BY ST_Y(p) DESC, ST_X(p)),
       ST_Transform(p, 4326)
FROM pts
WHERE NOT EXISTS (
    SELECT FROM plan_points r
    WHERE r.plan_id = :plan AND r.source = 'road' AND ST_DWithin(r.geom, pts.p, :away)
)
"""


def grid_points(
    conn: Connection, plan: Plan, spacing_m: float, away_m: float, max_points: int
) -> int:
    """Replace the plan's grid points; returns how many were kept."""
    conn.execute(text("DROP TABLE IF EXISTS pg_temp.plan_area"))
    conn.execute(text(REGION), {"srid": plan.srid})
    area = conn.execute(text("SELECT ST_Area(g) FROM plan_area")).scalar_one()
    if not area or area < 1.0:
        raise ConfigError("the region has zero area: give a Polygon that encloses some ground")
    about = round(area / spacing_m**2)
    if about > max_points:
        raise ConfigError(
            f"the region ({area / 1e6:,.2f} km²) would make about {about:,} grid points at "
            f"{spacing_m:g} m, over --max-points {max_points:,}: raise --max-points or --spacing"
        )
    conn.execute(
        text("DELETE FROM plan_points WHERE plan_id = :p AND source = 'grid'"), {"p": plan.id}
    )
    made = conn.execute(
        text(POINTS), {"s": spacing_m, "srid": plan.srid, "plan": plan.id, "away": away_m}
    ).rowcount
    return int(made)
