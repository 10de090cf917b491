"""schema gis: the catalogue as GIS layers (views in db/950_gis.sql)

The views with typed EPSG:4326 geometry that QGIS, GDAL and the OGC API server list as
layers live in a schema of their own, so that a read-only role can be given exactly them.
The schema belongs to the migrations as tables do, and so does the expression index that
lets a map find cells by their lon/lat polygon; the views, the role
``geolocate_reader`` and its grants are re-applied with the other ``db/*.sql`` files.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0014"
down_revision: str | None = "0013"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


# The polygon gis.cells draws (the expression as the view has it): without this index a
# bbox or tile request transformed every circle (5.8 s for 100,000 cells; 0.1 ms with it).
GIS_POLYGON = "(ST_ForcePolygonCCW(ST_Transform(circle, 4326))::geometry(Polygon, 4326))"


def upgrade() -> None:
    op.execute("CREATE SCHEMA IF NOT EXISTS gis")
    op.create_index("ix_cells_geom_wgs84", "cells", [sa.text(GIS_POLYGON)], postgresql_using="gist")
    op.execute(
        "COMMENT ON SCHEMA gis IS 'the catalogue as GIS layers: views with typed "
        "EPSG:4326 geometry (db/950_gis.sql); the role geolocate_reader may read them'"
    )


def downgrade() -> None:
    op.drop_index("ix_cells_geom_wgs84", table_name="cells")
    # Our views were dropped as the migration run began (schema.drop_views). Without
    # CASCADE: a layer a user built in gis makes the downgrade stop instead of vanish.
    # The role geolocate_reader stays: roles belong to the whole cluster, and another
    # catalogue database on it may still grant it.
    op.execute("DROP SCHEMA IF EXISTS gis")
