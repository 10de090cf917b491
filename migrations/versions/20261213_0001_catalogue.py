"""catalogue: collections, images, schema_sql_files

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # PostGIS is not a trusted extension: an external database needs a superuser once.
    op.execute("CREATE EXTENSION IF NOT EXISTS postgis")
    op.create_table(
        "schema_sql_files",
        sa.Column("name", sa.Text(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("applied_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.PrimaryKeyConstraint("name", name="pk_schema_sql_files"),
    )
    op.create_table(
        "collections",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("name", sa.Text(), nullable=False),
        sa.Column(
            "srid",
            sa.Integer(),
            nullable=False,
            comment="metric projected SRID (given, or the UTM zone)",
        ),
        sa.Column("description", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_collections"),
        sa.UniqueConstraint("name", name="uq_collections_name"),
    )
    op.create_table(
        "images",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column("source_path", sa.Text(), nullable=False),
        sa.Column(
            "content_hash",
            sa.LargeBinary(),
            nullable=True,
            comment="sha256 of the file bytes; NULL until the file has been read",
        ),
        sa.Column("width", sa.Integer(), nullable=True),
        sa.Column("height", sa.Integer(), nullable=True),
        sa.Column("heading_deg", sa.Float(), nullable=True),
        sa.Column("altitude_m", sa.Float(), nullable=True),
        sa.Column("status", sa.String(16), server_default="registered", nullable=False),
        sa.Column(
            "geom_wgs84",
            Geometry("POINT", srid=4326, spatial_index=False),
            nullable=False,
        ),
        sa.Column(
            "geom",
            Geometry("POINT", srid=-1, spatial_index=False),
            nullable=True,
            comment="position in the collection's SRID (set by trigger)",
        ),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("status IN ('registered', 'ready', 'failed')", name="ck_images_status"),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_images_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_images"),
        sa.UniqueConstraint(
            "collection_id", "content_hash", name="uq_images_collection_id_content_hash"
        ),
    )
    op.create_index("ix_images_collection_id", "images", ["collection_id"])
    # One spatial index, on the projected point that every spatial query of ours uses
    # (cells, priors); a second on geom_wgs84 cost ~7 us per inserted row in bulk loads.
    op.create_index("ix_images_geom", "images", ["geom"], postgresql_using="gist")


def downgrade() -> None:
    # CASCADE also removes the triggers and views of db/*.sql built on these tables;
    # the next upgrade to head re-applies them.
    op.execute("DROP TABLE images CASCADE")
    op.execute("DROP TABLE collections CASCADE")
    op.drop_table("schema_sql_files")
    op.execute("DROP FUNCTION IF EXISTS images_set_projected_point() CASCADE")
    op.execute("DROP FUNCTION IF EXISTS collections_check_srid() CASCADE")
    op.execute("DROP FUNCTION IF EXISTS utm_srid(geometry)")
    # The postgis extension stays: other schemas of an external database may use it.
