"""capture plans: where to take database photos (`geolocate plan`)

A plan is a set of points, sampled along roads or on a grid over a region (the cell
paper's Fig. 3), each photographed at a number of headings. Points keep their WGS84
position and, generated from it, the position in the plan's metric SRID (its UTM zone),
where spacings and distances are planar metres. coverage_gaps holds the uncovered
polygons of each collection's latest `geolocate coverage`. The view for people
(plan_stats) and the GIS layers (gis.plan_points, gis.coverage) live in db/*.sql.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry
from sqlalchemy.dialects import postgresql

revision: str = "0015"
down_revision: str | None = "0014"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "capture_plans",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("name", sa.Text(), nullable=False),
        sa.Column(
            "srid",
            sa.Integer(),
            nullable=False,
            comment="metric SRID of the plan (the UTM zone of its first input)",
        ),
        sa.Column(
            "params",
            postgresql.JSONB(astext_type=sa.Text()),
            server_default=sa.text("'{}'::jsonb"),
            nullable=False,
            comment="views per point (headings, fov_deg, width, height) and each source's "
            "spacing_m and input",
        ),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_capture_plans")),
        sa.UniqueConstraint("name", name=op.f("uq_capture_plans_name")),
        sa.UniqueConstraint("id", "srid", name=op.f("uq_capture_plans_id_srid")),
    )
    op.create_table(
        "plan_points",
        sa.Column("id", sa.BigInteger(), sa.Identity(), nullable=False),
        sa.Column("plan_id", sa.Integer(), nullable=False),
        sa.Column(
            "srid", sa.Integer(), nullable=False, comment="the plan's SRID (kept equal by the FK)"
        ),
        sa.Column("source", sa.String(8), nullable=False, comment="road or grid"),
        sa.Column(
            "ordinal",
            sa.Integer(),
            nullable=False,
            comment="order within the plan and source: north to south, west to east",
        ),
        sa.Column("geom_wgs84", Geometry("POINT", srid=4326, spatial_index=False), nullable=False),
        sa.Column(
            "geom",
            Geometry("POINT", srid=-1, spatial_index=False),
            sa.Computed("ST_Transform(geom_wgs84, srid)", persisted=True),
            nullable=True,
            comment="position in the plan's SRID: ST_Transform(geom_wgs84, srid), generated",
        ),
        sa.CheckConstraint("source IN ('road', 'grid')", name=op.f("ck_plan_points_source")),
        sa.ForeignKeyConstraint(
            ["plan_id", "srid"],
            ["capture_plans.id", "capture_plans.srid"],
            name="fk_plan_points_plan_id_capture_plans",
            ondelete="CASCADE",
            onupdate="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_plan_points")),
        sa.UniqueConstraint(
            "plan_id", "source", "ordinal", name=op.f("uq_plan_points_plan_id_source_ordinal")
        ),
    )
    # Grid points are kept away from road points, coverage finds plan points near uncovered
    # area: both are distance searches on the projected point.
    op.create_index("ix_plan_points_geom", "plan_points", ["geom"], postgresql_using="gist")
    op.create_table(
        "coverage_gaps",
        sa.Column("id", sa.BigInteger(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column(
            "plan_id",
            sa.Integer(),
            nullable=True,
            comment="the plan measured over; NULL: a region",
        ),
        sa.Column("within_m", sa.Float(), nullable=False),
        sa.Column("rank", sa.Integer(), nullable=False, comment="1: the largest gap"),
        sa.Column("area_m2", sa.Float(), nullable=False),
        sa.Column(
            "geom_wgs84", Geometry("POLYGON", srid=4326, spatial_index=False), nullable=False
        ),
        sa.Column("measured_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name=op.f("fk_coverage_gaps_collection_id_collections"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["plan_id"],
            ["capture_plans.id"],
            name=op.f("fk_coverage_gaps_plan_id_capture_plans"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_coverage_gaps")),
        sa.UniqueConstraint(
            "collection_id", "rank", name=op.f("uq_coverage_gaps_collection_id_rank")
        ),
        comment="the uncovered polygons of each collection's latest `geolocate coverage`",
    )


def downgrade() -> None:
    # The views on these tables were dropped as the migration run began (schema.drop_views).
    op.drop_table("coverage_gaps")
    op.drop_index("ix_plan_points_geom", table_name="plan_points")
    op.drop_table("plan_points")
    op.drop_table("capture_plans")
