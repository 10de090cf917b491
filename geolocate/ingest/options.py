"""What an ingest is asked to do, and what it reports."""

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from geolocate.errors import RejectedItem
from geolocate.features.image import DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE
from geolocate.features.sift import DEFAULT_MAX_FEATURES

EXIT_SOME_FAILED = 3  # documented: some items failed, the rest were ingested


@dataclass(frozen=True)
class IngestOptions:
    srid: int | None = None
    positions_only: bool = False
    workers: int = 0  # 0: all cores
    max_side: int = DEFAULT_MAX_SIDE
    max_features: int = DEFAULT_MAX_FEATURES
    max_pixels: int = DEFAULT_MAX_PIXELS
    batch_size: int = 64
    allow_outside: bool = False
    # Manifests with a role column: only the rows of this role; None: db; "all": every row.
    role: str | None = None
    retry_failed: bool = True  # photos whose failure is stored are tried again
    # The collection's photos are upright (the rotation filter); None: leave it as it is
    # (true for a new collection).
    upright: bool | None = None


@dataclass
class IngestSummary:
    collection: str
    ingested: int = 0
    present: int = 0
    duplicates: list[tuple[str, str]] = field(default_factory=list)
    failures: list[tuple[str, RejectedItem]] = field(default_factory=list)
    features: int = 0
    failed_before: int = 0  # photos skipped because they failed before (retry_failed off)
    role: str | None = None  # the manifest role taken (None: no manifest was filtered)
    skipped_by_role: dict[str, int] = field(default_factory=dict)  # rows of other roles
    drone_photos: int = 0  # photos read whose EXIF says a drone took them
    upright: bool | None = None  # the collection's setting after the run (None: no collection)

    @property
    def suggest_not_upright(self) -> bool:
        """Drone photos in a collection set upright: they may look straight down."""
        return bool(self.upright and self.drone_photos)

    @property
    def skipped_rows(self) -> int:
        return sum(self.skipped_by_role.values())

    @property
    def failed_by_reason(self) -> dict[str, int]:
        return dict(sorted(Counter(e.reason for _, e in self.failures).items()))

    @property
    def exit_code(self) -> int:
        return EXIT_SOME_FAILED if self.failures else 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "ingested": self.ingested,
            "already_present": self.present,
            "duplicates": [{"path": p, "same_as": o} for p, o in self.duplicates],
            "failed": len(self.failures),
            "failed_by_reason": self.failed_by_reason,
            "failures": [
                {"path": p, "reason": e.reason, "detail": str(e)} for p, e in self.failures
            ],
            "features": self.features,
            "failed_before": self.failed_before,
            "role": self.role,
            "skipped_rows": self.skipped_rows,
            "skipped_by_role": self.skipped_by_role,
            "drone_photos": self.drone_photos,
            "upright": self.upright,
        }

    def __repr__(self) -> str:
        failed = f", {len(self.failures)} failed" if self.failures else ""
        skipped = f", {self.skipped_rows} rows of other roles skipped" if self.skipped_rows else ""
        return (
            f"<IngestSummary {self.collection!r}: {self.ingested} ingested, {self.present} "
            f"already present{failed}{skipped}, {self.features:,} features>"
        )
