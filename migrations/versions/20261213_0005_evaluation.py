"""evaluation: stored runs and their per-query outcomes; baseline cell sets

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # A baseline set (fixed-radius or single-cell, built to compare schemes) must never
    # become the set queries use; db/200_cells.sql's current_cell_set skips them.
    op.add_column(
        "cell_sets",
        sa.Column(
            "purpose",
            sa.String(16),
            server_default="serving",
            nullable=False,
            comment="serving (queries use the highest) or baseline (evaluation only)",
        ),
    )
    op.create_check_constraint("purpose", "cell_sets", "purpose IN ('serving', 'baseline')")
    op.alter_column(
        "cell_sets",
        "version",
        comment="1, 2, ... per collection; the highest serving one is current",
        existing_comment="1, 2, ... per collection; highest is current",
        existing_type=sa.Integer(),
        existing_nullable=False,
    )
    op.create_table(
        "evaluation_runs",
        sa.Column("id", sa.Integer(), sa.Identity(), nullable=False),
        sa.Column("collection_id", sa.Integer(), nullable=False),
        sa.Column("label", sa.Text(), nullable=True, comment="a name given with --label"),
        sa.Column(
            "params",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="queries source, within_m, ks, prior, seed, scheme, match and pool params",
        ),
        sa.Column(
            "code_version", sa.Text(), nullable=False, comment="package version [+ git commit]"
        ),
        sa.Column(
            "summary",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="recall@k, precision@k, errors, confidence, latency (see README)",
        ),
        sa.Column("n_queries", sa.Integer(), nullable=False),
        sa.Column("out_dir", sa.Text(), nullable=True, comment="where the CSV and plots went"),
        sa.Column("created_at", sa.DateTime(), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["collection_id"],
            ["collections.id"],
            name="fk_evaluation_runs_collection_id_collections",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_evaluation_runs"),
    )
    op.create_table(
        "evaluation_queries",
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("ordinal", sa.Integer(), nullable=False),
        sa.Column("photo", sa.Text(), nullable=False),
        sa.Column("truth_lat", sa.Float(), nullable=False),
        sa.Column("truth_lon", sa.Float(), nullable=False),
        sa.Column("prior", sa.Text(), nullable=True),
        sa.Column("est_lat", sa.Float(), nullable=True),
        sa.Column("est_lon", sa.Float(), nullable=True),
        sa.Column(
            "error_m", sa.Float(), nullable=True, comment="estimate to truth, geodesic metres"
        ),
        sa.Column("confidence", sa.Float(), nullable=False),
        sa.Column("known", sa.Boolean(), nullable=False),
        sa.Column("seconds", sa.Float(), nullable=False),
        sa.Column("n_cells", sa.Integer(), nullable=False),
        sa.Column(
            "results",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=False,
            comment="top results: rank, image_id, path, lat, lon, score, votes, distance_m",
        ),
        sa.Column(
            "top_match",
            postgresql.JSONB(astext_type=sa.Text()),
            nullable=True,
            comment="inlier pairs [qx, qy, dx, dy] of the top result, for drawing",
        ),
        sa.Column(
            "matches_known",
            sa.Boolean(),
            nullable=False,
            comment="the query's true database matches are known (precision@k counts it)",
        ),
        sa.Column("error", sa.Text(), nullable=True, comment="why the query failed, if it did"),
        sa.ForeignKeyConstraint(
            ["run_id"],
            ["evaluation_runs.id"],
            name="fk_evaluation_queries_run_id_evaluation_runs",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("run_id", "ordinal", name="pk_evaluation_queries"),
    )


def downgrade() -> None:
    op.drop_table("evaluation_queries")
    op.drop_table("evaluation_runs")
    op.execute("DELETE FROM cell_sets WHERE purpose = 'baseline'")
    op.drop_constraint("purpose", "cell_sets", type_="check")
    op.drop_column("cell_sets", "purpose")
    op.alter_column(
        "cell_sets",
        "version",
        comment="1, 2, ... per collection; highest is current",
        existing_comment="1, 2, ... per collection; the highest serving one is current",
        existing_type=sa.Integer(),
        existing_nullable=False,
    )
