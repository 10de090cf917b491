"""The database password stays in each process: what travels to workers is the URL without it.

A :class:`~geolocate.distributed.site.Site` and every task carry :func:`public` (the URL
with its password removed). The process that runs a task puts the password back with
:func:`with_password`, from what it holds itself:

1. URLs this process was given (the client; its local pool's processes get them from the
   client when the pool starts, through the pool's own pipe, not a task);
2. its own ``GEOLOCATE_DATABASE_URL`` (a Dask worker: `geolocate cluster start` and
   ``local:N`` set it in the workers' environment; `dask worker` on another machine needs
   it set there), when it names the same server, user and database;
3. for the embedded catalogue over TCP, the password file in the data folder (0600).

Otherwise the URL is used as it is (libpq still reads ``PGPASSWORD`` and ``~/.pgpass``).
"""

from collections.abc import Mapping
from pathlib import Path

from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError

from geolocate.config import Settings
from geolocate.embedded import DB_NAME, DB_USER

_KNOWN: dict[str, str] = {}  # public URL -> the URL with its password


def _bare(url: URL) -> str:
    # URL.set(password=None) leaves the password: None means "unchanged" there
    bare = URL.create(url.drivername, url.username, None, url.host, url.port, url.database,
                      url.query)  # fmt: skip
    return str(bare.render_as_string(hide_password=False))


def public(url: str) -> str:
    """``url`` without its password; this process remembers the password for it."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        return url  # not a URL: parse_url reports it where it is used
    if parsed.password is None:
        return url
    bare = _bare(parsed)
    _KNOWN[bare] = url
    return bare


def has_password(url: str) -> bool:
    try:
        return make_url(url).password is not None
    except ArgumentError:
        return False


def known() -> dict[str, str]:
    """The passwords this process holds (handed to its own pool processes)."""
    return dict(_KNOWN)


def remember(urls: Mapping[str, str]) -> None:
    _KNOWN.update(urls)


def resolve(url: str, data_dir: Path) -> str:
    """``url`` with this process's password for it (its own GEOLOCATE_DATABASE_URL: a Dask
    worker reads only its own environment)."""
    return with_password(url, data_dir, Settings().database_url)


def with_password(url: str, data_dir: Path, own_url: str | None) -> str:
    """``url`` as this process connects with it: see the module's docstring for the order.

    ``own_url``: this process's own configured database URL (its GEOLOCATE_DATABASE_URL).
    """
    if url in _KNOWN:
        return _KNOWN[url]
    try:
        parsed = make_url(url)
    except ArgumentError:
        return url
    if parsed.password is not None:
        return url
    if own_url is not None:
        try:
            own = make_url(own_url)
        except ArgumentError:
            own = None
        if own is not None and _same_target(own, parsed):
            return own.set(drivername=parsed.drivername).render_as_string(hide_password=False)
    embedded = parsed.host in ("127.0.0.1", "localhost")
    if embedded and parsed.username == DB_USER and parsed.database == DB_NAME:
        try:
            password = (data_dir / "pg" / "password").read_text().strip()
        except OSError:
            return url
        return parsed.set(password=password).render_as_string(hide_password=False)
    return url


def _same_target(a: URL, b: URL) -> bool:
    """Same server, user and database (the driver may differ: postgresql vs +psycopg)."""
    return (a.host, a.port or 5432, a.username, a.database, dict(a.query)) == (
        b.host,
        b.port or 5432,
        b.username,
        b.database,
        dict(b.query),
    )
