"""schema objects: fingerprints of what each db/*.sql file made

Revision ID: 0010
Revises: 0005
Create Date: 2026-12-15
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0010"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # A file's checksum says which text was applied, not that its objects are still there:
    # a dropped trigger or a hand-replaced function left `db check` saying "schema OK".
    op.add_column(
        "schema_sql_files",
        sa.Column(
            "objects",
            postgresql.JSONB(astext_type=sa.Text()),
            server_default=sa.text("'{}'::jsonb"),
            nullable=False,
            comment="object ('function utm_srid') -> sha256 of its definition right after "
            "the file was applied",
        ),
    )


def downgrade() -> None:
    op.drop_column("schema_sql_files", "objects")
