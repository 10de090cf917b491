"""Alembic environment for the geolocate catalogue.

Used by `geolocate db ...`, by plain `alembic` (alembic.ini at the repository root) and by
pytest-alembic; all of them either hand over a connection or let the settings choose the
database (the embedded cluster when no URL is configured).
"""

from alembic import context
from alembic.script import ScriptDirectory
from geoalchemy2 import alembic_helpers
from sqlalchemy import Connection, Engine

from geolocate.config import Settings
from geolocate.database import connect
from geolocate.models import Base
from geolocate.schema import apply_sql_files, drop_views, include_object


def _include(obj, name, obj_type, reflected, compare_to):  # type: ignore[no-untyped-def]
    spatial_internal = not alembic_helpers.include_object(  # type: ignore[no-untyped-call]
        obj, name, obj_type, reflected, compare_to
    )
    return include_object(obj, name, obj_type, reflected, compare_to) and not spatial_internal


def run(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        include_object=_include,
        process_revision_directives=alembic_helpers.writer,
        render_item=alembic_helpers.render_item,
        compare_type=True,
        transaction_per_migration=False,
    )
    with context.begin_transaction():
        drop_views(connection)
        context.run_migrations()
        # Functions and views follow the tables once the database is at head.
        heads = ScriptDirectory.from_config(context.config).get_heads()
        if set(context.get_context().get_current_heads()) == set(heads):
            apply_sql_files(connection)


if context.is_offline_mode():
    raise SystemExit("geolocate migrations run online only: drop --sql")

_given = context.config.attributes.get("connection")  # pytest-alembic hands an Engine
if isinstance(_given, Connection):
    run(_given)
else:
    _engine = _given if isinstance(_given, Engine) else connect(Settings())
    with _engine.connect() as _conn:
        run(_conn)
        _conn.commit()
