"""Baselines in one command: dynamic cells vs fixed-radius cells vs one index over everything.

``geolocate evaluate --schemes dynamic,fixed,single`` localizes the same queries against
three cell sets of one collection and stores one run per scheme:

- ``dynamic``: the collection's current (serving) set, the paper's splitter;
- ``fixed``: a *baseline* set of one radius on a square grid, at the dynamic set's index
  memory. Memory is the total number of indexed features (cells overlap, so an image's
  features are stored once per cell holding it). At the default spacing r·√2 a point lies
  in π/2 cells on average *whatever the radius*, so the radius alone barely moves the
  memory; the spacing s sets the overlap (πr²/s² cells per point on average). So for each
  radius of a sweep over the dynamic set's radius range, the spacing is bisected (s ≤ r·√2,
  the widest that leaves no gaps) until the total matches the dynamic total within
  :data:`MEMORY_TOLERANCE`; of the radii that match, the one whose cell count is nearest
  the dynamic set's is kept (same memory, about as many indexes, one radius). Totals are
  computed in numpy from the image positions and feature counts, exactly as the grid
  build counts them, so only the chosen set is built. When nothing matches (a dynamic
  overlap below what a gap-free grid can reach), the nearest total is built and reported.
- ``single``: one cell over the whole collection (a dynamic build with n_max = number of
  images keeps just the root circle). It stores each feature once, so it uses *less*
  memory than the overlapping schemes; it is built with the same index parameters (trees)
  and the memory it actually uses is reported rather than padded with extra trees — a
  kd-tree costs a few bytes per feature beside the 128 of the descriptor, so trees cannot
  make up the difference honestly.

Baseline sets have ``purpose = 'baseline'``: they never become the current set, so
queries, ``cells update`` and ``cell_stats`` keep using the dynamic set. A baseline set is
reused when one exists for the same images (sha256 of their ids) and, for ``fixed``, the
same dynamic set it was matched to: a re-run builds nothing and creates no rows but runs.
"""

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, text

from geolocate.cells import build_dynamic, build_fixed
from geolocate.cells.geometry import covered_radius
from geolocate.cells.points import USABLE
from geolocate.errors import CellSetMissing, ConfigError
from geolocate.evaluate import plots
from geolocate.evaluate.job import EvaluationJob, run_evaluation
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.runner import EvalOptions
from geolocate.evaluate.tables import summary_rows
from geolocate.evaluate.truth import QueryCase, load_queries
from geolocate.index import build as index_build
from geolocate.index.flann import IndexParams
from geolocate.index.folder import Params, params_from_dict
from geolocate.ingest import catalogue

SCHEMES = ("dynamic", "fixed", "single")
MEMORY_TOLERANCE = 0.03
"""The fixed set's total indexed features must lie this close (relative) to dynamic's."""
RADII_SWEPT = 16
BISECTION_STEPS = 28
SEARCH_SAMPLE = 50_000
"""Above this many images the radius/spacing search runs on a seeded sample (scaled)."""
MIN_SPACING = 0.5
"""Narrowest spacing tried, times the radius (about πr²/s² = 4π ≈ 12.6 cells per point)."""

Note = Callable[[str], None]


@dataclass
class Positions:
    """The usable image positions of a collection (what a cell build stages)."""

    ids: np.ndarray
    x: np.ndarray
    y: np.ndarray
    nf: np.ndarray

    @property
    def n_features(self) -> int:
        return int(self.nf.sum())

    def digest(self) -> str:
        return index_build.members_sha256(int(i) for i in self.ids)


@dataclass(frozen=True)
class FixedChoice:
    radius_m: float
    spacing_m: float
    predicted_features: int
    predicted_cells: int
    matched: bool  # within MEMORY_TOLERANCE of the target


@dataclass
class SchemeSet:
    scheme: str
    set_id: int
    reused: bool
    stats: dict[str, Any]


@dataclass
class SchemeRun:
    scheme: str
    label: str
    set: SchemeSet
    job: EvaluationJob


@dataclass
class SchemesReport:
    collection: str
    runs: list[SchemeRun]
    notes: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)


def parse_schemes(text_: str) -> list[str]:
    names = [s.strip() for s in text_.split(",") if s.strip()]
    bad = [s for s in names if s not in SCHEMES]
    if not names or bad:
        raise ConfigError(
            f"--schemes {text_!r}: expected a comma-separated subset of {', '.join(SCHEMES)}"
        )
    return list(dict.fromkeys(names))


