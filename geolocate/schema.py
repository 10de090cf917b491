"""The catalogue schema: Alembic migrations for tables, ``db/*.sql`` for functions and views.

Tables belong to migrations (``migrations/versions``). Functions, triggers and views belong
to the idempotent files in ``db/`` (``CREATE OR REPLACE``), applied in name order whenever a
migration run ends at head, and recorded with their sha256 in ``schema_sql_files`` — the
"repeatable migration" pattern: a file can change without a new revision, and an old
revision never runs a newer file against tables that do not exist yet.

Processes that start together on one catalogue (two commands on a fresh data folder, or
after an upgrade of geolocate) must not migrate it at once: the schema lock
(:attr:`~geolocate.catalogue.locks.Lock.SCHEMA`) is held alone by whoever migrates or
re-applies the files, and shared by whoever reads the schema's state.
"""

import json
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, MetaData, text

from geolocate import sqlobjects
from geolocate.catalogue.locks import Lock, held
from geolocate.errors import SchemaError
from geolocate.hashing import sha256_hex

# PostGIS's own tables: never part of our drift checks.
POSTGIS_TABLES = frozenset(
    {
        "spatial_ref_sys",
        "geometry_columns",
        "geography_columns",
        "raster_columns",
        "raster_overviews",
        "layer",
        "topology",
    }
)


def package_dir(name: str) -> Path:
    """A folder shipped inside the package (``sql`` or ``migrations``)."""
    return Path(str(resources.files("geolocate") / name))


def sql_files() -> list[Path]:
    return sorted(package_dir("sql").glob("*.sql"))


def include_object(
    obj: Any, name: str | None, obj_type: str, reflected: bool, compare_to: Any
) -> bool:
    """Alembic filter: leave PostGIS's tables and schemas out of autogenerate and drift checks."""
    if obj_type == "table" and name in POSTGIS_TABLES:
        return False
    return not (obj_type == "table" and getattr(obj, "schema", None) in ("topology", "tiger"))


def alembic_config(connection: Connection | None = None) -> Config:
    """An Alembic config on the packaged migrations, optionally bound to ``connection``."""
    config = Config()
    config.set_main_option("script_location", str(package_dir("migrations")))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def head_revision() -> str:
    heads = ScriptDirectory.from_config(alembic_config()).get_heads()
    if len(heads) != 1:
        raise SchemaError(
            f"the migrations have {len(heads)} heads ({', '.join(heads)}); expected 1"
        )
    return heads[0]


def current_revision(connection: Connection) -> str | None:
    return MigrationContext.configure(connection).get_current_revision()


VIEW_PATTERN = re.compile(r"CREATE\s+(?:OR\s+REPLACE\s+)?VIEW\s+((?:\w+\.)?\w+)", re.IGNORECASE)


def drop_views(connection: Connection) -> None:
    """Drop the views of ``db/*.sql`` before migrations run; reaching head recreates them.

    Views pin the columns they read, so a migration could not alter or drop those. Without
    CASCADE: a view of the user's built on ours makes the migration stop, not vanish.
    """
    names = [m for path in sql_files() for m in VIEW_PATTERN.findall(path.read_text())]
    for name in reversed(names):  # gis.cells: schema-qualified (a missing schema is skipped)
        quoted = ".".join(f'"{part}"' for part in name.split("."))
        connection.execute(text(f"DROP VIEW IF EXISTS {quoted}"))


def recorded_sql_files(connection: Connection) -> dict[str, str]:
    """File name -> sha256 of the ``db/*.sql`` files as last applied to this database."""
    rows = connection.execute(text("SELECT name, sha256 FROM schema_sql_files"))
    return {str(row[0]): str(row[1]) for row in rows}


def apply_sql_files(connection: Connection) -> list[str]:
    """(Re)apply every ``db/*.sql`` file; returns the names whose content changed.

    Afterwards the definitions of the objects each file made are fingerprinted and
    recorded beside its checksum (see :mod:`geolocate.sqlobjects`).
    """
    changed = []
    recorded = recorded_sql_files(connection)
    paths = sql_files()
    for path in paths:
        digest = sha256_hex(path)
        # Raw DBAPI cursor: a file holds many statements and may contain '%' or ':name'.
        dbapi = connection.connection.driver_connection
        assert dbapi is not None
        with dbapi.cursor() as cursor:
            cursor.execute(path.read_text())
        if recorded.get(path.name) != digest:
            changed.append(path.name)
        connection.execute(
            text(
                "INSERT INTO schema_sql_files (name, sha256) VALUES (:n, :h) "
                "ON CONFLICT (name) DO UPDATE SET sha256 = EXCLUDED.sha256, applied_at = now()"
            ),
            {"n": path.name, "h": digest},
        )
    for name, objects in sqlobjects.file_objects(paths).items():
        connection.execute(
            text("UPDATE schema_sql_files SET objects = CAST(:o AS jsonb) WHERE name = :n"),
            {"n": name, "o": json.dumps(sqlobjects.fingerprints(connection, objects))},
        )
    return changed


