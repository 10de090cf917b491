"""Query benchmarks on a synthetic city, each against a baseline in the same run.

* latency p50/p95 per stage, without a prior and with a circle prior covering few cells;
* resident bytes per indexed feature of the largest cell's index, FLANN (4 trees; target
  <= 330 B) and faiss-ivfsq8 (target <= 150 B), each loaded in a fresh process;
* per-feature search throughput of the pipeline's matching against raw FLANN nn_index on
  the same index and features (overhead target <= 1.2x);
* peak memory of the process.

    .venv/bin/python bench/query.py [--images 1200] [--queries 30] [--n-max 400]
"""

import argparse
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import text
from typer.testing import CliRunner

from geolocate.catalogue import cellsets
from geolocate.cli import app
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.embedded import EmbeddedCluster
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index import build as index_build
from geolocate.index.folder import build
from geolocate.index.gather import gather
from geolocate.index.ivf import IvfParams
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.query.match import MatchParams, match_cell
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.query.prior import circle
from geolocate.workspace import Workspace


def resident(folder: Path, manifest_json: str) -> float:
    """Bytes per feature a fresh process holds with the index loaded (bench/resident.py)."""
    out = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("resident.py")), str(folder)],
        input=manifest_json,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.split()[-1])


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--images", type=int, default=1200)
    parser.add_argument("--queries", type=int, default=30)
    parser.add_argument("--n-max", type=int, default=400)
    parser.add_argument("--prior-m", type=float, default=150.0)
    args = parser.parse_args()

    root = Path(tempfile.mkdtemp(prefix="glq-", dir="/tmp"))
    root.chmod(0o755)
    cluster = EmbeddedCluster(root)
    runner = CliRunner()
    try:
        city = root / "city"
        r = runner.invoke(
            app,
            [
                "synth",
                "city",
                str(city),
                "--images",
                str(args.images),
                "--queries",
                str(args.queries),
                "--seed",
                "7",
            ],
        )
        assert r.exit_code == 0, r.output
        settings = Settings(data_dir=root)
        engine = open_catalogue(settings)
        t0 = time.perf_counter()
        ingest(
            Workspace(engine, root, "city"),
            [city / "manifest.csv"],
            IngestOptions(role="db"),
        )
        t_ingest = time.perf_counter() - t0
        base = ["--data-dir", str(root)]
        r = runner.invoke(app, [*base, "cells", "build", "-c", "city", "--n-max", str(args.n_max)])
        assert r.exit_code == 0, r.output
        t0 = time.perf_counter()
        r = runner.invoke(app, [*base, "index", "build", "-c", "city", "--workers", "2"])
        assert r.exit_code == 0, r.output
        t_index = time.perf_counter() - t0
        with engine.connect() as conn:
            n_cells, n_feat, n_img = conn.execute(
                text("SELECT count(*), sum(n_features), max(n_images) FROM cell_stats")
            ).one()
        print(
            f"city: {args.images} db images, {n_cells} cells (max {n_img} images/cell), "
            f"{n_feat} features in cells; ingest {t_ingest:.0f} s, index build {t_index:.0f} s"
        )

        # Resident bytes per feature of the largest cell's index, each backend loaded alone
        # in a fresh process (bench/resident.py): an RSS delta in this process would hide
        # allocations in memory freed by the ingest and build above.
        with engine.connect() as conn:
            big = conn.execute(
                text("SELECT cell_id FROM cell_indexes ORDER BY n_features DESC LIMIT 1")
            ).scalar_one()
            row = index_build.index_rows(conn, [big])[big]
            desc, rows = gather(conn, root, cellsets.members(conn, big))
        flann_b = resident(root / row.path, row.manifest.to_json())
        folder, manifest = build(root / "bench-ivf", "cell", desc, rows, IvfParams())
        ivf_b = resident(folder, manifest.to_json())
        print(f"resident bytes per feature of the largest cell ({len(desc)} features):")
        print(f"  flann, 4 trees    {flann_b:6.0f}  (target <= 330: FLANN's trees alone take 256)")
        print(f"  faiss-ivfsq8      {ivf_b:6.0f}  (target <= 150)  ratio {ivf_b / flann_b:.2f}")
        index = index_build.load(engine, root, big)

        # Pipeline matching vs raw nn_index on the same index and query features.
        photos = sorted((city / "query").glob("*.jpg"))
        feats = [f for f in (extract(load_gray(p).gray) for p in photos) if len(f)]
        params = MatchParams()
        raw_s, ours_s = [], []
        for f in feats:
            t0 = time.perf_counter()
            index.search(f["desc"], params.k, params.checks)
            raw_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            match_cell(index, f, params)
            ours_s.append(time.perf_counter() - t0)
        n = sum(len(f) for f in feats)
        print(
            f"per-feature search: raw nn_index {sum(raw_s) / n * 1e6:.1f} us, "
            f"match_cell {sum(ours_s) / n * 1e6:.1f} us, overhead "
            f"{sum(ours_s) / sum(raw_s):.2f}x (target <= 1.2; match_cell adds filters, votes "
            "and RANSAC)"
        )
        index.close()

        localizer = Localizer(Workspace(engine, root, "city"), QueryOptions())
        truth = {}
        import csv

        with open(city / "manifest.csv") as handle:
            for row in csv.DictReader(handle):
                truth[row["path"]] = row
        for label, with_prior in (("no prior", False), (f"prior {args.prior_m:g} m", True)):
            stages: dict[str, list[float]] = {}
            cells_used = []
            for p in photos:
                if len(extract(load_gray(p).gray)) == 0:
                    continue  # a query facing open country: nothing to match
                row = truth[f"query/{p.name}"]
                prior = circle(f"{row['lat']},{row['lon']},{args.prior_m}") if with_prior else None
                localizer.localize(p, prior)  # warm: indexes loaded once
                res = localizer.localize(p, prior)
                cells_used.append(len(res.cells))
                for k, v in res.timings.items():
                    stages.setdefault(k, []).append(v)
            print(
                f"latency, {label} (cells searched: median {statistics.median(cells_used):.0f}, "
                f"max {max(cells_used)}):"
            )
            for k, v in stages.items():
                print(f"  {k:18} p50 {pct(v, 50):8.1f} ms   p95 {pct(v, 95):8.1f} ms")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"peak memory of this process: {peak:.0f} MiB")
        engine.dispose()
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
