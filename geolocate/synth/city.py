"""`geolocate synth city`: render the database and query images, the manifest and world.json.

Every image is a pure function of (seed, arguments, its index), so the output is the same
byte for byte whatever the number of workers; workers rebuild the world from the arguments
instead of receiving it, and each keeps its own texture cache.
"""

import csv
import io
import itertools
import json
import math
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from geolocate.errors import ConfigError, InvalidOption
from geolocate.parallel import workers_or_all
from geolocate.progress import Event, Progress, silent
from geolocate.synth.exif import gps_exif, write_jpeg
from geolocate.synth.geo import check_extent, check_origin, to_latlon
from geolocate.synth.layout import URBAN_SHARE, points_needed, urban_share_for
from geolocate.synth.positions import db_rows, density_per_km2
from geolocate.synth.queries import degrade, plan_queries
from geolocate.synth.render import Camera, render
from geolocate.synth.roads import write_roads
from geolocate.synth.textures import TextureCache
from geolocate.synth.world import World, make_world

DB_SIZE = 640
DB_FOV_DEG = 67.0
DB_CAMERA_HEIGHT_M = 2.5
VISIBLE_SHARE = 0.02  # a facade "is seen" when it covers 2% of the picture
CHUNK = 36
OUTPUTS = ("db", "query", "manifest.csv", "world.json", "roads.geojson")
TASK = "rendering"


@dataclass(frozen=True)
class CityParams:
    images: int = 1000
    queries: int = 100
    seed: int = 0
    origin: tuple[float, float] = (55.7047, 13.1910)
    extent_km: float | None = None
    workers: int | None = None  # None: all cores
    # Images per km² in the towns over the countryside; None: the layout's own (~180).
    density_contrast: float | None = None

    def validate(self) -> None:
        if self.images < 1:
            raise InvalidOption("images", self.images, "must be at least 1")
        if self.queries < 0:
            raise InvalidOption("queries", self.queries, "must be 0 or more")
        if self.workers is not None and self.workers < 1:
            raise InvalidOption("workers", self.workers, "must be at least 1")
        check_origin(*self.origin)
        if self.extent_km is not None:
            check_extent(self.extent_km, self.origin[0])
        self.urban_share()  # an unreachable contrast fails here, before any pixel

    def urban_share(self) -> float:
        if self.density_contrast is None:
            return URBAN_SHARE
        extent = None if self.extent_km is None else self.extent_km * 1000.0
        return urban_share_for(self.density_contrast, points_needed(self.images), extent)

    def world(self) -> World:
        extent = None if self.extent_km is None else self.extent_km * 1000.0
        return make_world(
            self.seed, points_needed(self.images), extent, self.origin, self.urban_share()
        )


@dataclass(frozen=True)
class Job:
    path: str
    camera: Camera
    lat: float
    lon: float
    heading: float
    degrade_seed: tuple[int, ...] | None = None  # queries only


@dataclass
class CityResult:
    out_dir: Path
    n_db: int
    n_queries: int
    seconds: float
    density_per_km2: tuple[float, float]
    query_kinds: dict[str, int] = field(default_factory=dict)


def db_camera(x: float, y: float, heading: float) -> Camera:
    return Camera(x, y, DB_CAMERA_HEIGHT_M, heading, DB_SIZE, DB_SIZE, DB_FOV_DEG)


def plan(world: World, params: CityParams) -> tuple[list[Job], list[Job], list[str]]:
    """Database jobs (sample point order), query jobs and the queries' kinds."""
    lay = world.layout
    rows = db_rows(lay, world.origin, params.images, 0, params.images)
    db = [
        Job(
            path,
            db_camera(float(lay.x[p]), float(lay.y[p]), float(h)),
            float(a),
            float(o),
            float(h),
        )
        for path, p, a, o, h in zip(
            rows.paths(),
            rows.point.tolist(),
            rows.lat,
            rows.lon,
            rows.heading.tolist(),
            strict=True,
        )
    ]
    specs = plan_queries(world, params.queries)
    qx = np.array([s.camera.x for s in specs])
    qy = np.array([s.camera.y for s in specs])
    qlat, qlon = to_latlon(*world.origin, qx, qy)
    queries = [
        Job(f"query/q{i:05d}.jpg", s.camera, float(a), float(o), round(s.camera.heading, 2), s.seed)
        for i, (s, a, o) in enumerate(zip(specs, qlat, qlon, strict=True))
    ]
    return db, queries, [s.kind for s in specs]


def render_job(world: World, cache: TextureCache, out_dir: Path, job: Job) -> dict[int, float]:
    """Render one image to its JPEG; return the facades it sees and the share of pixels."""
    cam = job.camera
    rgb, ids = render(world, cam, cache)
    if job.degrade_seed is not None:
        rgb = degrade(rgb, ids, job.degrade_seed)
    focal_35mm = round(cam.focal / cam.width * 36.0) if job.degrade_seed is not None else 24
    write_jpeg(out_dir / job.path, rgb, gps_exif(job.lat, job.lon, job.heading, focal_35mm))
    counts = np.bincount(ids[ids >= 0].ravel())
    seen = np.flatnonzero(counts >= VISIBLE_SHARE * ids.size)
    return {int(f): round(float(counts[f]) / ids.size, 4) for f in seen}


_state: dict[str, Any] = {}


def _init_worker(params: CityParams) -> None:
    cv2.setNumThreads(1)  # one core per worker; results do not depend on it
    _state["world"] = params.world()
    _state["cache"] = TextureCache()


