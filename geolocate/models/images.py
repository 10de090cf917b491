"""Collections, their images, feature shards and ingest failures."""

from datetime import datetime
from typing import Any

from geoalchemy2 import Geometry, WKBElement
from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    Computed,
    ForeignKey,
    ForeignKeyConstraint,
    Identity,
    Index,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from geolocate.models.base import IMAGE_STATUSES, Base


class Collection(Base):
    """A region of interest: its images share one metric SRID for planar geometry."""

    __tablename__ = "collections"
    __table_args__ = (
        UniqueConstraint("id", "srid"),  # target of images' foreign key
        CheckConstraint("upright_source IN ('default', 'user', 'data')", name="upright_source"),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    name: Mapped[str] = mapped_column(Text, unique=True)
    srid: Mapped[int] = mapped_column(comment="metric projected SRID (given, or the UTM zone)")
    description: Mapped[str | None] = mapped_column(Text)
    feature_params: Mapped[dict[str, Any] | None] = mapped_column(
        JSONB, comment="SIFT settings of its features (max_side, max_features): queries reuse them"
    )
    upright: Mapped[bool] = mapped_column(
        server_default=text("true"),
        comment="photos are upright: the rotation filter is absolute (false: relative to "
        "each image pair's dominant rotation)",
    )
    query_params: Mapped[dict[str, Any] | None] = mapped_column(
        JSONB,
        comment="SIFT settings queries extract with (max_side, max_features); null: "
        "those of feature_params",
    )
    upright_source: Mapped[str] = mapped_column(
        Text,
        server_default=text("'default'"),
        comment="who set upright: default, user, or data (index build's check)",
    )
    upright_evidence: Mapped[dict[str, Any] | None] = mapped_column(
        JSONB,
        comment="what the data showed: verified database pairs sampled, share rotated "
        "beyond the rotation filter",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class Image(Base):
    """One geotagged photo. ``geom`` is generated from ``geom_wgs84`` in the collection's SRID.

    ``srid`` repeats the collection's SRID (the composite foreign key keeps them equal, and
    a trigger in db/ fills it when a writer leaves it out), so that PostgreSQL can generate
    ``geom`` without a trigger.
    """

    __tablename__ = "images"
    __table_args__ = (
        ForeignKeyConstraint(
            ["collection_id", "srid"],
            ["collections.id", "collections.srid"],
            name="fk_images_collection_id_collections",
            ondelete="CASCADE",
            onupdate="CASCADE",
        ),
        # Partial: rows registered by position only have no hash (NULLs never conflict).
        Index(
            "uq_images_collection_id_content_hash",
            "collection_id",
            "content_hash",
            unique=True,
            postgresql_where=text("content_hash IS NOT NULL"),
        ),
        UniqueConstraint("collection_id", "source_path"),
        CheckConstraint(
            "status IN (" + ", ".join(f"'{s}'" for s in IMAGE_STATUSES) + ")", name="status"
        ),
        Index("ix_images_geom", "geom", postgresql_using="gist"),
        Index("ix_images_shard_id", "shard_id", postgresql_where=text("shard_id IS NOT NULL")),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    # No index of its own: the (collection_id, source_path) btree leads with it.
    collection_id: Mapped[int]
    srid: Mapped[int] = mapped_column(
        comment="the collection's SRID (kept equal by the foreign key); geom is in it"
    )
    source_path: Mapped[str] = mapped_column(Text)
    content_hash: Mapped[bytes | None] = mapped_column(
        LargeBinary, comment="sha256 of the file bytes; NULL until the file has been read"
    )
    width: Mapped[int | None]
    height: Mapped[int | None]
    heading_deg: Mapped[float | None]
    altitude_m: Mapped[float | None]
    status: Mapped[str] = mapped_column(String(16), server_default="registered")
    n_features: Mapped[int | None] = mapped_column(comment="SIFT features stored; NULL: none yet")
    shard_id: Mapped[int | None] = mapped_column(
        ForeignKey("feature_shards.id", ondelete="RESTRICT")
    )
    shard_offset: Mapped[int | None] = mapped_column(
        BigInteger, comment="first row of this image's features in its shard"
    )
    geom_wgs84: Mapped[WKBElement] = mapped_column(
        Geometry("POINT", srid=4326, spatial_index=False)
    )
    geom: Mapped[WKBElement | None] = mapped_column(
        Geometry("POINT", srid=-1, spatial_index=False),
        Computed("ST_Transform(geom_wgs84, srid)", persisted=True),
        comment="position in the collection's SRID: ST_Transform(geom_wgs84, srid), generated",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class FeatureShard(Base):
    """An immutable file of features (descriptors + keypoints) for a batch of images."""

    __tablename__ = "feature_shards"

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(
        ForeignKey("collections.id", ondelete="CASCADE"), index=True
    )
    path: Mapped[str] = mapped_column(Text, unique=True, comment="relative to the data folder")
    n_features: Mapped[int] = mapped_column(BigInteger)
    n_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class IngestFailure(Base):
    """A file that could not be ingested, with the reason; cleared when it later succeeds.

    Failures of a collection that does not exist yet (every photo of its first ingest
    failed) carry its name instead of its id until an ingest creates it.
    """

    __tablename__ = "ingest_failures"
    __table_args__ = (
        UniqueConstraint("collection_id", "path"),
        CheckConstraint("(collection_id IS NULL) <> (collection_name IS NULL)", name="owner"),
        Index(
            "uq_ingest_failures_collection_name_path",
            "collection_name",
            "path",
            unique=True,
            postgresql_where=text("collection_id IS NULL"),
        ),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int | None] = mapped_column(
        ForeignKey("collections.id", ondelete="CASCADE")
    )
    collection_name: Mapped[str | None] = mapped_column(
        Text, comment="the collection asked for, while it does not exist (collection_id NULL)"
    )
    path: Mapped[str] = mapped_column(Text)
    reason: Mapped[str] = mapped_column(String(32), comment="short code, e.g. truncated, no-gps")
    detail: Mapped[str] = mapped_column(Text)
    failed_at: Mapped[datetime] = mapped_column(server_default=func.now())
