"""collections.upright: whether a collection's photos are upright (the rotation filter)

The 0.2 rad rotation filter of matching assumes upright street-level photos. Nadir drone
photos and rotated phone photos are not: with ``upright`` false the filter keeps the
correspondences that agree with the dominant rotation of each image pair instead.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-20
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "collections",
        sa.Column(
            "upright",
            sa.Boolean(),
            nullable=False,
            server_default=sa.text("true"),
            comment="photos are upright: the rotation filter is absolute (false: relative to "
            "each image pair's dominant rotation)",
        ),
    )


def downgrade() -> None:
    op.drop_column("collections", "upright")
