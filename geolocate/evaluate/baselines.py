"""The cell sets a scheme comparison runs on: the current dynamic set, and baseline sets
(``purpose = 'baseline'``, never current) built on demand — a fixed grid at equal index
memory (:mod:`.fixed_match`) or one cell over everything — with their indexes.

A baseline set is reused when one exists for the same images (sha256 of their ids) and,
for ``fixed``, the same dynamic set it was matched to: a re-run builds nothing.
"""

from dataclasses import dataclass
from typing import Any

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue.sql import DB, one
from geolocate.cells import DynamicOptions, FixedOptions, build_dynamic, build_fixed
from geolocate.errors import ConfigError
from geolocate.evaluate.fixed_match import MEMORY_TOLERANCE, choose_fixed, load_positions
from geolocate.index.build import IndexOptions, build_indexes, resolved_params
from geolocate.progress import Progress, note, silent
from geolocate.workspace import Workspace


@dataclass
class SchemeSet:
    scheme: str
    set_id: int
    reused: bool
    stats: dict[str, Any]


def set_stats(conn: DB, set_id: int, collection_features: int) -> dict[str, Any]:
    """Cells, radii, images, indexed features and index bytes of one cell set."""
    row = one(
        conn,
        (
            "SELECT s.version, s.scheme, s.purpose, s.params, s.n_images, "
            "count(c.id) AS n_cells, min(c.radius_m) AS min_r, max(c.radius_m) AS max_r, "
            "coalesce(sum(c.n_features), 0) AS features, count(x.cell_id) AS indexed, "
            "coalesce(sum(x.n_features), 0) AS indexed_features, "
            "coalesce(sum((SELECT sum((f.value->>'bytes')::bigint) "
            "FROM jsonb_each(x.manifest->'files') f)), 0) AS index_bytes "
            "FROM cell_sets s JOIN cell_set_cells sc ON sc.set_id = s.id "
            "JOIN cells c ON c.id = sc.cell_id "
            "LEFT JOIN cell_indexes x ON x.cell_id = c.id "
            "WHERE s.id = %(s)s GROUP BY s.id"
        ),
        {"s": set_id},
    )
    assert row is not None
    row = row._asdict()
    features = int(row["features"])
    return {
        "cell_set_id": set_id,
        "version": int(row["version"]),
        "set_scheme": row["scheme"],
        "purpose": row["purpose"],
        "set_params": dict(row["params"]),
        "n_images": int(row["n_images"]),
        "n_cells": int(row["n_cells"]),
        "min_radius_m": float(row["min_r"]),
        "max_radius_m": float(row["max_r"]),
        "total_features": features,
        "indexed_cells": int(row["indexed"]),
        "indexed_features": int(row["indexed_features"]),
        "index_bytes": int(row["index_bytes"]),
        "features_per_image": features / collection_features if collection_features else None,
    }


def prepare_sets(
    ws: Workspace, schemes: list[str], *, workers: int = 2, progress: Progress = silent
) -> tuple[list[SchemeSet], list[str]]:
    """Get or build each scheme's cell set and build its missing indexes."""
    notes: list[str] = []
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        dyn_set = cellsets.require_current(conn, col)
        dyn_id = dyn_set.id
        pos = load_positions(conn, col.id)
        dyn = set_stats(conn, dyn_id, pos.n_features)
        params = resolved_params(conn, dyn_id, None)
    if dyn["set_scheme"] != "dynamic":
        raise ConfigError(
            f"the current cell set of '{col.name}' is {dyn['set_scheme']}, not dynamic: "
            "build dynamic cells first"
        )
    if dyn["n_images"] != len(pos.ids):
        notes.append(
            f"the dynamic set covers {dyn['n_images']:,} images, the collection has "
            f"{len(pos.ids):,}: update its cells (cells update) for a like-for-like comparison"
        )
    digest = pos.digest()
    chosen: list[SchemeSet] = []
    for scheme in schemes:
        if scheme == "dynamic":
            chosen.append(SchemeSet(scheme, dyn_id, True, dyn))
            continue
        key: dict[str, Any] = {"scheme": scheme, "images_sha256": digest}
        if scheme == "fixed":
            key |= {"matched_to_set": dyn_id, "tolerance": MEMORY_TOLERANCE}
        with ws.engine.connect() as conn:
            found = cellsets.find_baseline(conn, col.id, key)
        if found is not None:
            note(progress, f"{scheme}: reusing baseline cell set {found}")
            chosen.append(SchemeSet(scheme, found, True, {}))
            continue
        if scheme == "fixed":
            choice = choose_fixed(
                pos,
                dyn["total_features"],
                dyn["n_cells"],
                (dyn["min_radius_m"], dyn["max_radius_m"]),
            )
            note(
                progress,
                f"fixed: radius {choice.radius_m:,.1f} m, spacing {choice.spacing_m:,.1f} m "
                f"(~{choice.predicted_features:,} features, {choice.predicted_cells:,} cells; "
                f"dynamic {dyn['total_features']:,})",
            )
            report = build_fixed(
                ws,
                FixedOptions(
                    radius=choice.radius_m,
                    spacing=choice.spacing_m,
                    connections=workers,
                    purpose="baseline",
                    extra_params={"baseline": key, "target_features": dyn["total_features"]},
                ),
            )
        else:
            report = build_dynamic(
                ws,
                DynamicOptions(
                    n_max=max(len(pos.ids), 1),
                    connections=workers,
                    purpose="baseline",
                    extra_params={"baseline": key},
                ),
            )
        note(
            progress,
            f"{scheme}: built baseline cell set {report.set_id} ({report.n_cells:,} cells)",
        )
        chosen.append(SchemeSet(scheme, report.set_id, False, {}))
    for item in chosen:
        built = build_indexes(
            ws, IndexOptions(params=params, workers=workers, cell_set_id=item.set_id), progress
        )
        notes += [f"cell {r.cell_id}: {r.reason}" for r in built if r.status == "skipped-busy"]
        with ws.engine.connect() as conn:
            item.stats = set_stats(conn, item.set_id, pos.n_features)
    fixed = next((s for s in chosen if s.scheme == "fixed"), None)
    if fixed is not None and dyn["total_features"]:
        gap = fixed.stats["total_features"] / dyn["total_features"] - 1
        if abs(gap) > MEMORY_TOLERANCE:
            notes.append(
                f"the fixed set holds {100 * gap:+.1f}% of the dynamic set's indexed features "
                f"(no gap-free grid came within {100 * MEMORY_TOLERANCE:g}%)"
            )
    return chosen, notes
