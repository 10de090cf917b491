"""Capture plans (`geolocate plan`) and the gaps `geolocate coverage` finds."""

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
    String,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from geolocate.models.base import Base

PLAN_SOURCES = ("road", "grid")


class CapturePlan(Base):
    """A named plan; its points share one metric SRID (the UTM zone of its first input)."""

    __tablename__ = "capture_plans"
    __table_args__ = (UniqueConstraint("id", "srid"),)  # target of plan_points' foreign key

    id: Mapped[int] = mapped_column(Identity(), primary_key=True)
    name: Mapped[str] = mapped_column(Text, unique=True)
    srid: Mapped[int] = mapped_column(
        comment="metric SRID of the plan (the UTM zone of its first input)"
    )
    params: Mapped[dict[str, Any]] = mapped_column(
        JSONB,
        server_default=text("'{}'::jsonb"),
        comment="views per point (headings, fov_deg, width, height) and each source's "
        "spacing_m and input",
    )
    created_at: Mapped[datetime] = mapped_column(server_default=func.now())


class PlanPoint(Base):
    """One point of a plan, photographed at the plan's headings."""

    __tablename__ = "plan_points"
    __table_args__ = (
        ForeignKeyConstraint(
            ["plan_id", "srid"],
            ["capture_plans.id", "capture_plans.srid"],
            name="fk_plan_points_plan_id_capture_plans",
            ondelete="CASCADE",
            onupdate="CASCADE",
        ),
        UniqueConstraint("plan_id", "source", "ordinal"),
        CheckConstraint(
            "source IN (" + ", ".join(f"'{s}'" for s in PLAN_SOURCES) + ")", name="source"
        ),
        Index("ix_plan_points_geom", "geom", postgresql_using="gist"),
    )

    id: Mapped[int] = mapped_column(BigInteger, Identity(), primary_key=True)
    plan_id: Mapped[int]
    srid: Mapped[int] = mapped_column(comment="the plan's SRID (kept equal by the FK)")
    source: Mapped[str] = mapped_column(String(8), comment="road or grid")
    ordinal: Mapped[int] = mapped_column(
        comment="order within the plan and source: north to south, west to east"
    )
    geom_wgs84: Mapped[WKBElement] = mapped_column(
        Geometry("POINT", srid=4326, spatial_index=False)
    )
    geom: Mapped[WKBElement | None] = mapped_column(
        Geometry("POINT", srid=-1, spatial_index=False),
        Computed("ST_Transform(geom_wgs84, srid)", persisted=True),
        comment="position in the plan's SRID: ST_Transform(geom_wgs84, srid), generated",
    )


class CoverageGap(Base):
    """An uncovered polygon of a collection's latest coverage measurement."""

    __tablename__ = "coverage_gaps"
    __table_args__ = (
        UniqueConstraint("collection_id", "rank"),
        {"comment": "the uncovered polygons of each collection's latest `geolocate coverage`"},
    )

    id: Mapped[int] = mapped_column(BigInteger, Identity(), primary_key=True)
    collection_id: Mapped[int] = mapped_column(ForeignKey("collections.id", ondelete="CASCADE"))
    plan_id: Mapped[int | None] = mapped_column(
        ForeignKey("capture_plans.id", ondelete="CASCADE"),
        comment="the plan measured over; NULL: a region",
    )
    within_m: Mapped[float]
    rank: Mapped[int] = mapped_column(comment="1: the largest gap")
    area_m2: Mapped[float]
    geom_wgs84: Mapped[WKBElement] = mapped_column(
        Geometry("POLYGON", srid=4326, spatial_index=False)
    )
    measured_at: Mapped[datetime] = mapped_column(server_default=func.now())
