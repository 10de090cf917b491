"""`geolocate db`: the catalogue database — embedded cluster and schema migrations."""

import json
from collections import Counter
from typing import Annotated, Any

import typer
from rich.console import Console
from sqlalchemy import text
from sqlalchemy.engine import make_url

from geolocate import downgrade as downgrades
from geolocate import jsonio, schema
from geolocate.cli.context import settings_of
from geolocate.cli.group import Group
from geolocate.config import Settings
from geolocate.database import cluster_for, connect, open_catalogue
from geolocate.errors import ConfigError, SchemaError
from geolocate.housekeeping.gc import GRACE_S, collect
from geolocate.words import plural

app = typer.Typer(
    cls=Group,
    help="The catalogue database: the embedded PostGIS and schema migrations.\n\n"
    "Example: geolocate db status",
    no_args_is_help=True,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def _embedded_only(settings: Settings, command: str) -> None:
    if not settings.embedded:
        raise ConfigError(
            f"`geolocate db {command}` manages the embedded database, but a database URL is "
            "configured: unset GEOLOCATE_DATABASE_URL / --database-url to use the embedded one"
        )


@app.command()
def start(ctx: typer.Context) -> None:
    """Start the embedded PostGIS (creating and migrating it on first use).

    Starting a running database is harmless. Example: geolocate db start
    """
    settings = settings_of(ctx)
    _embedded_only(settings, "start")
    cluster = cluster_for(settings)
    started = cluster.start()
    open_catalogue(settings)
    state = cluster.status()
    verb = "started" if started else "already running"
    out.print(f"embedded PostGIS {verb} (pid {state.pid}, socket {state.socket_dir})")


@app.command()
def stop(ctx: typer.Context) -> None:
    """Stop the embedded PostGIS cleanly. Example: geolocate db stop"""
    settings = settings_of(ctx)
    _embedded_only(settings, "stop")
    stopped = cluster_for(settings).stop()
    out.print("embedded PostGIS stopped" if stopped else "embedded PostGIS was not running")


@app.command()
def status(
    ctx: typer.Context,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Bring up the catalogue and report server, PostGIS and schema revision.

    Example: geolocate db status --json
    """
    settings = settings_of(ctx)
    engine = open_catalogue(settings) if settings.embedded else connect(settings)
    st = schema.state(engine)
    with engine.connect() as conn:
        server = conn.execute(text("SHOW server_version")).scalar_one()
        postgis = conn.execute(
            text("SELECT extversion FROM pg_extension WHERE extname = 'postgis'")
        ).scalar_one_or_none()
    report: dict[str, Any] = {
        "database": "embedded" if settings.embedded else "external",
        # libpq's spelling (psql takes it), not SQLAlchemy's postgresql+psycopg://
        "url": engine.url.set(drivername="postgresql").render_as_string(hide_password=True),
        "data_dir": str(settings.data_dir),
        "server_version": server,
        "postgis_version": postgis,  # None: not enabled yet (`db upgrade` enables it)
        "schema_revision": st.current,
        "schema_head": st.head,
        "schema_up_to_date": st.up_to_date,
    }
    if settings.embedded:
        cluster = cluster_for(settings).status()
        report.update(
            pid=cluster.pid, socket_dir=str(cluster.socket_dir), cluster=str(cluster.root)
        )
    if as_json:
        typer.echo(json.dumps(report))
        return
    for key, value in report.items():
        out.print(f"{key:18} {value}")
    if not st.up_to_date:
        out.print("schema is not current: run `geolocate db upgrade`")


@app.command()
def url(
    ctx: typer.Context,
    show_password: Annotated[
        bool, typer.Option("--show-password", help="Print the password instead of ***.")
    ] = False,
) -> None:
    """Print the catalogue's connection URL (usable by psql and as GEOLOCATE_DATABASE_URL).

    The embedded database on its Unix socket needs no password. Over TCP
    (GEOLOCATE_EMBEDDED_TCP_PORT) or with an external URL the password is shown as ***
    unless --show-password (or keep it in ~/.pgpass).

    Example: psql "$(geolocate db url)"
    """
    settings = settings_of(ctx)
    if settings.database_url is not None:
        parsed = make_url(settings.database_url)
    else:
        cluster = cluster_for(settings)
        cluster.start()
        open_catalogue(settings)
        parsed = make_url(cluster.url())
    typer.echo(parsed.render_as_string(hide_password=not show_password))
    if parsed.password and not show_password:
        where = (
            f", or read it from {cluster_for(settings).password_file}" if settings.embedded else ""
        )
        err.print(
            'the password is shown as ***, which psql cannot use: psql "$(geolocate db url '
            f'--show-password)", or put it in ~/.pgpass{where}'
        )


@app.command()
def upgrade(
    ctx: typer.Context,
    revision: Annotated[str, typer.Argument(help="Target revision.")] = "head",
) -> None:
    """Migrate the catalogue to REVISION (default: head) and apply db/*.sql.

    Example: geolocate db upgrade
    """
    engine = connect(settings_of(ctx))
    schema.upgrade(engine, revision)
    out.print(f"schema at {schema.state(engine).describe()}")


@app.command(context_settings={"ignore_unknown_options": True})
def downgrade(
    ctx: typer.Context,
    revision: Annotated[
        str, typer.Argument(help="Target revision: an id (0003), -1 (one step), or base.")
    ],
    yes: Annotated[
        bool,
        typer.Option(
            "--yes", help="Delete the rows (and the files they name) that the downgrade drops."
        ),
    ] = False,
) -> None:
    """Migrate the catalogue down to REVISION. Example: geolocate db downgrade -1

    A downgrade that would delete catalogue rows (or columns of them) is refused, naming
    how many rows of which tables, unless --yes: then the index folders, feature shards
    and evaluation folders those rows named are removed from the data folder too. With
    the embedded database, the next command migrates it back to head, empty.
    """
    settings = settings_of(ctx)
    engine = connect(settings)
    loss = downgrades.downgrade(engine, revision, allow_loss=yes)
    if not loss.empty:
        out.print(f"deleted {loss.describe()}")
    removed = downgrades.remove_files(settings.data_dir, loss.files)
    if removed:
        kinds = Counter(p.relative_to(settings.data_dir.resolve()).parts[0] for p in removed)
        listed = ", ".join(f"{n} from {kind}/" for kind, n in sorted(kinds.items()))
        out.print(f"removed {listed} of {settings.data_dir}")
    out.print(f"schema at {schema.state(engine).describe()}")


@app.command()
def current(ctx: typer.Context) -> None:
    """Print the catalogue's schema revision. Example: geolocate db current"""
    engine = connect(settings_of(ctx))
    out.print(schema.state(engine).describe())


@app.command()
def check(ctx: typer.Context) -> None:
    """Exit non-zero unless the schema matches this version exactly (revision, tables, db/ files).

    Example: geolocate db check
    """
    engine = connect(settings_of(ctx))
    problems = schema.check(engine)
    if problems:
        raise SchemaError("; ".join(problems))
    out.print(f"schema OK at {schema.state(engine).describe()}")


@app.command()
def gc(
    ctx: typer.Context,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Only report what would be removed.")
    ] = False,
    grace: Annotated[
        float,
        typer.Option(
            "--grace",
            help="Seconds: a file younger than this is kept unless no job can be writing it.",
            min=0,
        ),
    ] = GRACE_S,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Report and reclaim files no catalogue row points to: orphan feature shards (also
    shards no image uses after overlapping ingests), index folders no index row names, and
    the *.tmp folders of a killed index build. The data folder must belong to this
    catalogue.

    Example: geolocate db gc --dry-run
    """
    settings = settings_of(ctx)
    report = collect(open_catalogue(settings), settings.data_dir, dry_run=dry_run, grace_s=grace)
    if as_json:
        typer.echo(jsonio.dumps(report.as_dict()))
        return
    for o in report.orphans:
        out.print(f"{o.action:40} {o.kind:28} {o.bytes / 2**20:8.1f} MiB  {o.path}")
    verb = "would reclaim" if dry_run else "reclaimed"
    kept = sum(1 for o in report.orphans if o.action.startswith("kept"))
    out.print(
        f"{verb} {report.reclaimed_bytes / 2**20:,.1f} MiB in "
        f"{plural(len(report.orphans) - kept, 'file or folder', 'files or folders')}"
        + (f"; kept {kept} that a running job may still write" if kept else "")
    )
