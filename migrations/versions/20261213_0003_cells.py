"""cells: cell set versions, circular cells, their member lists

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry
from sqlalchemy.dialects import postgresql

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


STAGING_SCHEMA = "cell_staging"


def upgrade() -> None:
    # Scratch tables of running builds (unlogged copies of the positions) live apart from
    # the catalogue, so drift checks never see them.
    op.execute(f"CREATE SCHEMA IF NOT EXISTS {STAGING_SCHEMA}")
    op.create_table(
        "cell_sets",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column(
            "version",
            sa.Integer(),
            nullable=False,
            comment="1, 2, ... per collection; highest is current",
        ),
        sa.Column("scheme", sa.String(16), nullable=False),
        sa.Column(
            "params",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="build parameters: n_max, count, min_radius_m, alternate, radius_m, ...",
        ),
        sa.Column(
            "based_on_id",
            sa.Integer(),
            nullable=True,
            comment="the set an update started from; NULL for a full build",
        ),
        sa.Column("n_cells", sa.Integer(), nullable=False),
        sa.Column(
            "n_images",
            sa.Integer(),
            nullable=False,
            comment="images of the collection in at least one cell",
        ),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("scheme IN ('dynamic', 'fixed')", name="ck_cell_sets_scheme"),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_cell_sets_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["based_on_id"],
            ["cell_sets.id"],
            name="fk_cell_sets_based_on_id_cell_sets",
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_cell_sets"),
        sa.UniqueConstraint("collection_id", "version", name="uq_cell_sets_collection_id_version"),
    )
    op.create_table(
        "cells",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column(
            "first_set_id", sa.Integer(), nullable=True, comment="the set that created the cell"
        ),
        sa.Column("scheme", sa.String(16), nullable=False),
        sa.Column(
            "depth",
            sa.Integer(),
            nullable=False,
            comment="splits from the root (0); 0 for fixed cells",
        ),
        sa.Column(
            "orientation",
            sa.SmallInteger(),
            nullable=False,
            comment="degrees: 0 splits cardinally, 45 diagonally",
        ),
        sa.Column(
            "centre",
            Geometry("POINT", srid=-1, spatial_index=False),
            nullable=False,
            comment="in the collection's SRID",
        ),
        sa.Column("radius_m", sa.Float(), nullable=False),
        sa.Column(
            "circle",
            Geometry("POLYGON", srid=-1, spatial_index=False),
            nullable=False,
            comment="the circle as a polygon, for display (membership uses centre and radius)",
        ),
        sa.Column("n_images", sa.Integer(), nullable=False),
        sa.Column("n_features", sa.BigInteger(), nullable=False),
        sa.Column(
            "over_limit",
            sa.Boolean(),
            server_default="false",
            nullable=False,
            comment="holds more than n_max but is at the minimum radius, so was not split",
        ),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("scheme IN ('dynamic', 'fixed')", name="ck_cells_scheme"),
        sa.CheckConstraint("orientation IN (0, 45)", name="ck_cells_orientation"),
        sa.CheckConstraint("radius_m > 0", name="ck_cells_radius_positive"),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_cells_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["first_set_id"],
            ["cell_sets.id"],
            name="fk_cells_first_set_id_cell_sets",
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_cells"),
    )
    op.create_index("ix_cells_collection_id", "cells", ["collection_id"])
    op.create_index("ix_cells_centre", "cells", ["centre"], postgresql_using="gist")
    op.create_index("ix_cells_circle", "cells", ["circle"], postgresql_using="gist")
    op.create_table(
        "cell_set_cells",
        sa.Column("set_id", sa.Integer(), nullable=False),
        sa.Column("cell_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["cell_sets.id"],
            name="fk_cell_set_cells_set_id_cell_sets",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["cell_id"], ["cells.id"], name="fk_cell_set_cells_cell_id_cells", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("set_id", "cell_id", name="pk_cell_set_cells"),
    )
    op.create_index("ix_cell_set_cells_cell_id", "cell_set_cells", ["cell_id"])
    op.create_table(
        "cell_member_lists",
        sa.Column("cell_id", sa.Integer(), nullable=False),
        sa.Column(
            "image_ids",
            postgresql.ARRAY(sa.Integer()),
            nullable=False,
            comment="ids of the images inside the circle, ascending",
        ),
        sa.ForeignKeyConstraint(
            ["cell_id"],
            ["cells.id"],
            name="fk_cell_member_lists_cell_id_cells",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("cell_id", name="pk_cell_member_lists"),
    )


def downgrade() -> None:
    # The views and functions of db/200_cells.sql read these tables: drop them first (the
    # next upgrade to head re-applies the file).
    op.execute("DROP VIEW IF EXISTS cell_stats")
    op.execute("DROP VIEW IF EXISTS cell_set_stats")
    op.execute("DROP VIEW IF EXISTS cell_members")
    op.execute("DROP FUNCTION IF EXISTS cells_for_prior(geometry, text)")
    op.execute("DROP FUNCTION IF EXISTS cells_for_prior(geometry)")
    op.execute("DROP FUNCTION IF EXISTS current_cell_set(integer)")
    op.execute("DELETE FROM schema_sql_files WHERE name = '200_cells.sql'")
    op.drop_table("cell_member_lists")
    op.drop_index("ix_cell_set_cells_cell_id", table_name="cell_set_cells")
    op.drop_table("cell_set_cells")
    op.drop_index("ix_cells_circle", table_name="cells")
    op.drop_index("ix_cells_centre", table_name="cells")
    op.drop_index("ix_cells_collection_id", table_name="cells")
    op.drop_table("cells")
    op.drop_table("cell_sets")
    op.execute(f"DROP SCHEMA IF EXISTS {STAGING_SCHEMA} CASCADE")
