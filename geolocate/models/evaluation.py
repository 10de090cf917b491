"""Evaluation runs, their queries, and calibrations fitted on a collection."""

from datetime import datetime
from typing import Any

from sqlalchemy import (
    ForeignKey,
    Identity,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from geolocate.models.base import Base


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
