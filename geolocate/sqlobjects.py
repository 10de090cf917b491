"""Fingerprints of the functions, views and triggers the ``db/*.sql`` files define.

A file's checksum in ``schema_sql_files`` says which text was applied; it cannot tell that
the objects are still there as applied. Someone can drop the projected-point trigger (new
images then get no ``geom`` and silently fall out of every cell) or replace
``utm_srid()`` by hand. So right after the files are applied, each object's definition as
PostgreSQL prints it (``pg_get_functiondef``, ``pg_get_viewdef`` plus whether the role
``geolocate_reader`` may read the view, ``pg_get_triggerdef`` plus whether the trigger is
enabled) is hashed and recorded beside the file; ``drift``
compares the live objects with those hashes. Comparing PostgreSQL's own rendering on the
same server makes the check independent of whitespace and comments in the files.
"""

import hashlib
import re
from collections.abc import Iterable
from pathlib import Path

from sqlalchemy import Connection, text

# Names outside the public schema keep their schema: 'view gis.cells'.
_DEFINES = re.compile(
    r"CREATE\s+(?:OR\s+REPLACE\s+)?(FUNCTION|VIEW|TRIGGER)\s+((?:\w+\.)?\w+)", re.IGNORECASE
)
READER_ROLE = "geolocate_reader"
MISSING = "missing"

# One row per live definition of a name; several for overloaded functions.
_LIVE = """
SELECT 'function ' || p.proname, pg_get_functiondef(p.oid)
FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace
WHERE n.nspname = 'public' AND p.proname::text = ANY(CAST(:functions AS text[]))
UNION ALL
SELECT 'view ' || v.name,
       pg_get_viewdef(c.oid) || ' reader=' || coalesce((
           SELECT has_table_privilege(r.oid, c.oid, 'SELECT')::text
           FROM pg_roles r WHERE r.rolname = :reader), 'no role')
FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
CROSS JOIN LATERAL (
    SELECT CASE WHEN n.nspname = 'public' THEN '' ELSE n.nspname || '.' END || c.relname AS name
) v
WHERE c.relkind = 'v' AND v.name = ANY(CAST(:views AS text[]))
UNION ALL
SELECT 'trigger ' || t.tgname,
       pg_get_triggerdef(t.oid) || ' enabled=' || t.tgenabled::text
FROM pg_trigger t JOIN pg_class c ON c.oid = t.tgrelid
JOIN pg_namespace n ON n.oid = c.relnamespace
WHERE n.nspname = 'public' AND NOT t.tgisinternal
  AND t.tgname::text = ANY(CAST(:triggers AS text[]))
"""


def defined_objects(sql: str) -> list[str]:
    """``'function utm_srid'``, ``'view cell_stats'``, ... created by a file's text."""
    found = [f"{kind.lower()} {name}" for kind, name in _DEFINES.findall(sql)]
    return list(dict.fromkeys(found))


def fingerprints(conn: Connection, objects: Iterable[str]) -> dict[str, str]:
    """Object -> sha256 of its live definition(s), or ``MISSING``."""
    wanted = list(objects)
    names: dict[str, list[str]] = {"function": [], "view": [], "trigger": []}
    for obj in wanted:
        kind, name = obj.split(" ", 1)
        names[kind].append(name)
    live: dict[str, list[str]] = {}
    rows = conn.execute(
        text(_LIVE),
        {
            "functions": names["function"],
            "views": names["view"],
            "triggers": names["trigger"],
            "reader": READER_ROLE,
        },
    )
    for obj, definition in rows:
        live.setdefault(str(obj), []).append(str(definition))
    return {
        obj: hashlib.sha256("\n".join(sorted(live[obj])).encode()).hexdigest()
        if obj in live
        else MISSING
        for obj in wanted
    }


def file_objects(paths: Iterable[Path]) -> dict[str, list[str]]:
    """File name -> the objects it defines."""
    return {p.name: defined_objects(p.read_text()) for p in paths}


def drift(conn: Connection, recorded: dict[str, dict[str, str]]) -> dict[str, list[str]]:
    """File name -> how its objects differ from the definitions recorded when applied.

    ``recorded``: file name -> object -> hash, as ``schema_sql_files.objects`` holds them.
    """
    everything = [obj for objs in recorded.values() for obj in objs]
    live = fingerprints(conn, everything)
    found: dict[str, list[str]] = {}
    for name, objects in recorded.items():
        for obj, digest in objects.items():
            if live[obj] == digest:
                continue
            what = "is missing" if live[obj] == MISSING else "differs from the file"
            found.setdefault(name, []).append(f"{obj} {what}")
    return found
