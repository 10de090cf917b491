"""Cell sets, cells, their members and their indexes."""

from datetime import datetime
from typing import Any

from geoalchemy2 import Geometry, WKBElement
from sqlalchemy import (
    ARRAY,
    BigInteger,
    Boolean,
    CheckConstraint,
    ForeignKey,
    Identity,
    Index,
    Integer,
    SmallInteger,
    String,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from geolocate.models.base import CELL_SCHEMES, Base

# The cell as gis.cells draws it: the circle in lon/lat, exterior ring counter-clockwise.
GIS_POLYGON = "(ST_ForcePolygonCCW(ST_Transform(circle, 4326))::geometry(Polygon, 4326))"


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
        # The polygon of gis.cells (db/950_gis.sql), the same expression: a map's box or
        # vector tile finds its cells by index instead of transforming every circle.
        Index("ix_cells_geom_wgs84", text(GIS_POLYGON), postgresql_using="gist"),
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
