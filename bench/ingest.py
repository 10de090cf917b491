"""Ingest benchmarks, each against a baseline in the same run.

1. Photos: `ingest` throughput (images/s) against raw OpenCV (imread + resize + SIFT) on the
   same files with the same number of processes. Target ratio >= 0.9.
2. Bytes on disk per stored feature, keypoints included. Target <= 150.
3. Positions only: a `geolocate synth positions` manifest registered in a fresh catalogue
   (rows/s, per step), beside a plain COPY of the same file into an index-free table, and
   the re-run (every row present). Targets: >= 100k rows/s, ratio to COPY >= 0.5. A second
   baseline, the floor: the same COPY into the shape of a catalogue row (its generated
   points) with its unique path btree and GiST, no checks: no load of indexed catalogue
   rows can beat it, so its ratio to the plain COPY bounds what the target can reach.

    .venv/bin/python bench/ingest.py [--photos 96] [--positions 1000000] [--workers 2]
    .venv/bin/python bench/ingest.py --photos 0 --positions 10000000   # positions only

Photos come from ../shared/data (copied with a distinct trailer so each is new content).
"""

import argparse
import os
import shutil
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import psycopg
from sqlalchemy import Engine, text

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.embedded import EmbeddedCluster
from geolocate.ingest import bulk
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.synth.positions import write_positions
from geolocate.workspace import Workspace

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def raw_sift(path: str) -> int:
    cv2.setNumThreads(1)
    gray = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    f = 1024 / max(gray.shape)
    if f < 1:
        gray = cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    keypoints, _ = cv2.SIFT_create(nfeatures=1000).detectAndCompute(gray, None)
    return len(keypoints)


def make_photos(folder: Path, count: int) -> list[Path]:
    sources = sorted(SHARED.glob("*/images/*"))
    if not sources:
        raise SystemExit(f"no photos under {SHARED}")
    folder.mkdir(parents=True)
    out = []
    for i in range(count):
        src = sources[i % len(sources)]
        dest = folder / f"{i:05d}{src.suffix.lower()}"
        dest.write_bytes(src.read_bytes() + i.to_bytes(4, "big"))  # after EOI: same pixels
        out.append(dest)
    return out


