"""cell_indexes: one FLANN index per cell, with its manifest

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "cell_indexes",
        sa.Column("cell_id", sa.Integer(), nullable=False),
        sa.Column("backend", sa.String(32), nullable=False),
        sa.Column("params", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column(
            "path", sa.Text(), nullable=False, comment="index folder, relative to the data folder"
        ),
        sa.Column(
            "manifest",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="sizes and sha256 of the index files, library versions",
        ),
        sa.Column("n_features", sa.BigInteger(), nullable=False),
        sa.Column(
            "members_sha256",
            sa.String(64),
            nullable=False,
            comment="of the member image ids it was built from: a change makes it stale",
        ),
        sa.Column("built_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["cell_id"], ["cells.id"], name="fk_cell_indexes_cell_id_cells", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("cell_id", name="pk_cell_indexes"),
    )


def downgrade() -> None:
    op.drop_table("cell_indexes")