def load_positions(conn: Connection, collection_id: int) -> Positions:
    rows = conn.execute(
        text(
            "SELECT id, coalesce(n_features, 0) AS nf, ST_X(geom) AS x, ST_Y(geom) AS y "
            f"FROM images WHERE collection_id = :c AND {USABLE} AND geom IS NOT NULL ORDER BY id"
        ),
        {"c": collection_id},
    ).all()
    return Positions(
        np.array([r.id for r in rows], dtype=np.int64),
        np.array([r.x for r in rows], dtype=np.float64),
        np.array([r.y for r in rows], dtype=np.float64),
        np.array([r.nf for r in rows], dtype=np.int64),
    )


def fixed_totals(pos: Positions, radius: float, spacing: float) -> tuple[int, int]:
    """(indexed features, non-empty cells) of the fixed grid (radius, spacing) over ``pos``.

    The same grid and membership test as :func:`geolocate.cells.fixed.build_fixed`: centres
    ``(i·spacing, j·spacing)``, an image belongs when within ``radius`` + 1 mm.
    """
    if len(pos.x) == 0:
        return 0, 0
    q2 = covered_radius(radius) ** 2
    k = math.ceil(radius / spacing)
    i0 = np.floor(pos.x / spacing).astype(np.int64)
    j0 = np.floor(pos.y / spacing).astype(np.int64)
    total = 0
    hit: list[np.ndarray] = []
    for di in range(-k, k + 2):
        ci = i0 + di
        dx = pos.x - ci.astype(np.float64) * spacing
        for dj in range(-k, k + 2):
            cj = j0 + dj
            dy = pos.y - cj.astype(np.float64) * spacing
            inside = dx * dx + dy * dy <= q2
            if inside.any():
                total += int(pos.nf[inside].sum())
                hit.append(np.stack([ci[inside], cj[inside]], axis=1))
    n_cells = len(np.unique(np.concatenate(hit), axis=0)) if hit else 0
    return total, n_cells


def choose_fixed(
    pos: Positions,
    target_features: int,
    target_cells: int,
    radius_range: tuple[float, float],
    tolerance: float = MEMORY_TOLERANCE,
) -> FixedChoice:
    """The radius and spacing of the fixed grid whose total features matches the target."""
    sample, scale = pos, 1.0
    if len(pos.ids) > SEARCH_SAMPLE:
        pick = np.sort(np.random.default_rng(0).choice(len(pos.ids), SEARCH_SAMPLE, False))
        sample = Positions(pos.ids[pick], pos.x[pick], pos.y[pick], pos.nf[pick])
        scale = pos.n_features / max(sample.n_features, 1)
    lo_r, hi_r = radius_range
    radii = [lo_r] if hi_r <= lo_r * 1.0001 else list(np.geomspace(lo_r, hi_r, RADII_SWEPT))

    def total(r: float, s: float) -> tuple[int, int]:
        f, n = fixed_totals(sample, r, s)
        return round(f * scale), n

    candidates: list[FixedChoice] = []
    for r in map(float, radii):
        tried: list[tuple[float, int, int]] = []
        lo, hi = r * MIN_SPACING, r * math.sqrt(2)  # F falls (about as 1/s²) from lo to hi
        for s in (hi, lo):
            tried.append((s, *total(r, s)))
        if tried[0][1] < target_features < tried[1][1]:
            for _ in range(BISECTION_STEPS):
                mid = (lo + hi) / 2
                f, n = total(r, mid)
                tried.append((mid, f, n))
                if f > target_features:
                    lo = mid
                else:
                    hi = mid
        s, f, n = min(tried, key=lambda t: (abs(t[1] - target_features), -t[0]))
        matched = abs(f - target_features) <= tolerance * target_features
        candidates.append(FixedChoice(r, s, f, n, matched))
    good = [c for c in candidates if c.matched]
    if good:
        return min(good, key=lambda c: abs(math.log(max(c.predicted_cells, 1) / target_cells)))
    return min(candidates, key=lambda c: abs(c.predicted_features - target_features))


def set_stats(conn: Connection, set_id: int, collection_features: int) -> dict[str, Any]:
    """Cells, radii, images, indexed features and index bytes of one cell set."""
    row = (
        conn.execute(
            text(
                "SELECT s.version, s.scheme, s.purpose, s.params, s.n_images, "
                "count(c.id) AS n_cells, min(c.radius_m) AS min_r, max(c.radius_m) AS max_r, "
                "coalesce(sum(c.n_features), 0) AS features, count(x.cell_id) AS indexed, "
                "coalesce(sum(x.n_features), 0) AS indexed_features, "
                "coalesce(sum((SELECT sum((f.value->>'bytes')::bigint) "
                "FROM jsonb_each(x.manifest->'files') f)), 0) AS index_bytes "
                "FROM cell_sets s JOIN cell_set_cells sc ON sc.set_id = s.id "
                "JOIN cells c ON c.id = sc.cell_id "
                "LEFT JOIN cell_indexes x ON x.cell_id = c.id "
                "WHERE s.id = :s GROUP BY s.id"
            ),
            {"s": set_id},
        )
        .mappings()
        .one()
    )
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


