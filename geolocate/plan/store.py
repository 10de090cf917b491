"""A plan's rows: find or create it by name, stage input geometries, update its settings."""

from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text

from geolocate import jsonio
from geolocate.errors import ConfigError


@dataclass(frozen=True)
class Plan:
    id: int
    name: str
    srid: int
    params: dict[str, Any]


def stage(conn: Connection, table: str, geometries: list[str]) -> None:
    """A temporary table `table(geom)` of the GeoJSON geometries, WGS84, in one statement."""
    conn.execute(text(f"DROP TABLE IF EXISTS pg_temp.{table}"))
    conn.execute(text(f"CREATE TEMPORARY TABLE {table} (geom geometry NOT NULL) ON COMMIT DROP"))
    conn.execute(
        text(
            f"INSERT INTO {table} (geom) "
            "SELECT ST_SetSRID(ST_GeomFromGeoJSON(g), 4326) FROM unnest(CAST(:gs AS text[])) g"
        ),
        {"gs": geometries},
    )


def find(conn: Connection, name: str) -> Plan | None:
    row = conn.execute(
        text("SELECT id, srid, params FROM capture_plans WHERE name = :n FOR UPDATE"), {"n": name}
    ).one_or_none()
    return None if row is None else Plan(row[0], name, row[1], dict(row[2]))


def require(conn: Connection, name: str) -> Plan:
    plan = find(conn, name)
    if plan is None:
        names = conn.execute(text("SELECT name FROM capture_plans ORDER BY name")).scalars().all()
        known = f" (plans: {', '.join(names)})" if names else " (there are no plans yet)"
        raise ConfigError(
            f"no capture plan named {name!r}{known}: `geolocate plan roads` makes one"
        )
    return plan


def find_or_create(conn: Connection, name: str, staged: str) -> Plan:
    """The plan called `name`; a new one takes the UTM zone of the staged input's centre."""
    plan = find(conn, name)
    if plan is not None:
        return plan
    srid = conn.execute(
        text(f"SELECT utm_srid(ST_Centroid(ST_Collect(geom))) FROM {staged}")
    ).scalar_one()
    row = conn.execute(
        text(
            "INSERT INTO capture_plans (name, srid) VALUES (:n, :s) "
            "ON CONFLICT (name) DO NOTHING RETURNING id"
        ),
        {"n": name, "s": srid},
    ).one_or_none()
    if row is None:  # made by someone else in the same moment
        return require(conn, name)
    return Plan(row[0], name, srid, {})


def save_params(conn: Connection, plan: Plan, params: dict[str, Any]) -> Plan:
    conn.execute(
        text("UPDATE capture_plans SET params = CAST(:p AS jsonb) WHERE id = :id"),
        {"p": jsonio.dumps(params), "id": plan.id},
    )
    return Plan(plan.id, plan.name, plan.srid, params)


def counts(conn: Connection, plan: Plan) -> dict[str, int]:
    rows = conn.execute(
        text("SELECT source, count(*) FROM plan_points WHERE plan_id = :p GROUP BY source"),
        {"p": plan.id},
    ).all()
    found = {str(r[0]): int(r[1]) for r in rows}
    return {"road": found.get("road", 0), "grid": found.get("grid", 0)}
