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


class CollectionNotFound(GeolocateError):
    """No collection has the name given."""


class EmptyCollection(GeolocateError):
    """The collection has no images (with positions) to work on."""


class CellSetMissing(GeolocateError):
    """An operation needs cells, but the collection has no cell set yet."""


class CellBuildBusy(GeolocateError):
    """Another cells build or update of the same collection is running."""

    exit_code = 3