def find_baseline(conn: Connection, collection_id: int, key: dict[str, Any]) -> int | None:
    """The newest baseline set built for ``key`` (scheme, images, matched-to set), if any."""
    found = conn.execute(
        text(
            "SELECT id FROM cell_sets WHERE collection_id = :c AND purpose = 'baseline' "
            "AND params->'baseline' = CAST(:k AS jsonb) ORDER BY version DESC LIMIT 1"
        ),
        {"c": collection_id, "k": _json(key)},
    ).scalar_one_or_none()
    return None if found is None else int(found)


def index_params_of(conn: Connection, set_id: int) -> Params:
    """The index parameters most of a set's cells were built with (default: IndexParams())."""
    params = conn.execute(
        text(
            "SELECT x.params FROM cell_set_cells sc JOIN cell_indexes x ON x.cell_id = sc.cell_id "
            "WHERE sc.set_id = :s GROUP BY x.params ORDER BY count(*) DESC, x.params::text LIMIT 1"
        ),
        {"s": set_id},
    ).scalar_one_or_none()
    return IndexParams() if params is None else params_from_dict(dict(params))


def prepare_sets(
    engine: Engine,
    data_dir: Path,
    collection: str,
    schemes: list[str],
    *,
    workers: int = 2,
    note: Note | None = None,
) -> tuple[list[SchemeSet], list[str]]:
    """Get or build each scheme's cell set and build its missing indexes."""
    say = note or (lambda _: None)
    notes: list[str] = []
    with engine.connect() as conn:
        col = catalogue.require_collection(conn, collection)
        dyn_id = conn.execute(
            text("SELECT current_cell_set(:c)"), {"c": col.id}
        ).scalar_one_or_none()
        if dyn_id is None:
            raise CellSetMissing(
                f"collection '{collection}' has no cells yet: run `geolocate cells build "
                f"--collection {collection}` first"
            )
        pos = load_positions(conn, col.id)
        dyn = set_stats(conn, int(dyn_id), pos.n_features)
        params = index_params_of(conn, int(dyn_id))
    if dyn["set_scheme"] != "dynamic":
        raise ConfigError(
            f"the current cell set of '{collection}' is {dyn['set_scheme']}, not dynamic: "
            f"run `geolocate cells build --collection {collection} --n-max N` first"
        )
    if dyn["n_images"] != len(pos.ids):
        notes.append(
            f"the dynamic set covers {dyn['n_images']:,} images, the collection has "
            f"{len(pos.ids):,}: run `geolocate cells update` for a like-for-like comparison"
        )
    digest = pos.digest()
    chosen: list[SchemeSet] = []
    for scheme in schemes:
        if scheme == "dynamic":
            chosen.append(SchemeSet(scheme, int(dyn_id), True, dyn))
            continue
        key: dict[str, Any] = {"scheme": scheme, "images_sha256": digest}
        if scheme == "fixed":
            key |= {"matched_to_set": int(dyn_id), "tolerance": MEMORY_TOLERANCE}
        with engine.connect() as conn:
            found = find_baseline(conn, col.id, key)
        if found is not None:
            say(f"{scheme}: reusing baseline cell set {found}")
            chosen.append(SchemeSet(scheme, found, True, {}))
            continue
        if scheme == "fixed":
            choice = choose_fixed(
                pos,
                dyn["total_features"],
                dyn["n_cells"],
                (dyn["min_radius_m"], dyn["max_radius_m"]),
            )
            say(
                f"fixed: radius {choice.radius_m:,.1f} m, spacing {choice.spacing_m:,.1f} m "
                f"(~{choice.predicted_features:,} features, {choice.predicted_cells:,} cells; "
                f"dynamic {dyn['total_features']:,})"
            )
            report = build_fixed(
                engine,
                collection,
                radius=choice.radius_m,
                spacing=choice.spacing_m,
                workers=workers,
                purpose="baseline",
                extra_params={"baseline": key, "target_features": dyn["total_features"]},
            )
        else:
            report = build_dynamic(
                engine,
                collection,
                n_max=max(len(pos.ids), 1),
                workers=workers,
                purpose="baseline",
                extra_params={"baseline": key},
            )
        say(f"{scheme}: built baseline cell set {report.set_id} ({report.n_cells:,} cells)")
        chosen.append(SchemeSet(scheme, report.set_id, False, {}))
    for item in chosen:
        todo = index_build.plan(engine, data_dir, col.id, "stale", params, cell_set_id=item.set_id)
        if todo:
            say(f"{item.scheme}: building {len(todo)} cell index(es)")
            for result in index_build.build_many(engine, data_dir, col.id, todo, params, workers):
                if result.status == "skipped-busy":
                    notes.append(f"cell {result.cell_id}: {result.reason}")
        with engine.connect() as conn:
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


