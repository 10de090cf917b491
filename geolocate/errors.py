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


class InvalidOption(ConfigError):
    """A setting has a value the library cannot use.

    ``field`` is the setting's name in the library (``n_max``, ``within_m``): the library
    never knows the CLI, so the CLI maps the field to its flag (``--n-max``) when it prints.
    """

    def __init__(self, field: str, value: object, problem: str) -> None:
        self.field, self.value, self.problem = field, value, problem
        super().__init__(self.render(field))

    def render(self, name: str) -> str:
        """The message with the setting called ``name`` (a field, or the CLI's flag);
        ``problem`` is a predicate ("must be at least 1")."""
        got = "" if self.value is None else f" (got {self.value!r})"
        return f"{name} {self.problem}{got}"

    def __reduce__(self) -> tuple[type["InvalidOption"], tuple[str, object, str]]:
        return (type(self), (self.field, self.value, self.problem))


class CollectionNotFound(GeolocateError):
    """No collection has the name given: the same message from every command."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.name, self.known = name, known
        shown = ", ".join(known[:10]) + (", ..." if len(known) > 10 else "")
        hint = f"known: {shown}" if known else "there are no collections yet: ingest photos first"
        super().__init__(f"collection {name!r} does not exist ({hint})")

    def __reduce__(self) -> tuple[type["CollectionNotFound"], tuple[str, list[str]]]:
        return (type(self), (self.name, self.known))


class EmptyCollection(GeolocateError):
    """The collection has no images (with positions) to work on."""


class CellBuildBusy(GeolocateError):
    """Another cells build or update of the same collection is running."""

    exit_code = 3


class NotReady(GeolocateError):
    """An earlier step of the flow (ingest, cells, index) has not run yet; says which.

    ``step`` names the command that makes it ready (``cells build``); the CLI turns it into
    the command line to run.
    """

    def __init__(self, message: str, step: str | None = None, collection: str | None = None):
        self.step, self.collection, self.detail = step, collection, message
        super().__init__(message + (f": run {step} first" if step else ""))

    def __reduce__(self) -> tuple[type["NotReady"], tuple[str, str | None, str | None]]:
        return (type(self), (self.detail, self.step, self.collection))


class CellSetMissing(NotReady):
    """An operation needs cells, but the collection has no cell set yet."""


class ClusterError(GeolocateError):
    """The Dask cluster cannot run the job: no scheduler, no workers, or a worker unfit."""


class SchedulerUnreachable(ClusterError):
    """The Dask scheduler does not answer (or stopped answering mid-job); names its address."""


class WorkerSetupError(ClusterError):
    """A Dask worker cannot see the data folder or the database; names the worker and what."""


class CatalogueBusy(GeolocateError):
    """Jobs are writing the catalogue: a schema downgrade would break them."""

    exit_code = 3


class CollectionBusy(GeolocateError):
    """Another job (an ingest, a cell build, an index build) holds the collection's lock."""

    exit_code = 3