def object_drift(connection: Connection) -> dict[str, list[str]]:
    """File name -> its objects that were dropped or changed since it was applied."""
    rows = connection.execute(text("SELECT name, objects FROM schema_sql_files"))
    return sqlobjects.drift(connection, {str(r[0]): dict(r[1]) for r in rows})


def stale_sql_files(connection: Connection) -> list[str]:
    """Names of ``db/*.sql`` files whose current content the database does not run.

    A file is stale when its text changed since it was applied, or when an object it
    defines was dropped or altered in the database since.
    """
    recorded = recorded_sql_files(connection)
    drifted = object_drift(connection)
    return [
        p.name for p in sql_files() if recorded.get(p.name) != sha256_hex(p) or p.name in drifted
    ]


@dataclass(frozen=True)
class SchemaState:
    current: str | None
    head: str
    known: bool
    stale_files: tuple[str, ...] = ()

    @property
    def at_head(self) -> bool:
        return self.current == self.head

    @property
    def up_to_date(self) -> bool:
        return self.at_head and not self.stale_files

    def describe(self) -> str:
        if self.current is None:
            return f"empty (no schema; head is {self.head})"
        if self.at_head and self.stale_files:
            files = ", ".join(self.stale_files)
            return f"{self.current} (head; db/ files changed or not in force: {files})"
        if self.at_head:
            return f"{self.current} (head)"
        if not self.known:
            return f"{self.current} (unknown to this geolocate; head is {self.head})"
        return f"{self.current} (behind head {self.head})"


def state(engine: Engine) -> SchemaState:
    """Where the catalogue's schema stands (never read halfway through a migration)."""
    with held(engine, Lock.SCHEMA, 0, shared=True):
        return _state(engine)


def _state(engine: Engine) -> SchemaState:
    head = head_revision()
    with engine.connect() as conn:
        current = current_revision(conn)
        stale = tuple(stale_sql_files(conn)) if current == head else ()
    script = ScriptDirectory.from_config(alembic_config())
    known = current is None or _revision_exists(script, current)
    return SchemaState(current=current, head=head, known=known, stale_files=stale)


def _revision_exists(script: ScriptDirectory, revision: str) -> bool:
    try:
        return script.get_revision(revision) is not None
    except Exception:  # alembic raises several types for unknown ids
        return False


def require_current(engine: Engine) -> None:
    """Raise SchemaError unless the catalogue is at this version's head revision."""
    _require_current(state(engine))


def _require_current(st: SchemaState) -> None:
    if st.up_to_date:
        return
    if not st.known:
        raise SchemaError(
            f"the database is at schema revision {st.current}, unknown to this geolocate "
            f"(head {st.head}): it was migrated by a newer geolocate — upgrade geolocate, "
            "or run `geolocate db upgrade` if it is a branch of ours"
        )
    raise SchemaError(f"the database schema is {st.describe()}: run `geolocate db upgrade`")


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Migrate to ``revision`` and (at head) re-apply the db/*.sql files."""
    with held(engine, Lock.SCHEMA, 0):
        st = _state(engine)
        if not st.known:
            _require_current(st)
        with engine.begin() as conn:
            command.upgrade(alembic_config(conn), revision)


def upgrade_if_behind(engine: Engine) -> None:
    """Migrate a catalogue of ours that is behind head or drifted; nothing if another
    process did it while this one waited for the lock."""
    st = state(engine)
    if not st.known or st.up_to_date:
        return
    with held(engine, Lock.SCHEMA, 0):
        if _state(engine).up_to_date:
            return
        with engine.begin() as conn:
            command.upgrade(alembic_config(conn), "head")


def downgrade(engine: Engine, revision: str) -> None:
    with held(engine, Lock.SCHEMA, 0), engine.begin() as conn:
        command.downgrade(alembic_config(conn), revision)


def check(engine: Engine) -> list[str]:
    """Everything that differs between the database and this version; empty when all agree."""
    from geolocate.models import Base

    with held(engine, Lock.SCHEMA, 0, shared=True):
        return _check(engine, Base.metadata)


def _check(engine: Engine, metadata: MetaData) -> list[str]:
    st = _state(engine)
    if not st.at_head:
        return [f"schema revision is {st.describe()}: run `geolocate db upgrade`"]
    problems = []
    with engine.connect() as conn:
        context = MigrationContext.configure(
            conn, opts={"include_object": include_object, "compare_type": True}
        )
        for diff in compare_metadata(context, metadata):
            problems.append(f"table definitions differ from the models: {diff}")
        drifted = object_drift(conn)
        for name in stale_sql_files(conn):
            if name in drifted:
                problems.append(
                    f"db/{name}: {', '.join(drifted[name])}: run `geolocate db upgrade` "
                    "to re-apply it"
                )
            else:
                problems.append(
                    f"db/{name} is not applied in its current form: run `geolocate db upgrade`"
                )
    return problems