def _render_chunk(out_dir: Path, jobs: list[Job]) -> list[dict[int, float]]:
    return [render_job(_state["world"], _state["cache"], out_dir, j) for j in jobs]


def _prepare(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir} exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise ConfigError(f"{out_dir} exists and is not empty: pass --overwrite to replace it")
        for name in OUTPUTS:  # only what this command writes; other files stay
            target = out_dir / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
    (out_dir / "db").mkdir(parents=True, exist_ok=True)
    (out_dir / "query").mkdir(exist_ok=True)


def _render_all(
    params: CityParams,
    world: World,
    out_dir: Path,
    jobs: list[Job],
    progress: Progress,
) -> list[dict[int, float]]:
    """Render every job; the facades each one sees, in job order."""
    workers = min(workers_or_all(params.workers or 0), math.ceil(len(jobs) / CHUNK))
    # One contiguous span of the city per worker, its chunks queued in turn with the other
    # spans', so each worker mostly renders neighbours of what its texture cache holds.
    span = math.ceil(len(jobs) / max(workers, 1) / CHUNK) * CHUNK
    spans = [range(s, min(s + span, len(jobs)), CHUNK) for s in range(0, len(jobs), span)]
    starts = [i for group in itertools.zip_longest(*spans) for i in group if i is not None]
    results: dict[int, list[dict[int, float]]] = {}

    def done(start: int, seen: list[dict[int, float]]) -> None:
        results[start] = seen
        progress(Event(TASK, advance=len(seen)))

    if workers <= 1:
        cv2.setNumThreads(1)
        cache = TextureCache()
        for i in starts:
            done(i, [render_job(world, cache, out_dir, j) for j in jobs[i : i + CHUNK]])
    else:
        ctx = get_context("forkserver")  # no fork of a process that runs threads
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_worker, initargs=(params,)
        ) as pool:
            futures = {pool.submit(_render_chunk, out_dir, jobs[i : i + CHUNK]): i for i in starts}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
    return [seen for i in sorted(results) for seen in results[i]]


def make_city(
    out_dir: Path,
    params: CityParams,
    overwrite: bool = False,
    progress: Progress = silent,
) -> CityResult:
    """Write `db/`, `query/`, `manifest.csv`, `world.json` and `roads.geojson` under `out_dir`."""
    params.validate()
    start = time.perf_counter()
    world = params.world()
    _prepare(out_dir, overwrite)
    db, queries, kinds = plan(world, params)
    progress(Event(TASK, total=len(db) + len(queries)))
    seen = _render_all(params, world, out_dir, db + queries, progress)
    db_seen, q_seen = seen[: len(db)], seen[len(db) :]
    by_facade: dict[int, list[str]] = {}
    for job, facades in zip(db, db_seen, strict=True):
        for f in facades:
            by_facade.setdefault(f, []).append(job.path)
    matches = [sorted({p for f in facades for p in by_facade.get(f, [])}) for facades in q_seen]
    _write_manifest(out_dir / "manifest.csv", db, queries, matches)
    write_roads(out_dir / "roads.geojson", world.layout, world.origin)
    _write_world(out_dir / "world.json", world, params, queries, kinds, q_seen)  # last: done
    return CityResult(
        out_dir=out_dir,
        n_db=len(db),
        n_queries=len(queries),
        seconds=time.perf_counter() - start,
        density_per_km2=density_per_km2(world.layout),
        query_kinds={k: kinds.count(k) for k in sorted(set(kinds))},
    )


def _write_manifest(
    path: Path, db: list[Job], queries: list[Job], matches: list[list[str]]
) -> None:
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(["path", "lat", "lon", "heading", "role", "matches"])
    for job in db:
        out.writerow([job.path, f"{job.lat:.7f}", f"{job.lon:.7f}", f"{job.heading:.2f}", "db", ""])
    for job, m in zip(queries, matches, strict=True):
        row = [
            job.path,
            f"{job.lat:.7f}",
            f"{job.lon:.7f}",
            f"{job.heading:.2f}",
            "query",
            ";".join(m),
        ]
        out.writerow(row)
    path.write_text(buf.getvalue(), encoding="ascii")


def _write_world(
    path: Path,
    world: World,
    params: CityParams,
    queries: list[Job],
    kinds: list[str],
    seen: list[dict[int, float]],
) -> None:
    urban, rural = density_per_km2(world.layout)
    doc = {
        "generator": "geolocate synth city",
        "format": 1,
        # density_contrast only when chosen: the default city's bytes stay as they were
        "params": {
            k: v
            for k, v in asdict(params).items()
            if k != "workers" and (k != "density_contrast" or v is not None)
        },
        **world.describe(),
        "density_images_per_km2": {"urban": round(urban, 3), "rural": round(rural, 3)},
        "db_camera": {
            "width": DB_SIZE,
            "height": DB_SIZE,
            "fov_deg": DB_FOV_DEG,
            "height_m": DB_CAMERA_HEIGHT_M,
            "headings": "street bearing + 30 k, k = 0..11",
            "sample_spacing_m": 80.0,
        },
        "visible_share": VISIBLE_SHARE,
        "queries": [
            {
                "path": job.path,
                "kind": kind,
                **{
                    k: round(v, 4) if isinstance(v, float) else v
                    for k, v in asdict(job.camera).items()
                },
                "facades": {str(f): s for f, s in facades.items()},
            }
            for job, kind, facades in zip(queries, kinds, seen, strict=True)
        ],
    }
    path.write_text(json.dumps(doc, separators=(",", ":")) + "\n", encoding="ascii")
