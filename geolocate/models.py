"""ORM models of the catalogue tables.

Alembic migrations create these tables; the models mirror them so that application code
gets typed access and `geolocate db check` can detect drift between the two.
Functions, triggers and views are not models: they live in ``db/*.sql``.
"""

from datetime import datetime
from typing import Any

from geoalchemy2 import Geometry, WKBElement
from sqlalchemy import (
    ARRAY,
    BigInteger,
    Boolean,
    CheckConstraint,
    Computed,
    ForeignKey,
    ForeignKeyConstraint,
    Identity,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    SmallInteger,
    String,
    Text,
    UniqueConstraint,
    func,
    text,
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
CELL_SCHEMES = ("dynamic", "fixed")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Collection(Base):
    """A region of interest: its images share one metric SRID for planar geometry."""

    __tablename__ = "collections"
    __table_args__ = (UniqueConstraint("id", "srid"),)  # target of images' foreign key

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


class CellSet(Base):
    """One version of a collection's cells: built (or updated) in one transaction.

    The current set of a collection is its highest *serving* version; older versions stay
    queryable. A ``baseline`` set (built by ``geolocate evaluate --schemes`` to compare cell
    schemes) never becomes current.
    """

    __tablename__ = "cell_sets"
    __table_args__ = (
        UniqueConstraint("collection_id", "version"),
        CheckConstraint(
            "scheme IN (" + ", ".join(f"'{s}'" for s in CELL_SCHEMES) + ")", name="scheme"
        ),
        CheckConstraint("purpose IN ('serving', 'baseline')", name="purpose"),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(
        comment="1, 2, ... per collection; the highest serving one is current"
    )
    scheme: Mapped[str] = mapped_column(String(16))
    params: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="build parameters: n_max, count, min_radius_m, alternate, radius_m, ..."
    )
    based_on_id: Mapped[int | None] = mapped_column(
        ForeignKey("cell_sets.id", ondelete="SET NULL"),
        comment="the set an update started from; NULL for a full build",
    )
    n_cells: Mapped[int]
    n_images: Mapped[int] = mapped_column(comment="images of the collection in at least one cell")
    purpose: Mapped[str] = mapped_column(
        String(16),
        server_default="serving",
        comment="serving (queries use the highest) or baseline (evaluation only)",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class Cell(Base):
    """A circular cell, immutable once written; cell sets list the cells they contain."""

    __tablename__ = "cells"
    __table_args__ = (
        CheckConstraint(
            "scheme IN (" + ", ".join(f"'{s}'" for s in CELL_SCHEMES) + ")", name="scheme"
        ),
        CheckConstraint("orientation IN (0, 45)", name="orientation"),
        CheckConstraint("radius_m > 0", name="radius_positive"),
        Index("ix_cells_centre", "centre", postgresql_using="gist"),
        Index("ix_cells_circle", "circle", postgresql_using="gist"),
    )

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(
        ForeignKey("collections.id", ondelete="CASCADE"), index=True
    )
    first_set_id: Mapped[int | None] = mapped_column(
        ForeignKey("cell_sets.id", ondelete="SET NULL"), comment="the set that created the cell"
    )
    scheme: Mapped[str] = mapped_column(String(16))
    depth: Mapped[int] = mapped_column(comment="splits from the root (0); 0 for fixed cells")
    orientation: Mapped[int] = mapped_column(
        SmallInteger, comment="degrees: 0 splits cardinally, 45 diagonally"
    )
    centre: Mapped[WKBElement] = mapped_column(
        Geometry("POINT", srid=-1, spatial_index=False), comment="in the collection's SRID"
    )
    radius_m: Mapped[float]
    circle: Mapped[WKBElement] = mapped_column(
        Geometry("POLYGON", srid=-1, spatial_index=False),
        comment="the circle as a polygon, for display (membership uses centre and radius)",
    )
    n_images: Mapped[int]
    n_features: Mapped[int] = mapped_column(BigInteger)
    over_limit: Mapped[bool] = mapped_column(
        Boolean,
        server_default="false",
        comment="holds more than n_max but is at the minimum radius, so was not split",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class CellSetCell(Base):
    """Which cells a cell set version contains (an update shares its unchanged cells)."""

    __tablename__ = "cell_set_cells"
    __table_args__ = (Index("ix_cell_set_cells_cell_id", "cell_id"),)

    set_id: Mapped[int] = mapped_column(
        ForeignKey("cell_sets.id", ondelete="CASCADE"), primary_key=True
    )
    cell_id: Mapped[int] = mapped_column(
        ForeignKey("cells.id", ondelete="CASCADE"), primary_key=True
    )


class CellMemberList(Base):
    """The images of a cell, as one sorted array per cell (the view ``cell_members`` unnests).

    One row per cell instead of one per (cell, image): a 10-million-image build writes a
    few thousand rows instead of ~15 million, and an index build reads its cell in one row.
    """

    __tablename__ = "cell_member_lists"

    cell_id: Mapped[int] = mapped_column(
        ForeignKey("cells.id", ondelete="CASCADE"), primary_key=True
    )
    image_ids: Mapped[list[int]] = mapped_column(
        ARRAY(Integer), comment="ids of the images inside the circle, ascending"
    )


class SchemaSqlFile(Base):
    """Which version of each ``db/*.sql`` file the database runs (repeatable migrations)."""

    __tablename__ = "schema_sql_files"

    name: Mapped[str] = mapped_column(Text, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64))
    applied_at: Mapped[datetime] = mapped_column(server_default=func.now())
    objects: Mapped[dict[str, str]] = mapped_column(
        JSONB,
        server_default=text("'{}'::jsonb"),
        comment="object ('function utm_srid') -> sha256 of its definition right after "
        "the file was applied",
    )


class CellIndex(Base):
    """The index in service for a cell: its folder and the manifest its files must match."""

    __tablename__ = "cell_indexes"

    cell_id: Mapped[int] = mapped_column(
        ForeignKey("cells.id", ondelete="CASCADE"), primary_key=True
    )
    backend: Mapped[str] = mapped_column(String(32))
    params: Mapped[dict[str, Any]] = mapped_column(JSONB)
    path: Mapped[str] = mapped_column(Text, comment="index folder, relative to the data folder")
    manifest: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="sizes and sha256 of the index files, library versions"
    )
    n_features: Mapped[int] = mapped_column(BigInteger)
    members_sha256: Mapped[str] = mapped_column(
        String(64), comment="of the member image ids it was built from: a change makes it stale"
    )
    built_at: Mapped[datetime] = mapped_column(server_default=func.now())


class EvaluationRun(Base):
    """One `geolocate evaluate` run: its parameters, code version and summary numbers."""

    __tablename__ = "evaluation_runs"

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    label: Mapped[str | None] = mapped_column(Text, comment="a name given with --label")
    params: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="queries source, within_m, ks, prior, seed, scheme, match and pool params"
    )
    code_version: Mapped[str] = mapped_column(Text, comment="package version [+ git commit]")
    summary: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="recall@k, precision@k, errors, confidence, latency (see README)"
    )
    n_queries: Mapped[int]
    out_dir: Mapped[str | None] = mapped_column(Text, comment="where the CSV and plots went")
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class EvaluationQuery(Base):
    """One query of an evaluation run: truth, answer, error, and its top results."""

    __tablename__ = "evaluation_queries"

    run_id: Mapped[int] = mapped_column(
        ForeignKey("evaluation_runs.id", ondelete="CASCADE"), primary_key=True
    )
    ordinal: Mapped[int] = mapped_column(primary_key=True)
    photo: Mapped[str] = mapped_column(Text)
    truth_lat: Mapped[float]
    truth_lon: Mapped[float]
    prior: Mapped[str | None] = mapped_column(Text)
    est_lat: Mapped[float | None]
    est_lon: Mapped[float | None]
    error_m: Mapped[float | None] = mapped_column(comment="estimate to truth, geodesic metres")
    confidence: Mapped[float]
    known: Mapped[bool]
    seconds: Mapped[float]
    n_cells: Mapped[int]
    results: Mapped[list[Any]] = mapped_column(
        JSONB, comment="top results: rank, image_id, path, lat, lon, score, votes, distance_m"
    )
    top_match: Mapped[list[Any] | None] = mapped_column(
        JSONB, comment="inlier pairs [qx, qy, dx, dy] of the top result, for drawing"
    )
    matches_known: Mapped[bool] = mapped_column(
        comment="the query's true database matches are known (precision@k counts it)"
    )
    error: Mapped[str | None] = mapped_column(Text, comment="why the query failed, if it did")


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


class Calibration(Base):
    """A collection's calibrated confidence (`geolocate calibrate`); the highest version serves."""

    __tablename__ = "calibrations"
    __table_args__ = (UniqueConstraint("collection_id", "version"),)

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(
        comment="1, 2, ... per collection; queries use the highest"
    )
    model: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="logistic model: features, standardization, weights, threshold, within_m"
    )
    summary: Mapped[dict[str, Any]] = mapped_column(
        JSONB, comment="sample size, right share, held-out ECE, precision and coverage, seconds"
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())