def photos_bench(engine: Engine, root: Path, args: argparse.Namespace) -> None:
    photos = make_photos(root / "photos", args.photos)
    ours, raw = [], []
    for run in range(args.repeat):
        t0 = time.perf_counter()
        with ProcessPoolExecutor(args.workers) as pool:
            list(pool.map(raw_sift, [str(p) for p in photos], chunksize=4))
        raw.append(args.photos / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        summary = ingest(
            Workspace(engine, root, f"photos{run}"),
            [root / "photos"],
            IngestOptions(workers=args.workers),
        )
        ours.append(args.photos / (time.perf_counter() - t0))
        assert summary.ingested == args.photos, summary.as_dict()
    ratios = [a / b for a, b in zip(ours, raw, strict=True)]
    print(f"photos: {args.photos} x {args.repeat} runs, {args.workers} processes")
    print(f"  raw OpenCV imread+resize+SIFT  median {statistics.median(raw):6.2f} images/s")
    print(f"  geolocate ingest               median {statistics.median(ours):6.2f} images/s")
    print(
        f"  ratio ingest/raw               median {statistics.median(ratios):6.3f} "
        f"(min {min(ratios):.3f}, max {max(ratios):.3f}; target >= 0.9)"
    )

    with engine.connect() as conn:
        n_bytes, n_features = conn.execute(
            text("SELECT sum(n_bytes), sum(n_features) FROM feature_shards")
        ).one()
    print(
        f"  bytes on disk per feature      {n_bytes / n_features:6.1f} "
        f"({n_features} features; target <= 150)"
    )


def load_average() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def timed_copy(
    engine: Engine, manifest: Path, table: str, create: str, copy: str, after: tuple[str, ...] = ()
) -> float:
    """Seconds to COPY the file into a fresh ``table`` and run ``after`` (its indexes), in
    one transaction; the table is dropped again."""
    url = engine.url.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(url) as conn:
        conn.execute(create)
        conn.commit()
        t0 = time.perf_counter()
        with open(manifest, "rb") as handle, conn.cursor() as cur, cur.copy(copy) as stream:
            while block := handle.read(bulk.CHUNK_BYTES):
                stream.write(block)
        conn.execute(f"SET maintenance_work_mem = '{bulk.SESSION['maintenance_work_mem']}'")
        for statement in after:
            conn.execute(statement)
        conn.commit()
        seconds = time.perf_counter() - t0
        conn.execute(f"DROP TABLE {table}")
        conn.commit()
    return seconds


def plain_copy(engine: Engine, manifest: Path) -> float:
    """Seconds to COPY the file into a table without indexes: the floor of any load."""
    return timed_copy(
        engine,
        manifest,
        "plain_copy",
        "CREATE TABLE plain_copy (path text, lat float8, lon float8, heading float8)",
        "COPY plain_copy FROM STDIN (FORMAT csv, HEADER)",
    )


def catalogue_floor(engine: Engine, manifest: Path) -> float:
    """Seconds to COPY the file into the shape of a catalogue row: the same columns plus the
    two points PostgreSQL generates (WGS84 and projected), then the unique path btree and the
    GiST images has. No checks, no deduplication, no collection: what any load that stores
    these rows must at least pay, whatever its method."""
    return timed_copy(
        engine,
        manifest,
        "floor_rows",
        "CREATE TABLE floor_rows (path text, lat float8, lon float8, heading float8, "
        "geom_wgs84 geometry(Point, 4326) GENERATED ALWAYS AS "
        "(ST_SetSRID(ST_MakePoint(lon, lat), 4326)) STORED, "
        "geom geometry(Point) GENERATED ALWAYS AS "
        "(ST_Transform(ST_SetSRID(ST_MakePoint(lon, lat), 4326), 32633)) STORED)",
        "COPY floor_rows (path, lat, lon, heading) FROM STDIN (FORMAT csv, HEADER)",
        (
            "CREATE UNIQUE INDEX ON floor_rows (path)",
            "CREATE INDEX ON floor_rows USING gist (geom)",
        ),
    )


def positions_bench(engine: Engine, root: Path, count: int) -> None:
    manifest = root / "positions.csv"
    t0 = time.perf_counter()
    write_positions(manifest, count, seed=1)
    written = time.perf_counter() - t0
    print(f"positions only: {count} rows of `synth positions` ({written:.0f} s to write)")
    copy_s = plain_copy(engine, manifest)
    floor_s = catalogue_floor(engine, manifest)
    t0 = time.perf_counter()
    first = bulk.register_manifest(engine, manifest, "positions", max_pixels=1 << 27)
    load_s = time.perf_counter() - t0
    assert first.ingested == count and not first.failures, first
    t0 = time.perf_counter()
    again = bulk.register_manifest(engine, manifest, "positions", max_pixels=1 << 27)
    rerun_s = time.perf_counter() - t0
    assert again.present == count and again.ingested == 0
    steps = ", ".join(f"{k} {v:.1f} s" for k, v in first.seconds.items())
    rows = [
        ("plain COPY into an index-free table", copy_s),
        ("COPY into a catalogue row + its 2 indexes", floor_s),
        ("geolocate ingest --positions-only", load_s),
        ("  re-run (every row present)", rerun_s),
    ]
    print(f"  {'':40} {'seconds':>8} {'rows/s':>10}")
    for label, seconds in rows:
        print(f"  {label:40} {seconds:8.1f} {count / seconds:10.0f}")
    print(
        f"  ratio ingest/COPY rows/s                 {copy_s / load_s:8.3f}  (target >= 0.5; "
        f">= 100000 rows/s)"
    )
    print(
        f"  ratio floor/COPY rows/s                  {copy_s / floor_s:8.3f}  (the most any "
        "load of these rows into indexed catalogue rows can reach)"
    )
    print(f"  steps: {steps}; indexes rebuilt: {first.rebuilt_indexes}")
    print(f"  load average after: {load_average()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--photos", type=int, default=96)
    parser.add_argument("--positions", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    root = Path(tempfile.mkdtemp(prefix="glb-", dir="/tmp"))
    root.chmod(0o755)
    cluster = EmbeddedCluster(root)
    try:
        engine = open_catalogue(Settings(data_dir=root))
        print(f"machine: {os.cpu_count()} cores; load average {load_average()}")

        if args.photos:
            photos_bench(engine, root, args)
        if args.positions:
            positions_bench(engine, root, args.positions)
        engine.dispose()
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
