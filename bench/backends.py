"""Index backends side by side: FLANN (4 kd-trees, the default) and faiss IVF-SQ8.

On the demo city (a rendered synthetic city, the demo's size by default) and on the real
Lund photos, with the same cells, the same queries and one process:

* localization: recall within 80 m @1/@5/@10 and precision@1, no prior and a 200 m
  simulated GPS prior (the demo's two runs), and queries/s of the whole query;
* the largest cell's index: resident bytes per feature (a fresh process loads it: its RSS
  grows by what FLANN's trees, faiss's lists and the mapped descriptors really take),
  nearest-neighbour recall@1 of the query photos' features against brute force, and
  features searched per second;
* FLANN at 1-4 trees on the same cell (what fewer trees would cost in recall).

    .venv/bin/python bench/backends.py [--city DIR] [--images 2000 --queries 50]
"""

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import Connection, Engine, text
from typer.testing import CliRunner

from geolocate.catalogue import cellsets
from geolocate.cli import app
from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.embedded import EmbeddedCluster
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.flann import IndexParams
from geolocate.index.folder import LoadedIndex, build
from geolocate.index.gather import gather
from geolocate.index.ivf import IvfParams
from geolocate.query.match import MatchParams

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / "shared" / "data"
runner = CliRunner()


def cli(root: Path, *args: str, ok: tuple[int, ...] = (0,)) -> str:
    result = runner.invoke(app, ["--data-dir", str(root), *args])
    assert result.exit_code in ok, result.output
    return result.stdout


def evaluate(root: Path, collection: str, queries: Path, prior: str | None) -> dict[str, object]:
    args = ["evaluate", "-c", collection, "--queries", str(queries), "--json"]
    args += ["--k", "1,5,10", "--seed", "1", "--workers", "1"]
    if prior:
        args += ["--prior", prior]
    return dict(json.loads(cli(root, *args)))


def resident(folder: Path, manifest_json: str) -> float:
    """Bytes per feature a fresh process holds after loading the index and searching it."""
    out = subprocess.run(
        [sys.executable, str(HERE / "resident.py"), str(folder)],
        input=manifest_json,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.split()[-1])


