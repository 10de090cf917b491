"""FLANN trees against search budget: what fewer trees save in memory and cost in recall.

    .venv/bin/python bench/flann_trees.py                         # real SIFT: the Lund photos
    .venv/bin/python bench/flann_trees.py --manifest ../shared/data/brighton/manifest.csv
    .venv/bin/python bench/flann_trees.py --data-dir D --collection C --manifest CITY/manifest.csv

Builds FLANN forests of 1-4 randomized kd-trees over the SIFT of a manifest's `db` photos (real
pixels, the collection defaults of `geolocate.features.sift`), searches the query photos'
features at several `--checks`, and prints per forest: resident bytes per feature (a fresh
process, `bench/resident.py`), nearest-neighbour recall@1 of its `query` photos' features
against brute force, and query features searched per second (one thread). The baseline is
the former default, 4 trees at 128 checks (now 2 at 192), in the same run; the ratio
columns are against it.

FLANN's randomized trees split down to single points: two 32-byte nodes per feature and
tree, whatever the data. The trees are the memory; the budget (`checks`, leaves visited
over all trees together) is the time. This table says which pair holds the default's
recall for less memory, and at what speed. With ``--collection``, the database is that
collection's largest cell (the features its index holds), the queries still the manifest's.
"""

import argparse
import csv
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from backends import (  # bench/ is the script's folder
    SHARED,
    exact_nn,
    largest_cell,
    print_table,
    resident,
)

from geolocate.config import Settings
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.flann import IndexParams
from geolocate.index.folder import LoadedIndex, build
from geolocate.index.rows import ROW_DTYPE
from geolocate.workspace import Workspace

REPEATS = 3


def features(manifest: Path, role: str) -> np.ndarray:
    with open(manifest, newline="") as handle:
        photos = sorted(
            manifest.parent / r["path"] for r in csv.DictReader(handle) if r["role"] == role
        )
    if not photos:
        raise SystemExit(f"{manifest}: no photo has the role {role!r}")
    return np.concatenate([extract(load_gray(p).gray)["desc"] for p in photos])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", type=Path, default=SHARED / "lund" / "manifest.csv")
    parser.add_argument("--data-dir", type=Path, help="with --collection: a geolocate data folder")
    parser.add_argument("--collection", help="its largest cell is the database")
    parser.add_argument("--trees", default="1,2,3,4")
    parser.add_argument("--checks", default="64,128,192,256,384")
    args = parser.parse_args()
    trees = [int(t) for t in args.trees.split(",")]
    budgets = [int(c) for c in args.checks.split(",")]
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}")
    if args.collection:
        settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
        ws = Workspace.open(settings, args.collection)
        with ws.engine.connect() as conn:
            desc, _ = largest_cell(conn, ws.data_dir, args.collection)
        ws.engine.dispose()
    else:
        desc = features(args.manifest, "db")
    queries = features(args.manifest, "query")
    truth = exact_nn(desc, queries)
    rows = np.zeros(len(desc), ROW_DTYPE)
    source = f"collection {args.collection}'s largest cell" if args.collection else args.manifest
    print(f"database: {len(desc)} features ({source}); {len(queries)} query features")
    scratch = Path(tempfile.mkdtemp(prefix="glt-trees-"))
    table: list[tuple[float, float, float, int, int]] = []  # bytes, recall, per_s, trees, checks
    try:
        for t in trees:
            folder, manifest = build(scratch, f"t{t}", desc, rows, IndexParams(trees=t))
            bytes_per = resident(folder, manifest.to_json())
            index = LoadedIndex(folder, manifest)
            for checks in budgets:
                best = float("inf")
                for _ in range(REPEATS):  # the fastest of a few: what load left alone
                    t0 = time.perf_counter()
                    _, dist = index.search(queries, 4, checks)
                    best = min(best, time.perf_counter() - t0)
                per_s = len(queries) / best
                recall = float(np.mean(dist[:, 0] <= truth + 0.5))
                table.append((bytes_per, recall, per_s, t, checks))
            index.close()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    base = next((r for r in table if r[3] == 4 and r[4] == 128), table[0])
    print_table(
        f"FLANN forests on real SIFT; baseline {base[3]} trees at {base[4]} checks",
        (
            "trees",
            "checks",
            "B/feature",
            "x base",
            "NN recall@1",
            "Δ points",
            "features/s",
            "x base",
        ),
        [
            (
                str(t),
                str(c),
                f"{b:.0f}",
                f"{b / base[0]:.2f}",
                f"{r:.3f}",
                f"{100 * (r - base[1]):+.1f}",
                f"{s:.0f}",
                f"{s / base[2]:.2f}",
            )
            for b, r, s, t, c in table
        ],
    )


if __name__ == "__main__":
    main()
