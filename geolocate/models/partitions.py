"""Partition sets of the kd-tree paper (IKdt, DKdt) and their partitions."""

from datetime import datetime
from typing import Any

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    ForeignKey,
    Identity,
    String,
    Text,
    func,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from geolocate.models.base import Base


class PartitionSet(Base):
    """IKdt or DKdt (the kd-tree paper): a collection's features split into M partitions."""

    __tablename__ = "partition_sets"
    __table_args__ = (
        CheckConstraint("placement IN ('ikdt', 'dkdt')", name="placement"),
        CheckConstraint("n_partitions >= 1", name="n_partitions"),
        CheckConstraint("status IN ('building', 'ready')", name="status"),
        CheckConstraint(
            "placement = 'ikdt' OR (skip >= 1 AND split IN ('median', 'mean'))",
            name="dkdt_params",
        ),
        CheckConstraint(
            "placement = 'ikdt' OR status = 'building' OR top_tree_sha256 IS NOT NULL",
            name="dkdt_top_tree",
        ),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    cell_set_id: Mapped[int | None] = mapped_column(
        ForeignKey("cell_sets.id", ondelete="CASCADE"),
        comment="the cell set whose images it holds; NULL: the whole collection (single)",
    )
    placement: Mapped[str] = mapped_column(String(8), comment="ikdt or dkdt")
    n_partitions: Mapped[int] = mapped_column(comment="M")
    skip: Mapped[int | None] = mapped_column(comment="dkdt: top tree from 1 feature in skip")
    split: Mapped[str | None] = mapped_column(String(8), comment="dkdt: median or mean")
    seed: Mapped[int] = mapped_column(comment="dkdt: split dimension draws")
    params: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="FLANN parameters of every partition index (trees, seed)"
    )
    members_sha256: Mapped[str] = mapped_column(
        String(64), comment="of the image ids it was built from: other images make a new set"
    )
    n_images: Mapped[int]
    n_features: Mapped[int] = mapped_column(BigInteger)
    top_tree_path: Mapped[str | None] = mapped_column(
        Text, comment="dkdt: the top tree file, relative to the data folder"
    )
    top_tree_sha256: Mapped[str | None] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(
        String(16),
        server_default="building",
        comment="building until every partition is in service, then ready",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())
    completed_at: Mapped[datetime | None]


class Partition(Base):
    """One partition (an IKdt image group or a DKdt leaf) and its index in service."""

    __tablename__ = "partitions"

    set_id: Mapped[int] = mapped_column(
        ForeignKey("partition_sets.id", ondelete="CASCADE"), primary_key=True
    )
    partition: Mapped[int] = mapped_column(primary_key=True, comment="0 .. M-1 (a dkdt leaf)")
    path: Mapped[str | None] = mapped_column(
        Text,
        comment="index folder, relative to the data folder; NULL when it holds no feature",
    )
    manifest: Mapped[dict[str, Any] | None] = mapped_column(
        JSONB, comment="sizes and sha256 of the index files, library versions"
    )
    n_features: Mapped[int] = mapped_column(BigInteger)
    n_images: Mapped[int]
    data_sha256: Mapped[str] = mapped_column(
        String(64),
        comment="of its descriptors and rows: equal for equal partitions, whoever built them",
    )
    built_at: Mapped[datetime] = mapped_column(server_default=func.now())