def exact_nn(desc: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Squared distance of each query to its true nearest neighbour (brute force, BLAS)."""
    d = desc.astype(np.float32)
    norms = (d * d).sum(1)
    out = np.empty(len(queries), np.float32)
    for s in range(0, len(queries), 256):
        q = queries[s : s + 256].astype(np.float32)
        out[s : s + 256] = (norms[None, :] - 2 * q @ d.T).min(1) + (q * q).sum(1)
    return np.maximum(out, 0)


def largest_cell(conn: Connection, root: Path, collection: str) -> tuple[np.ndarray, np.ndarray]:
    """The descriptors and rows of the collection's largest cell, as its index holds them."""
    cell = conn.execute(
        text(
            "SELECT cell_id FROM cell_stats WHERE collection = :c ORDER BY n_features DESC LIMIT 1"
        ),
        {"c": collection},
    ).scalar_one()
    return gather(conn, root, cellsets.members(conn, cell))


def cell_table(
    engine: Engine, root: Path, collection: str, query_photos: list[Path]
) -> list[tuple[str, ...]]:
    """Memory, NN recall@1 and features/s of each backend on the collection's largest cell."""
    with engine.connect() as conn:
        desc, rows = largest_cell(conn, root, collection)
    feats = np.concatenate([extract(load_gray(p).gray)["desc"] for p in query_photos])
    truth = exact_nn(desc, feats)
    out = []
    variants = [(f"flann {t} trees", IndexParams(trees=t)) for t in (1, 2, 3, 4)]
    variants.append(("faiss-ivfsq8", IvfParams()))
    scratch = root / "bench-indexes"
    for label, params in variants:
        folder, manifest = build(scratch, "cell", desc, rows, params)
        index = LoadedIndex(folder, manifest)
        t0 = time.perf_counter()
        _, dist = index.search(feats, MatchParams.k, MatchParams.checks)
        per_s = len(feats) / (time.perf_counter() - t0)
        index.close()
        recall = float(np.mean(dist[:, 0] <= truth + 0.5))
        out.append(
            (label, f"{resident(folder, manifest.to_json()):.0f}", f"{recall:.3f}", f"{per_s:.0f}")
        )
        shutil.rmtree(folder)
    print(f"  largest cell: {len(desc)} features; {len(feats)} query features")
    return out


def localization(root: Path, collection: str, queries: Path, prior: str) -> dict[str, list[str]]:
    table: dict[str, list[str]] = {}
    for backend in ("flann", "faiss-ivfsq8"):
        t0 = time.perf_counter()
        cli(root, "index", "build", "-c", collection, "--backend", backend, "--workers", "2")
        built = time.perf_counter() - t0
        for label, p in (("no prior", None), (f"prior {prior.split(':')[1]} m", prior)):
            s = evaluate(root, collection, queries, p)
            recall, precision = s["recall"], s.get("precision") or {}
            assert isinstance(recall, dict) and isinstance(precision, dict)
            table.setdefault(f"{label}: within 80 m @1 / @5 / @10", []).append(
                " / ".join(f"{recall[k]:.3f}" for k in ("1", "5", "10"))
            )
            if precision:
                table.setdefault(f"{label}: precision@1", []).append(f"{precision['1']:.3f}")
            table.setdefault(f"{label}: queries/s", []).append(f"{s['throughput_qps']:.2f}")
        table.setdefault("index build, all cells (s)", []).append(f"{built:.0f}")
    return table


def print_table(title: str, header: tuple[str, ...], rows: list[tuple[str, ...]]) -> None:
    print(title)
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, *rows]:
        print("  " + "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--city", type=Path, help="a rendered `geolocate synth city` folder")
    parser.add_argument("--images", type=int, default=2000)
    parser.add_argument("--queries", type=int, default=50)
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}")
    root = Path(tempfile.mkdtemp(prefix="glx-", dir="/tmp"))
    root.chmod(0o755)
    cluster = EmbeddedCluster(root)
    try:
        engine = open_catalogue(Settings(data_dir=root))
        city = args.city
        if city is None:
            city = root / "city"
            cli(root, "synth", "city", str(city), "--images", str(args.images), "--queries",
                str(args.queries), "--seed", "1")  # fmt: skip
        with open(city / "manifest.csv", newline="") as handle:
            n_db = sum(1 for r in csv.DictReader(handle) if r["role"] == "db")
        sets = [("city", city / "manifest.csv", max(6, n_db // 10), city / "manifest.csv")]
        if (SHARED / "lund" / "manifest.csv").is_file():
            sets.append(("lund", SHARED / "lund" / "manifest.csv", 6, SHARED / "lund"))
        for name, manifest, n_max, queries in sets:
            # Exit 3: some photos face open country and have no features (skipped, reported).
            cli(root, "ingest", str(manifest), "-c", name, "--role", "db", "-q", ok=(0, 3))
            cli(root, "cells", "build", "-c", name, "--n-max", str(n_max))
            loc = localization(root, name, queries, "truth:200")
            print_table(
                f"{name}: localization ({n_db if name == 'city' else 15} db images, n_max {n_max})",
                ("measure", "flann (4 trees)", "faiss-ivfsq8"),
                [(k, *v) for k, v in loc.items()],
            )
            with open(manifest, newline="") as handle:
                photos = sorted(
                    manifest.parent / r["path"]
                    for r in csv.DictReader(handle)
                    if r["role"] == "query"
                )
            print_table(
                f"{name}: the largest cell's index",
                ("backend", "resident B/feature", "NN recall@1", "features/s"),
                cell_table(engine, root, name, photos),
            )
        engine.dispose()
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
