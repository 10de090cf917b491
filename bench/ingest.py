"""Ingest benchmarks, each against a baseline in the same run.

1. Photos: `ingest` throughput (images/s) against raw OpenCV (imread + resize + SIFT) on the
   same files with the same number of processes. Target ratio >= 0.9.
2. Positions only: manifest rows/s into the catalogue. Target >= 100k/s.
3. Bytes on disk per stored feature, keypoints included. Target <= 150.

    .venv/bin/python bench/ingest.py [--photos 96] [--positions 1000000] [--workers 2]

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
import numpy as np
from sqlalchemy import text

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.embedded import EmbeddedCluster
from geolocate.ingest.pipeline import IngestOptions, ingest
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


def make_manifest(path: Path, count: int, seed: int = 1) -> None:
    """Urban/rural mixture around Lund: 70% in three dense cores, 30% spread wide."""
    rng = np.random.default_rng(seed)
    urban = int(count * 0.7)
    cores = rng.choice(3, urban)
    centres = np.array([[55.70, 13.19], [55.60, 13.00], [55.88, 12.70]])
    lat = np.concatenate(
        [centres[cores, 0] + rng.normal(0, 0.01, urban), rng.uniform(55.4, 56.1, count - urban)]
    )
    lon = np.concatenate(
        [centres[cores, 1] + rng.normal(0, 0.02, urban), rng.uniform(12.5, 14.2, count - urban)]
    )
    with open(path, "w") as handle:
        handle.write("path,lat,lon,heading\n")
        for start in range(0, count, 200_000):
            stop = min(count, start + 200_000)
            rows = [
                f"img/{i:08d}.jpg,{lat[i]:.7f},{lon[i]:.7f},{(i % 12) * 30}\n"
                for i in range(start, stop)
            ]
            handle.writelines(rows)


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

        manifest = root / "positions.csv"
        make_manifest(manifest, args.positions)
        t0 = time.perf_counter()
        summary = ingest(
            Workspace(engine, root, "positions"),
            [manifest],
            IngestOptions(positions_only=True),
        )
        elapsed = time.perf_counter() - t0
        assert summary.ingested == args.positions, summary.as_dict()
        t0 = time.perf_counter()
        again = ingest(
            Workspace(engine, root, "positions"),
            [manifest],
            IngestOptions(positions_only=True),
        )
        repeat = time.perf_counter() - t0
        assert again.present == args.positions
        print(f"positions only: {args.positions} rows")
        print(
            f"  first load                     {args.positions / elapsed:9.0f} rows/s "
            f"({elapsed:.1f} s; target >= 100000)"
        )
        print(f"  re-run (all present)           {args.positions / repeat:9.0f} rows/s")
        engine.dispose()
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
