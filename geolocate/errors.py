"""One exception tree for every failure a user can act on.

The CLI prints ``str(error)`` as a single line and exits with ``error.exit_code``;
batch jobs and distributed task wrappers catch :class:`GeolocateError` per item.
Messages say what is wrong *and* what to do, and never contain a password.
"""


class GeolocateError(Exception):
    """Base of every error the tool reports to a user without a traceback."""

    exit_code = 1


class ConfigError(GeolocateError):
    """A setting or option has a value the tool cannot use."""

    exit_code = 2


class DataDirError(GeolocateError):
    """The data folder cannot be created, written or reached."""


class PostgresNotInstalled(GeolocateError):
    """No PostgreSQL server binaries were found for the embedded database."""


class PostgisNotInstalled(GeolocateError):
    """PostgreSQL is there but the PostGIS extension is not."""


class EmbeddedDatabaseError(GeolocateError):
    """The embedded PostgreSQL cluster failed to initialise, start or stop."""


class DatabaseUnreachable(GeolocateError):
    """A configured database URL does not answer."""


class SchemaError(GeolocateError):
    """The catalogue schema is missing, behind, ahead of, or drifted from this version."""


class RejectedItem(GeolocateError):
    """One input item (a photo, a manifest row) that a batch job skips and reports.

    ``reason`` is a short stable code stored in ``ingest_failures`` and counted in summaries
    (e.g. ``truncated``, ``no-gps``); the message says what is wrong with which file.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason

    def __reduce__(self) -> tuple[type["RejectedItem"], tuple[str, str]]:
        # Crosses process-pool boundaries intact.
        return (type(self), (self.reason, str(self)))


class CollectionNotFound(GeolocateError):
    """No collection has the name given."""


class EmptyCollection(GeolocateError):
    """The collection has no images (with positions) to work on."""


class CellSetMissing(GeolocateError):
    """An operation needs cells, but the collection has no cell set yet."""


class CellBuildBusy(GeolocateError):
    """Another cells build or update of the same collection is running."""

    exit_code = 3


class NotReady(GeolocateError):
    """An earlier step of the flow (ingest, cells, index) has not run yet; says which."""


class ClusterError(GeolocateError):
    """The Dask cluster cannot run the job: no scheduler, no workers, or a worker unfit."""


class SchedulerUnreachable(ClusterError):
    """The Dask scheduler does not answer (or stopped answering mid-job); names its address."""


class WorkerSetupError(ClusterError):
    """A Dask worker cannot see the data folder or the database; names the worker and what."""
