"""partitions: IKdt and DKdt partition sets of the second paper, and their leaf indexes

Revision ID: 0007
Revises: 0005
Create Date: 2026-12-15
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0007"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "partition_sets",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column(
            "cell_set_id",
            sa.Integer(),
            nullable=True,
            comment="the cell set whose images it holds; NULL: the whole collection (single)",
        ),
        sa.Column("placement", sa.String(8), nullable=False, comment="ikdt or dkdt"),
        sa.Column("n_partitions", sa.Integer(), nullable=False, comment="M"),
        sa.Column(
            "skip", sa.Integer(), nullable=True, comment="dkdt: top tree from 1 feature in skip"
        ),
        sa.Column("split", sa.String(8), nullable=True, comment="dkdt: median or mean"),
        sa.Column("seed", sa.Integer(), nullable=False, comment="dkdt: split dimension draws"),
        sa.Column(
            "params",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="FLANN parameters of every partition index (trees, seed)",
        ),
        sa.Column(
            "members_sha256",
            sa.String(64),
            nullable=False,
            comment="of the image ids it was built from: other images make a new set",
        ),
        sa.Column("n_images", sa.Integer(), nullable=False),
        sa.Column("n_features", sa.BigInteger(), nullable=False),
        sa.Column(
            "top_tree_path",
            sa.Text(),
            nullable=True,
            comment="dkdt: the top tree file, relative to the data folder",
        ),
        sa.Column("top_tree_sha256", sa.String(64), nullable=True),
        sa.Column(
            "status",
            sa.String(16),
            server_default="building",
            nullable=False,
            comment="building until every partition is in service, then ready",
        ),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.Column("completed_at", sa.DateTime(), nullable=True),
        sa.CheckConstraint("placement IN ('ikdt', 'dkdt')", name="ck_partition_sets_placement"),
        sa.CheckConstraint("n_partitions >= 1", name="ck_partition_sets_n_partitions"),
        sa.CheckConstraint("status IN ('building', 'ready')", name="ck_partition_sets_status"),
        sa.CheckConstraint(
            "placement = 'ikdt' OR (skip >= 1 AND split IN ('median', 'mean'))",
            name="ck_partition_sets_dkdt_params",
        ),
        sa.CheckConstraint(
            "placement = 'ikdt' OR status = 'building' OR top_tree_sha256 IS NOT NULL",
            name="ck_partition_sets_dkdt_top_tree",
        ),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_partition_sets_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["cell_set_id"],
            ["cell_sets.id"],
            name="fk_partition_sets_cell_set_id_cell_sets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_partition_sets"),
    )
    op.create_table(
        "partitions",
        sa.Column("set_id", sa.Integer(), nullable=False),
        sa.Column("partition", sa.Integer(), nullable=False, comment="0 .. M-1 (a dkdt leaf)"),
        sa.Column(
            "path",
            sa.Text(),
            nullable=True,
            comment="index folder, relative to the data folder; NULL when it holds no feature",
        ),
        sa.Column(
            "manifest",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=True,
            comment="sizes and sha256 of the index files, library versions",
        ),
        sa.Column("n_features", sa.BigInteger(), nullable=False),
        sa.Column("n_images", sa.Integer(), nullable=False),
        sa.Column(
            "data_sha256",
            sa.String(64),
            nullable=False,
            comment="of its descriptors and rows: equal for equal partitions, whoever built them",
        ),
        sa.Column("built_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["partition_sets.id"],
            name="fk_partitions_set_id_partition_sets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("set_id", "partition", name="pk_partitions"),
    )


def downgrade() -> None:
    op.drop_table("partitions")
    op.drop_table("partition_sets")