def evaluate_schemes(
    engine: Engine,
    data_dir: Path,
    collection: str,
    queries: Path | list[QueryCase],
    options: EvalOptions,
    schemes: list[str],
    *,
    label: str | None = None,
    out_dir: Path | None = None,
    plot_dir: Path | None = None,
    workers: int = 2,
    note: Note | None = None,
    advance: Callable[[Outcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> SchemesReport:
    """Prepare each scheme's cell set, then evaluate the same queries on each (one run each)."""
    chosen, notes = prepare_sets(engine, data_dir, collection, schemes, workers=workers, note=note)
    extra: dict[str, Any] = {}
    if isinstance(queries, Path):
        cases, skipped = load_queries(queries)
        extra = {"queries": str(queries), "skipped": [str(s) for s in skipped]}
    else:
        cases = queries
    report = SchemesReport(collection, [], notes)
    for item in chosen:
        run_label = f"{label}-{item.scheme}" if label else item.scheme
        job = run_evaluation(
            engine,
            data_dir,
            collection,
            cases,
            replace(options, cell_set_id=item.set_id),
            label=run_label,
            out_dir=out_dir / item.scheme if out_dir is not None else None,
            extra_params={
                **extra,
                "scheme": item.scheme,
                "schemes": schemes,
                **{
                    k: item.stats[k]
                    for k in (
                        "n_cells",
                        "min_radius_m",
                        "max_radius_m",
                        "total_features",
                        "indexed_features",
                        "index_bytes",
                        "features_per_image",
                        "set_params",
                    )
                },
            },
            advance=advance,
            on_start=on_start,
        )
        report.runs.append(SchemeRun(item.scheme, run_label, item, job))
    if plot_dir is not None:
        report.plots = plots.write_plots(
            {r.scheme: r.job.evaluation.outcomes for r in report.runs},
            options.within_m,
            max(options.ks),
            plot_dir,
        )
    return report


def comparison_rows(report: SchemesReport) -> list[tuple[str, list[str]]]:
    """(measure, one value per scheme): the cell sets, then the summary rows."""
    runs = report.runs
    st = [r.set.stats for r in runs]
    rows: list[tuple[str, list[str]]] = [
        ("run", [str(r.job.run_id) for r in runs]),
        ("cell set", [f"{s['cell_set_id']} ({s['purpose']})" for s in st]),
        ("cells", [f"{s['n_cells']:,}" for s in st]),
        (
            "radius range",
            [
                f"{s['min_radius_m']:,.0f} m"
                if round(s["min_radius_m"]) == round(s["max_radius_m"])
                else f"{s['min_radius_m']:,.0f} .. {s['max_radius_m']:,.0f} m"
                for s in st
            ],
        ),
        ("total indexed features", [f"{s['indexed_features']:,}" for s in st]),
        ("index bytes", [_bytes(s["index_bytes"]) for s in st]),
        (
            "features per image (overlap)",
            [
                "-" if s["features_per_image"] is None else f"{s['features_per_image']:.2f}"
                for s in st
            ],
        ),
    ]
    per_run = [dict(summary_rows(r.job.evaluation.summary)) for r in runs]
    for measure in dict.fromkeys(m for one in per_run for m in one):
        rows.append((measure, [one.get(measure, "-") for one in per_run]))
    return rows


def runs_json(report: SchemesReport) -> list[dict[str, Any]]:
    return [
        {
            "run": r.job.run_id,
            "scheme": r.scheme,
            "label": r.label,
            "cell_set_id": r.set.set_id,
            "reused_set": r.set.reused,
            "out_dir": str(r.job.out_dir),
            "set": r.set.stats,
            **r.job.evaluation.summary.as_dict(),
        }
        for r in report.runs
    ]


def _bytes(n: int) -> str:
    return f"{n / 2**20:,.1f} MiB" if n >= 2**20 else f"{n / 2**10:,.1f} KiB"


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True)
