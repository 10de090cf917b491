"""Calibration wall time: every cell (the baseline) against the coarse index first, one run.

    .venv/bin/python bench/calibrate.py --data-dir /work/benchdata/lat   # after bench/latency.py

Calibrates the latency bench's demo city (2,000 images; ``bench/latency.py`` renders and
indexes it) twice with the same sample and seed: each query searching every cell
(``preselect=0``), then as `geolocate calibrate` does, with the coarse index. Both models
are stored; the second, the newest, is the one queries use. Prints wall seconds, the
ratio, and what each fit found (answered share and precision on the held-out half, ECE).
"""

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

from geolocate.calibrate.stage import CalibrateOptions, calibrate
from geolocate.config import Settings
from geolocate.query.match import MatchParams
from geolocate.query.pipeline import QueryOptions
from geolocate.workspace import Workspace


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=None)
    parser.add_argument("--collection", default="bench-latency-city-2000-50-s1")
    parser.add_argument("--sample", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--memory-budget-mb", type=int, default=6144)
    args = parser.parse_args()
    settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
    ws = Workspace.open(settings, args.collection)
    base = CalibrateOptions(
        sample=args.sample,
        workers=args.workers,
        query=QueryOptions(memory_budget=args.memory_budget_mb << 20),
    )
    arms = {
        "every cell": replace(base, query=replace(base.query, match=MatchParams(preselect=0))),
        "coarse index": base,
    }
    print(f"# calibration of {args.collection}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f} at the start, --sample {args.sample}, "
          f"-j {args.workers}\n")  # fmt: skip
    print("| arm | queries | wall s | ratio | answered | precision | held-out ECE |")
    print("|---|---|---|---|---|---|---|")
    first = None
    for name, options in arms.items():
        t = time.perf_counter()
        s = calibrate(ws, options).summary
        wall = time.perf_counter() - t
        first = first or wall
        print(
            f"| {name} | {s['queries']} | {wall:.1f} | {wall / first:.2f} | "
            f"{100 * s['answered']:.1f}% | {100 * s['answered_precision']:.1f}% | "
            f"{s['held_out_ece']:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
