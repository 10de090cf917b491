"""ingest failures of a collection not created yet: kept under its name

An ingest whose every photo fails never creates its collection (there is no position to
choose its SRID from), yet its failures are what the user needs to see. They are stored
with ``collection_name`` and no ``collection_id``, and attached to the collection when a
later ingest creates it.

Revision ID: 0011
Revises: 0009
Create Date: 2026-12-15
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "ingest_failures",
        sa.Column(
            "collection_name",
            sa.Text(),
            nullable=True,
            comment="the collection asked for, while it does not exist (collection_id NULL)",
        ),
    )
    op.alter_column("ingest_failures", "collection_id", nullable=True)
    op.create_check_constraint(
        "ck_ingest_failures_owner",
        "ingest_failures",
        "(collection_id IS NULL) <> (collection_name IS NULL)",
    )
    op.create_index(
        "uq_ingest_failures_collection_name_path",
        "ingest_failures",
        ["collection_name", "path"],
        unique=True,
        postgresql_where=sa.text("collection_id IS NULL"),
    )


def downgrade() -> None:
    op.drop_index("uq_ingest_failures_collection_name_path", table_name="ingest_failures")
    op.drop_constraint("ck_ingest_failures_owner", "ingest_failures", type_="check")
    op.execute("DELETE FROM ingest_failures WHERE collection_id IS NULL")
    op.alter_column("ingest_failures", "collection_id", nullable=False)
    op.drop_column("ingest_failures", "collection_name")
