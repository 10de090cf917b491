"""ORM models of the catalogue tables.

Alembic migrations create these tables; the models mirror them so that application code
gets typed access and `geolocate db check` can detect drift between the two.
Functions, triggers and views are not models: they live in ``db/*.sql``.
"""

from geolocate.models.base import (
    CELL_SCHEMES,
    IMAGE_STATUSES,
    NAMING_CONVENTION,
    Base,
    SchemaSqlFile,
)
from geolocate.models.cells import Cell, CellIndex, CellMemberList, CellSet, CellSetCell
from geolocate.models.evaluation import Calibration, EvaluationQuery, EvaluationRun
from geolocate.models.images import Collection, FeatureShard, Image, IngestFailure
from geolocate.models.partitions import Partition, PartitionSet
from geolocate.models.plans import PLAN_SOURCES, CapturePlan, CoverageGap, PlanPoint

__all__ = [
    "CELL_SCHEMES",
    "IMAGE_STATUSES",
    "NAMING_CONVENTION",
    "PLAN_SOURCES",
    "Base",
    "Calibration",
    "CapturePlan",
    "Cell",
    "CellIndex",
    "CellMemberList",
    "CellSet",
    "CellSetCell",
    "Collection",
    "CoverageGap",
    "EvaluationQuery",
    "EvaluationRun",
    "FeatureShard",
    "Image",
    "IngestFailure",
    "Partition",
    "PartitionSet",
    "PlanPoint",
    "SchemaSqlFile",
]
