"""features: feature shards, per-image feature pointers, ingest failures

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "collections",
        sa.Column(
            "feature_params",
            postgresql.JSONB(),
            nullable=True,
            comment="SIFT settings of its features (max_side, max_features): queries reuse them",
        ),
    )
    op.create_table(
        "feature_shards",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column("path", sa.Text(), nullable=False, comment="relative to the data folder"),
        sa.Column("n_features", sa.BigInteger(), nullable=False),
        sa.Column("n_bytes", sa.BigInteger(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_feature_shards_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_feature_shards"),
        sa.UniqueConstraint("path", name="uq_feature_shards_path"),
    )
    op.create_index("ix_feature_shards_collection_id", "feature_shards", ["collection_id"])
    op.add_column(
        "images",
        sa.Column(
            "n_features",
            sa.Integer(),
            nullable=True,
            comment="SIFT features stored; NULL: none yet",
        ),
    )
    op.add_column("images", sa.Column("shard_id", sa.Integer(), nullable=True))
    op.add_column(
        "images",
        sa.Column(
            "shard_offset",
            sa.BigInteger(),
            nullable=True,
            comment="first row of this image's features in its shard",
        ),
    )
    op.create_foreign_key(
        "fk_images_shard_id_feature_shards",
        "images",
        "feature_shards",
        ["shard_id"],
        ["id"],
        ondelete="RESTRICT",
    )
    op.create_index("ix_images_shard_id", "images", ["shard_id"])
    # A path is registered once per collection, even before its content (hash) is known.
    op.create_unique_constraint(
        "uq_images_collection_id_source_path", "images", ["collection_id", "source_path"]
    )
    op.create_table(
        "ingest_failures",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column("path", sa.Text(), nullable=False),
        sa.Column(
            "reason", sa.String(32), nullable=False, comment="short code, e.g. truncated, no-gps"
        ),
        sa.Column("detail", sa.Text(), nullable=False),
        sa.Column("failed_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_ingest_failures_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_ingest_failures"),
        sa.UniqueConstraint("collection_id", "path", name="uq_ingest_failures_collection_id_path"),
    )


def downgrade() -> None:
    op.drop_table("ingest_failures")
    op.drop_constraint("uq_images_collection_id_source_path", "images", type_="unique")
    op.drop_index("ix_images_shard_id", table_name="images")
    op.drop_constraint("fk_images_shard_id_feature_shards", "images", type_="foreignkey")
    op.drop_column("images", "shard_offset")
    op.drop_column("images", "shard_id")
    op.drop_column("images", "n_features")
    op.drop_index("ix_feature_shards_collection_id", table_name="feature_shards")
    op.drop_table("feature_shards")
    op.drop_column("collections", "feature_params")
