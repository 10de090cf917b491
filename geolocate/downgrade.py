"""What a schema downgrade would delete, found by running it and rolling it back.

PostgreSQL DDL is transactional, so the exact loss of ``alembic downgrade REV`` is known by
doing it inside a transaction, comparing the tables, columns and row counts before and
after, and rolling back. That needs no knowledge of what each migration drops (a revision
added later is covered too) and sees deletes as well as drops (0005 deletes the baseline
cell sets). The files that dropped rows pointed to (index folders, feature shards,
evaluation outputs) are listed so that they can be removed with the rows.
"""

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from alembic import command
from alembic.util.exc import CommandError
from sqlalchemy import Connection, Engine, text
from sqlalchemy.exc import OperationalError

from geolocate.catalogue import locks
from geolocate.catalogue.locks import Lock, held
from geolocate.distributed.partitions import set_folder
from geolocate.errors import CatalogueBusy, SchemaError

# Bookkeeping of the schema itself: rewritten by every migration, never user data.
BOOKKEEPING = frozenset({"alembic_version", "schema_sql_files"})
LOCK_TIMEOUT = "10s"  # a running job holds locks a DROP must wait for: say so, do not hang

MANAGED_FOLDERS = ("features", "indexes", "evaluations")  # of the data folder

# Columns that copy what another table holds: dropping them loses nothing.
DERIVED_COLUMNS = frozenset({("images", "srid")})  # its collection's SRID (0009)

# Catalogue rows that name files under the data folder: (table, path column).
FILE_COLUMNS = (
    ("cell_indexes", "path"),
    ("feature_shards", "path"),
    ("evaluation_runs", "out_dir"),
)


@dataclass(frozen=True)
class Loss:
    """What the downgrade deletes: rows per table, columns of kept rows, files."""

    target: str
    rows: dict[str, int] = field(default_factory=dict)  # table -> rows deleted (or dropped)
    dropped_tables: tuple[str, ...] = ()
    columns: dict[str, tuple[int, tuple[str, ...]]] = field(default_factory=dict)
    files: tuple[str, ...] = ()  # paths the deleted rows named (as stored)

    @property
    def empty(self) -> bool:
        return not self.rows and not self.columns

    def describe(self) -> str:
        parts = [f"{_rows(n)} of {table}" for table, n in sorted(self.rows.items())]
        parts += [
            f"columns {', '.join(cols)} of {_rows(n)} of {table}"
            for table, (n, cols) in sorted(self.columns.items())
        ]
        return ", ".join(parts)


def _rows(n: int) -> str:
    return f"{n:,} row" if n == 1 else f"{n:,} rows"


def _user_tables(conn: Connection) -> dict[str, set[str]]:
    """Table name -> column names of the catalogue's own tables in the public schema."""
    rows = conn.execute(
        text(
            "SELECT c.relname, a.attname FROM pg_class c "
            "JOIN pg_namespace n ON n.oid = c.relnamespace "
            "JOIN pg_attribute a ON a.attrelid = c.oid AND a.attnum > 0 AND NOT a.attisdropped "
            "WHERE n.nspname = 'public' AND c.relkind IN ('r', 'p') "
            # tables that belong to an extension (PostGIS's spatial_ref_sys) are not ours
            "AND NOT EXISTS (SELECT 1 FROM pg_depend d WHERE d.objid = c.oid "
            "AND d.deptype = 'e')"
        )
    )
    tables: dict[str, set[str]] = {}
    for name, column in rows:
        if name not in BOOKKEEPING:
            tables.setdefault(str(name), set()).add(str(column))
    return tables


def _count(conn: Connection, table: str) -> int:
    return int(conn.execute(text(f'SELECT count(*) FROM "{table}"')).scalar_one())


def _files(conn: Connection, tables: dict[str, set[str]]) -> set[str]:
    found: set[str] = set()
    for table, column in FILE_COLUMNS:
        if column in tables.get(table, set()):
            found.update(
                str(p)
                for p in conn.execute(
                    text(f'SELECT "{column}" FROM "{table}" WHERE "{column}" IS NOT NULL')
                ).scalars()
            )
    if "partition_sets" in tables:
        # A set's folder holds its partitions' indexes and its top tree; its rows name only
        # the parts, so the folder is named as the build names it (relative, as rows are).
        sets = conn.execute(text("SELECT collection_id, id FROM partition_sets"))
        found.update(str(set_folder(Path(), c, s)) for c, s in sets)
    return found


@contextmanager
def _lock_timeout(conn: Connection) -> Iterator[None]:
    conn.execute(text(f"SET LOCAL lock_timeout = '{LOCK_TIMEOUT}'"))
    try:
        yield
    except OperationalError as exc:
        if getattr(exc.orig, "sqlstate", None) != "55P03":  # lock_not_available
            raise
        raise SchemaError(
            f"the downgrade waited {LOCK_TIMEOUT} for tables another session is using "
            "(a running geolocate job?): let it finish or stop it, then re-run"
        ) from None


