"""How the catalogue layer runs SQL: psycopg named parameters, named-tuple rows."""

from collections.abc import Mapping
from typing import Any

import psycopg
from psycopg.rows import namedtuple_row
from sqlalchemy import Connection

DB = Connection | psycopg.Connection[Any]
"""A SQLAlchemy connection or the psycopg connection under one."""


def driver(conn: DB) -> "psycopg.Connection[Any]":
    """The psycopg connection under a SQLAlchemy one (same transaction)."""
    if isinstance(conn, psycopg.Connection):
        return conn
    raw = conn.connection.driver_connection
    assert isinstance(raw, psycopg.Connection)
    return raw


def rows(conn: DB, sql: str, params: Mapping[str, Any] | None = None) -> list[Any]:
    """Every row of ``sql`` as named tuples."""
    with driver(conn).cursor(row_factory=namedtuple_row) as cur:
        cur.execute(sql, params)
        return cur.fetchall() if cur.description else []


def one(conn: DB, sql: str, params: Mapping[str, Any] | None = None) -> Any | None:
    """The first row of ``sql`` (a named tuple), or None."""
    found = rows(conn, sql, params)
    return found[0] if found else None


def scalar(conn: DB, sql: str, params: Mapping[str, Any] | None = None) -> Any:
    """The first column of the first row, or None when there is no row."""
    row = one(conn, sql, params)
    return None if row is None else row[0]
