"""collections: query feature defaults, and where the upright setting came from

``query_params`` holds the SIFT settings a query extracts with when they differ from the
database's (``feature_params``): a query may take more features from a larger image than
the database stores, paying in query time only. ``upright_source`` says who decided
``upright`` (the default, the user, or the data, after `index build` looked at verified
database pairs) and ``upright_evidence`` what the data showed.

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0016"
down_revision: str | None = "0015"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "collections",
        sa.Column(
            "query_params",
            postgresql.JSONB(),
            nullable=True,
            comment="SIFT settings queries extract with (max_side, max_features); null: "
            "those of feature_params",
        ),
    )
    op.add_column(
        "collections",
        sa.Column(
            "upright_source",
            sa.Text(),
            nullable=False,
            server_default=sa.text("'default'"),
            comment="who set upright: default, user, or data (index build's check)",
        ),
    )
    op.create_check_constraint(
        "upright_source", "collections", "upright_source IN ('default', 'user', 'data')"
    )
    op.add_column(
        "collections",
        sa.Column(
            "upright_evidence",
            postgresql.JSONB(),
            nullable=True,
            comment="what the data showed: verified database pairs sampled, share rotated "
            "beyond the rotation filter",
        ),
    )
    # Before this revision only a user could make a collection not upright.
    op.execute("UPDATE collections SET upright_source = 'user' WHERE NOT upright")


def downgrade() -> None:
    op.drop_column("collections", "upright_evidence")
    op.drop_constraint("upright_source", "collections", type_="check")
    op.drop_column("collections", "upright_source")
    op.drop_column("collections", "query_params")
