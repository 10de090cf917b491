"""The SQL of bulk position loads: the staging table, the row checks, the index rebuild.

A manifest is COPYed (PostgreSQL's own CSV parser, in C) into a temporary staging table
with one column per header field; every check that decides whether a row can be stored
as it is runs over the whole table at once, and the rows that pass go into ``images`` in
one ``INSERT … SELECT``. The checks are deliberately narrow: a row they do not accept is
handed back to Python, which checks it the way ``sources.manifest_row`` always has (and
so reports it with the same message and line number, or stores it after all).
"""

from dataclasses import dataclass

from psycopg import Cursor, sql

from geolocate.ingest.sources import ManifestLayout

NUMERIC = ("lat", "lon", "heading", "alt_m")  # typed columns: COPY checks them as numbers
# Everything Python's str.strip() strips (str.isspace), so that a path or role that SQL
# accepts is exactly what Python would have made of it.
WHITESPACE = (
    "\t\n\x0b\x0c\r\x1c\x1d\x1e\x1f \x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005"
    "\u2006\u2007\u2008\u2009\u200a\u2028\u2029\u202f\u205f\u3000"
)


@dataclass(frozen=True)
class Staging:
    """The staging table of one manifest: which column holds which field."""

    columns: list[str]  # c1..cN, one per header field
    field: dict[str, str]  # header name -> its column (the last one of that name, as DictReader)

    def col(self, name: str) -> sql.Composable:
        return sql.Identifier(self.field[name]) if name in self.field else sql.SQL("NULL")


def create_staging(cur: Cursor[tuple[object, ...]], layout: ManifestLayout) -> Staging:
    """A temporary table (dropped at commit) with a line number and a column per field."""
    columns = [f"c{i + 1}" for i in range(len(layout.header))]
    field = {name: col for name, col in zip(layout.header, columns, strict=True)}
    kinds = [
        sql.SQL("{} {}").format(
            sql.Identifier(col), sql.SQL("float8" if name in NUMERIC else "text")
        )
        for name, col in zip(layout.header, columns, strict=True)
    ]
    cur.execute("CREATE TEMP SEQUENCE manifest_line CACHE 10000")  # no lock per row
    cur.execute(
        sql.SQL(
            "CREATE TEMP TABLE manifest_rows "
            "(line bigint NOT NULL DEFAULT nextval('manifest_line'), {}) ON COMMIT DROP"
        ).format(sql.SQL(", ").join(kinds))
    )
    cur.execute("ALTER SEQUENCE manifest_line OWNED BY manifest_rows.line")
    return Staging(columns, field)


def copy_statement(staging: Staging) -> sql.Composed:
    return sql.SQL("COPY manifest_rows ({}) FROM STDIN (FORMAT csv)").format(
        sql.SQL(", ").join(map(sql.Identifier, staging.columns))
    )


def role_skip(staging: Staging, role: str) -> tuple[sql.Composed, dict[str, object]]:
    """Rows of another role whose role Python would not strip: dropped (their roles
    returned, for the tally of rows left out)."""
    r = sql.SQL("coalesce({}, '')").format(staging.col("role"))
    return (
        sql.SQL(
            "DELETE FROM manifest_rows WHERE {r} <> %(role)s AND {r} = btrim({r}, %(ws)s) "
            "RETURNING {r}"
        ).format(r=r),
        {"role": role, "ws": WHITESPACE},
    )


def accepted(staging: Staging, role: str | None) -> tuple[sql.Composed, dict[str, object]]:
    """The condition of a row stored as it is; every other row goes back to Python.

    A path is taken only when joining it to the manifest's folder needs no normalisation
    (relative, no empty or dot segment, nothing to strip), so it cannot lead outside;
    lat and lon must be in range and not (0, 0), heading and altitude finite (COPY has
    already parsed them as numbers; NaN compares above infinity in PostgreSQL).
    """
    p, lat, lon = staging.col("path"), staging.col("lat"), staging.col("lon")
    # Cheap tests of the first and last characters (printable ASCII: nothing to strip;
    # not '/' or '.'), no '//' and no segment starting with '.': no '.', '..' or hidden
    # name, so the joined path is the folder + '/' + the path, as normpath would leave it.
    templates = [
        "ascii({p}) BETWEEN 33 AND 126 AND ascii(right({p}, 1)) BETWEEN 33 AND 126",
        "{p} NOT LIKE '/%%' AND {p} NOT LIKE '.%%' AND {p} NOT LIKE '%%/'",
        "strpos({p}, '//') = 0 AND strpos({p}, '/.') = 0",
        "abs({lat}) <= 90 AND abs({lon}) <= 180",
        "NOT (abs({lat}) < 1e-6 AND abs({lon}) < 1e-6)",
    ]
    parts = [sql.SQL(t).format(p=p, lat=lat, lon=lon) for t in templates]
    for name in ("heading", "alt_m"):
        if name in staging.field:
            parts.append(
                sql.SQL("({c} IS NULL OR abs({c}) < 'Infinity')").format(c=staging.col(name))
            )
    params: dict[str, object] = {}
    if role is not None:
        parts.append(sql.SQL("{r} = %(role)s").format(r=staging.col("role")))
        params["role"] = role
    cond = sql.SQL(" AND ").join(parts)
    return sql.SQL("({})").format(cond), params