def _run(conn: Connection, revision: str) -> None:
    from geolocate.schema import alembic_config

    try:
        command.downgrade(alembic_config(conn), revision)
    except CommandError as exc:
        raise SchemaError(f"cannot downgrade to {revision!r}: {exc}") from None


def _informative(conn: Connection, table: str, columns: tuple[str, ...]) -> int:
    """Rows where one of ``columns`` holds something other than NULL or its default."""
    defaults: dict[str, str | None] = dict(
        conn.execute(
            text(
                "SELECT a.attname, pg_get_expr(d.adbin, d.adrelid) FROM pg_attribute a "
                "LEFT JOIN pg_attrdef d ON d.adrelid = a.attrelid AND d.adnum = a.attnum "
                "WHERE a.attrelid = CAST(:t AS regclass) AND a.attname = ANY(:c)"
            ),
            {"t": f'"{table}"', "c": list(columns)},
        ).all()
    )
    tests = [
        f'("{c}" IS NOT NULL'
        + (f' AND "{c}" IS DISTINCT FROM ({defaults[c]}))' if defaults.get(c) else ")")
        for c in columns
    ]
    where = " OR ".join(tests)
    return int(conn.execute(text(f'SELECT count(*) FROM "{table}" WHERE {where}')).scalar_one())


def plan(engine: Engine, revision: str) -> Loss:
    """The loss of downgrading to ``revision``; the database is left as it was.

    The downgrade runs in a savepoint: after it, the tables and row counts left are
    compared; rolled back to the savepoint, the columns it dropped are read for values
    (a column that only ever held its default, like 0005's ``purpose``, loses nothing).
    """
    with engine.connect() as conn, conn.begin() as tx:
        with _lock_timeout(conn):
            before = _user_tables(conn)
            counts = {t: _count(conn, t) for t in before}
            files = _files(conn, before)
            step = conn.begin_nested()
            _run(conn, revision)
            after = _user_tables(conn)
            left = {t: _count(conn, t) for t in after if t in counts}
            kept = _files(conn, after)
            step.rollback()
            rows = {t: n - left.get(t, 0) for t, n in counts.items() if n > left.get(t, 0)}
            columns: dict[str, tuple[int, tuple[str, ...]]] = {}
            for table in set(before) & set(after):
                gone = tuple(
                    sorted(
                        c for c in before[table] - after[table] if (table, c) not in DERIVED_COLUMNS
                    )
                )
                n = _informative(conn, table, gone) if gone and left[table] else 0
                if n:
                    columns[table] = (n, gone)
        tx.rollback()
    return Loss(
        target=revision,
        rows=rows,
        dropped_tables=tuple(sorted(set(before) - set(after))),
        columns=columns,
        files=tuple(sorted(files - kept)),
    )


def downgrade(engine: Engine, revision: str, *, allow_loss: bool) -> Loss:
    """Downgrade to ``revision``; refuse (SchemaError) if it deletes data, unless allowed.

    Refused (CatalogueBusy) while a job writes the catalogue; none can start until the
    downgrade ends, so the plan's count of what is lost is what the downgrade deletes.
    """
    with _alone(engine), held(engine, Lock.SCHEMA, 0):
        loss = plan(engine, revision)
        if not loss.empty and not allow_loss:
            raise SchemaError(
                f"downgrading to {revision} would delete {loss.describe()}: "
                "re-run with --yes to delete them"
                + (f" (and {len(loss.files)} files they name)" if loss.files else "")
            )
        with engine.connect() as conn, conn.begin(), _lock_timeout(conn):
            _run(conn, revision)
    return loss


@contextmanager
def _alone(engine: Engine) -> Iterator[None]:
    """The catalogue's write lock alone, or CatalogueBusy at once: a job between two of its
    transactions holds no table lock, and would meet columns dropped under it."""
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        if not locks.try_lock(conn, Lock.WRITE, 0):
            pids = ", ".join(map(str, locks.holders(conn, Lock.WRITE, 0))) or "?"
            raise CatalogueBusy(
                f"geolocate jobs are writing the catalogue (PostgreSQL pid {pids}): nothing "
                "was downgraded; let them finish, then downgrade again"
            )
        try:
            yield
        finally:
            locks.unlock(conn, Lock.WRITE, 0)


def remove_files(data_dir: Path, paths: tuple[str, ...]) -> list[Path]:
    """Delete the files and folders that deleted rows named, inside the data folder only.

    Rows store paths relative to the data folder; an evaluation's output folder may be
    anywhere, and only the tool's own folders (features/, indexes/, evaluations/) are
    touched. Returns what was removed.
    """
    owned = [(data_dir / name).resolve() for name in MANAGED_FOLDERS]
    removed = []
    for stored in paths:
        path = (data_dir / stored).resolve()
        if not any(path != top and path.is_relative_to(top) for top in owned):
            continue
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        elif path.exists():
            path.unlink(missing_ok=True)
        else:
            continue
        removed.append(path)
    return removed
