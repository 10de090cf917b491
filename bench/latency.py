"""Query latency per stage: today's query against the paper's order (before) in one run.

    .venv/bin/python bench/latency.py                     # the demo city: 2,000 images, 50 queries
    .venv/bin/python bench/latency.py --images 240 --queries 16 --seed 11   # the small demo city

All arms query the same catalogue, cells and indexes in one process, in turn per query
(so load drifts hit both alike), each index warm in the cache:

* **before**: the paper's order as the tool did it — every cell verifies its 20 best-voted
  images with F-RANSAC, then pooling; one thread.
* **all-cells**: every cell the prior selects is searched; candidates pooled across cells
  first, each image verified once with its best cell's correspondences, best-voted first
  with early stopping; kNN and RANSAC on threads.
* **after**: today's query: as all-cells, but where the prior leaves 8 cells or more the
  coarse index is searched first and only the cells holding its 10 best images are
  (:mod:`geolocate.index.coarse`).

It prints p50/p95 per stage for each arm, without a prior and with a simulated GPS prior
(a circle of ``--prior-m`` around a point drawn within it), the ratio, and whether the
answers agree: identical ranked top 5, and recall within 80 m @1/@5 of each arm. The city
is rendered and ingested once into ``--data-dir`` and reused (the stages reuse what is done).
"""

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.config import Settings
from geolocate.evaluate.metrics import metres
from geolocate.evaluate.runner import simulated_prior
from geolocate.evaluate.truth import load_queries
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.query.pipeline import Localizer, QueryOptions, QueryResult
from geolocate.workspace import Workspace

ORIGIN = (55.7047, 13.1910)


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def prepare(args: argparse.Namespace) -> tuple[Workspace, Path]:
    settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
    name = f"city-{args.images}-{args.queries}-s{args.seed}"
    world = settings.data_dir / "bench-latency" / name
    if not (world / "world.json").is_file():
        from geolocate.synth.city import CityParams, make_city

        say(f"rendering {world}")
        make_city(world, CityParams(args.images, args.queries, args.seed, ORIGIN), overwrite=True)
    ws = Workspace.open(settings, f"bench-latency-{name}")
    say("ingest, cells, indexes (reused when done)")
    summary = ingest(ws, [world / "manifest.csv"], IngestOptions(role="db", retry_failed=False))
    n_ready = summary.ingested + summary.present
    build_dynamic(ws, DynamicOptions(n_max=args.n_max or max(6, n_ready // 10)))
    build_indexes(ws, IndexOptions(workers=0))
    return ws, world


def top5(result: QueryResult) -> list[tuple[int, int]]:
    return [(r.image_id, r.inliers) for r in result.ranked[:5]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=2000)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--n-max", type=int, default=None)
    parser.add_argument("--prior-m", type=float, default=200.0)
    parser.add_argument("--data-dir", type=Path, default=None)
    parser.add_argument("--memory-budget-mb", type=int, default=6144)
    parser.add_argument(
        "--prepare-only",
        action="store_true",
        help="render, ingest and index the city, then stop (time it later on a quiet machine)",
    )
    args = parser.parse_args()

    ws, world = prepare(args)
    if args.prepare_only:
        say(f"prepared {world}")
        return
    cases, _ = load_queries(world / "manifest.csv")
    base = QueryOptions(memory_budget=args.memory_budget_mb << 20)
    every_cell = replace(base.match, preselect=0)
    arms = {
        "before": replace(base, verify="per-cell", threads=1, match=every_cell),
        "all-cells": replace(base, verify="pooled", threads=0, match=every_cell),
        "after": replace(base, verify="pooled", threads=0),
    }
    localizers = {name: Localizer(ws, options) for name, options in arms.items()}
    load = os.getloadavg()
    print(f"# query latency, {os.cpu_count()} cores, load {load[0]:.1f} at the start")
    print(f"city: {world.name}, collection {ws.collection}, {len(cases)} queries")
    for prior_m in (None, args.prior_m):
        label = "no prior" if prior_m is None else f"prior {prior_m:g} m"
        times: dict[str, dict[str, list[float]]] = {name: {} for name in arms}
        pairs = [("before", "after"), ("all-cells", "after"), ("before", "all-cells")]
        same = {f"{x} vs {y}": 0 for x, y in pairs}
        n = 0
        right: dict[str, list[tuple[bool, bool]]] = {name: [] for name in arms}
        for i, case in enumerate(cases):
            prior = None if prior_m is None else simulated_prior(case, prior_m, 0, i)
            results = {}
            for name, loc in localizers.items():
                try:
                    loc.localize(case.photo, prior)  # warm: the indexes it meets stay loaded
                except Exception:  # a query facing open country: nothing to match
                    break
                t = time.perf_counter()
                results[name] = loc.localize(case.photo, prior)
                wall = time.perf_counter() - t
                stages = times[name]
                for k, v in results[name].timings.items():
                    stages.setdefault(k, []).append(v)
                stages.setdefault("wall", []).append(wall)
            if len(results) < len(arms):
                continue
            n += 1
            for x, y in pairs:
                same[f"{x} vs {y}"] += top5(results[x]) == top5(results[y])
            for name, res in results.items():
                d = [metres(r.place.lat, r.place.lon, case.lat, case.lon) for r in res.ranked]
                right[name].append((any(x <= 80 for x in d[:1]), any(x <= 80 for x in d[:5])))
        print(f"\n## {label} ({n} queries with features)\n")
        names = list(arms)
        print(
            "| stage | " + " | ".join(f"{m} p50 | {m} p95" for m in names) + " | after/before p50 |"
        )
        print("|---|" + "---|---|" * len(names) + "---|")
        for stage in dict.fromkeys(k for m in names for k in times[m]):
            cols, p50 = [], {}
            for m in names:
                v = times[m].get(stage, [0.0])
                p50[m] = statistics.median(v)
                cols.append(f"{p50[m] * 1e3:.0f} ms | {np.percentile(v, 95) * 1e3:.0f} ms")
            ratio = f"{p50['after'] / p50['before']:.2f}" if p50["before"] > 0 else "-"
            print(f"| {stage} | " + " | ".join(cols) + f" | {ratio} |")
        for pair, count in same.items():
            print(f"\nidentical ranked top 5 (image and inliers), {pair}: {count}/{n}")
        for name in arms:
            at1 = sum(r[0] for r in right[name]) / max(n, 1)
            at5 = sum(r[1] for r in right[name]) / max(n, 1)
            print(f"{name}: within 80 m @1 {100 * at1:.1f}%, @5 {100 * at5:.1f}%")
    for loc in localizers.values():
        loc.close()


if __name__ == "__main__":
    main()