def insert_statement(staging: Staging, *, careful: bool) -> sql.Composed:
    """Staged rows into images, the projected point generated by PostgreSQL.

    ``careful``: one row per path (the first line) and ON CONFLICT DO NOTHING, for when the
    plain statement met a duplicate (a path listed twice, or a concurrent writer).
    """
    source = (
        sql.SQL("(SELECT DISTINCT ON ({p}) * FROM manifest_rows ORDER BY {p}, line) r")
        if careful
        else sql.SQL("manifest_rows r")
    )
    return sql.SQL(
        "INSERT INTO images (collection_id, srid, source_path, heading_deg, altitude_m, "
        "status, geom_wgs84) "
        "SELECT %(c)s, %(srid)s, %(prefix)s || r.{p}, {heading}, {alt}, 'registered', "
        "ST_SetSRID(ST_MakePoint(r.{lon}, r.{lat}), 4326) FROM {source}"
        + (" ON CONFLICT DO NOTHING" if careful else "")
    ).format(
        p=staging.col("path"),
        lat=staging.col("lat"),
        lon=staging.col("lon"),
        heading=staging.col("heading"),
        alt=staging.col("alt_m"),
        source=source.format(p=staging.col("path")),
    )


@dataclass(frozen=True)
class Rebuild:
    """images' secondary indexes and constraints, saved to be recreated after a load."""

    drops: list[str]
    creates: list[str]


def images_rebuild(cur: Cursor[tuple[object, ...]]) -> Rebuild:
    """images' indexes and constraints but the primary key and partial indexes.

    Read from the catalog rather than listed here, so that what a later migration adds is
    rebuilt as well. Partial indexes stay live: ours leave out the NULLs that rows
    registered by position have (shard, content hash), so those rows cost them nothing,
    and rebuilding them would scan the whole table. Unique ones are recreated first (a
    duplicate fails fast), foreign keys last.
    """
    cur.execute(
        "SELECT conname, contype, pg_get_constraintdef(oid) FROM pg_constraint "
        "WHERE conrelid = 'images'::regclass AND contype IN ('u', 'f', 'x') "
        "ORDER BY contype = 'f', conname"
    )
    constraints = cur.fetchall()
    cur.execute(
        "SELECT c.relname, pg_get_indexdef(i.indexrelid), i.indisunique FROM pg_index i "
        "JOIN pg_class c ON c.oid = i.indexrelid WHERE i.indrelid = 'images'::regclass "
        "AND i.indpred IS NULL "
        "AND NOT EXISTS (SELECT 1 FROM pg_constraint k WHERE k.conrelid = i.indrelid "
        "AND k.conindid = i.indexrelid AND k.contype IN ('p', 'u', 'x')) "
        "ORDER BY NOT i.indisunique, c.relname"
    )
    indexes = cur.fetchall()
    drops = [f"ALTER TABLE images DROP CONSTRAINT {_q(cur, str(n))}" for n, _, _ in constraints]
    drops += [f"DROP INDEX {_q(cur, str(n))}" for n, _, _ in indexes]
    unique = [
        f"ALTER TABLE images ADD CONSTRAINT {_q(cur, str(n))} {d}"
        for n, t, d in constraints
        if t != "f"
    ]
    foreign = [
        f"ALTER TABLE images ADD CONSTRAINT {_q(cur, str(n))} {d}"
        for n, t, d in constraints
        if t == "f"
    ]
    creates = (
        unique + [str(d) for _, d, u in indexes if u] + [str(d) for _, d, u in indexes if not u]
    )
    return Rebuild(drops, creates + foreign)


def _q(cur: Cursor[tuple[object, ...]], name: str) -> str:
    return sql.Identifier(name).as_string(cur)
