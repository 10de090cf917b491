"""ORM models of the catalogue tables.

Alembic migrations create these tables; the models mirror them so that application code
gets typed access and `geolocate db check` can detect drift between the two.
Functions, triggers and views are not models: they live in ``db/*.sql``.
"""

from datetime import datetime
from typing import Any

from geoalchemy2 import Geometry, WKBElement
from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    ForeignKey,
    Identity,
    Index,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# Deterministic constraint names, so migrations can drop and alter them by name.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

IMAGE_STATUSES = ("registered", "ready", "failed")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Collection(Base):
    """A region of interest: its images share one metric SRID for planar geometry."""

    __tablename__ = "collections"

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    name: Mapped[str] = mapped_column(Text, unique=True)
    srid: Mapped[int] = mapped_column(comment="metric projected SRID (given, or the UTM zone)")
    description: Mapped[str | None] = mapped_column(Text)
    feature_params: Mapped[dict[str, Any] | None] = mapped_column(
        JSONB, comment="SIFT settings of its features (max_side, max_features): queries reuse them"
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class Image(Base):
    """One geotagged photo. ``geom`` is filled from ``geom_wgs84`` by a trigger (db/)."""

    __tablename__ = "images"
    __table_args__ = (
        UniqueConstraint("collection_id", "content_hash"),
        UniqueConstraint("collection_id", "source_path"),
        CheckConstraint(
            "status IN (" + ", ".join(f"'{s}'" for s in IMAGE_STATUSES) + ")", name="status"
        ),
        Index("ix_images_geom_wgs84", "geom_wgs84", postgresql_using="gist"),
        Index("ix_images_geom", "geom", postgresql_using="gist"),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(
        ForeignKey("collections.id", ondelete="CASCADE"), index=True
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
        ForeignKey("feature_shards.id", ondelete="RESTRICT"), index=True
    )
    shard_offset: Mapped[int | None] = mapped_column(
        BigInteger, comment="first row of this image's features in its shard"
    )
    geom_wgs84: Mapped[WKBElement] = mapped_column(
        Geometry("POINT", srid=4326, spatial_index=False)
    )
    geom: Mapped[WKBElement | None] = mapped_column(
        Geometry("POINT", srid=-1, spatial_index=False),
        comment="position in the collection's SRID (set by trigger)",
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
    """A file that could not be ingested, with the reason; cleared when it later succeeds."""

    __tablename__ = "ingest_failures"
    __table_args__ = (UniqueConstraint("collection_id", "path"),)

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    path: Mapped[str] = mapped_column(Text)
    reason: Mapped[str] = mapped_column(String(32), comment="short code, e.g. truncated, no-gps")
    detail: Mapped[str] = mapped_column(Text)
    failed_at: Mapped[datetime] = mapped_column(server_default=func.now())


class SchemaSqlFile(Base):
    """Which version of each ``db/*.sql`` file the database runs (repeatable migrations)."""

    __tablename__ = "schema_sql_files"

    name: Mapped[str] = mapped_column(Text, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64))
    applied_at: Mapped[datetime] = mapped_column(server_default=func.now())
