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

__all__ = [
    "CELL_SCHEMES",
    "IMAGE_STATUSES",
    "NAMING_CONVENTION",
    "Base",
    "Calibration",
    "Cell",
    "CellIndex",
    "CellMemberList",
    "CellSet",
    "CellSetCell",
    "Collection",
    "EvaluationQuery",
    "EvaluationRun",
    "FeatureShard",
    "Image",
    "IngestFailure",
    "Partition",
    "PartitionSet",
    "SchemaSqlFile",
]
