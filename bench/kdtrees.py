"""IKdt against DKdt, and cells on the cluster, measured the way the kd-tree paper does.

    .venv/bin/python bench/kdtrees.py --city /work/benchdata/city5k \\
        --data-dir /work/benchdata/dist --images 5000 --queries 100 -o bench-out/

Prepares (each step reuses what is done): renders the synthetic city unless it is there,
ingests it, builds dynamic cells and their indexes, and IKdt and DKdt partition sets for
every M of --leaves, on a LocalCluster of --workers one-thread worker processes. Then, on
that cluster, at equal budget B per query feature:

- Fig. 4: DKdt at the largest M, S_t swept: precision@1, search CPU, leaves per feature;
- Fig. 5: B swept, IKdt and DKdt at the largest M: precision@1 and CPU;
- Fig. 6: M swept: precision@1, CPU, throughput, bytes of features shipped per query;
- Fig. 8 (centre): DKdt throughput with 1, 2, 4 root processes;
- cells: the cells placement on the cluster (1 and --workers workers) against the local
  engine: identical answers, and throughput.

Prints one table per figure with the baseline arm in the same run and the ratios the issue
sets as targets, writes ``kdtrees.png`` and ``kdtrees.json`` into --output.
"""

import argparse
import json
import logging
import sys
import time
from dataclasses import asdict
from pathlib import Path

from distributed import LocalCluster
from kdtrees_arms import Row, run_arm
from kdtrees_plots import plot
from rich.console import Console
from rich.table import Table
from schemes_prepare import Steps, build_indexes, dynamic_sets, ingest_db, render, say

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.distributed import partitions as parts
from geolocate.distributed.build import build_partition_set
from geolocate.distributed.executor import open_executor
from geolocate.distributed.site import make_site
from geolocate.evaluate.truth import load_queries
from geolocate.progress import silent
from geolocate.query.searchers import DEFAULT_ST, SearchOptions
from geolocate.workspace import Workspace

out = Console(highlight=False, width=150)


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--city", type=Path, required=True, help="rendered here unless it is")
    p.add_argument("--data-dir", type=Path, required=True, help="catalogue and indexes")
    p.add_argument("--images", type=int, default=5000)
    p.add_argument("--render-queries", dest="queries_rendered", type=int, default=200)
    p.add_argument("--queries", type=int, default=100, help="queries per arm")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2, help="Dask worker processes")
    p.add_argument("--leaves", type=ints, default=[1, 2, 4, 8], help="M values")
    p.add_argument("--budget", type=int, default=256, help="B of figures 4, 6, 8")
    p.add_argument("--budgets", type=ints, default=[64, 128, 256, 512])
    p.add_argument("--st", type=floats, default=[0.0, 4.0, 8.0, DEFAULT_ST, 24.0, 48.0])
    p.add_argument("--roots", type=ints, default=[1, 2, 4])
    p.add_argument("-o", "--output", type=Path, default=Path("bench-out"))
    return p.parse_args()


def prepare(ws: Workspace, args: argparse.Namespace, address: str, steps: Steps) -> None:
    """The city in the catalogue: cells with indexes and the partition sets of every M."""
    world = args.city
    render_args = argparse.Namespace(
        images=args.images,
        queries=args.queries_rendered,
        seed=args.seed,
        workers=args.workers,
        density_contrast=None,
    )
    render(world, render_args, steps)
    ingest_db(ws, world, args.workers, steps)
    sets = dynamic_sets(ws, [max(50, args.images // 10)], args.workers, steps)
    reused = build_indexes(ws, list(sets.values()), args.workers)
    steps.done("cell indexes", reused=reused)
    site = make_site(ws.data_dir, ws.url)
    with open_executor(address, 1, site, need_database=True) as executor:
        for placement in ("ikdt", "dkdt"):
            for m in args.leaves:
                spec = parts.PartitionSpec(placement, m)
                report = build_partition_set(ws, site, spec, executor, silent)
                say(f"  {placement} M={m}: set {report.set_id}, {len(report.built)} built")
    steps.done("partition sets")


def table(title: str, rows: list[Row], base: Row | None = None) -> Table:
    t = Table(
        "arm", "prec@1", "80 m @1", "80 m @5", "CPU ms/q", "leaves/feat", "copies/q",
        "KB/q", "p50 s", "p95 s", "q/s", "q/s vs base", title=title,
    )  # fmt: skip
    for r in rows:
        ratio = f"{r.throughput_qps / base.throughput_qps:.2f}x" if base else ""
        t.add_row(
            r.arm, f"{r.precision_at_1:.3f}", f"{r.within80_at_1:.3f}", f"{r.within80_at_5:.3f}",
            f"{r.cpu_ms_per_query:.1f}", f"{r.leaves_per_feature:.2f}",
            f"{r.copies_per_query:.0f}", f"{r.kb_shipped_per_query:.1f}", f"{r.p50_s:.3f}",
            f"{r.p95_s:.3f}", f"{r.throughput_qps:.2f}", ratio,
        )  # fmt: skip
    return t


def main() -> None:
    args = parse()
    args.output.mkdir(parents=True, exist_ok=True)
    settings = Settings(data_dir=args.data_dir)
    ws = Workspace(open_catalogue(settings), args.data_dir, "city")
    steps = Steps()
    cluster = LocalCluster(
        n_workers=args.workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    )
    address = str(cluster.scheduler_address)
    try:
        prepare(ws, args, address, steps)
        cases, _ = load_queries(args.city / "manifest.csv")
        cases = cases[: args.queries]
        say(f"[q] {len(cases)} queries per arm on {args.workers} workers")
        results = measure(ws, args, address, cases, steps)
    finally:
        cluster.close()
    report(args, results, steps)


def measure(
    ws: Workspace, args: argparse.Namespace, address: str, cases: list, steps: Steps
) -> dict[str, list[Row]]:
    m = max(args.leaves)
    B = args.budget

    def arm(name: str, search: SearchOptions, roots: int = 1) -> Row:
        row = run_arm(name, ws.data_dir, ws.collection, search, cases, roots)
        say(f"  {name}: prec@1 {row.precision_at_1:.3f}, {row.throughput_qps:.2f} q/s")
        return row

    def part(placement: str, leaves: int, budget: int = B, st: float = DEFAULT_ST) -> SearchOptions:
        return SearchOptions(placement, address, leaves, budget, st)

    res: dict[str, list[Row]] = {}
    res["fig4"] = [arm(f"dkdt M={m} S_t={st:g}", part("dkdt", m, st=st)) for st in args.st]
    steps.done("fig. 4 (S_t)")
    res["fig5"] = [
        arm(f"{pl} M={m} B={b}", part(pl, m, b)) for b in args.budgets for pl in ("ikdt", "dkdt")
    ]
    steps.done("fig. 5 (B)")
    res["fig6"] = [arm(f"{pl} M={k}", part(pl, k)) for k in args.leaves for pl in ("ikdt", "dkdt")]
    steps.done("fig. 6 (M)")
    res["fig8"] = [arm(f"dkdt M={m} roots={r}", part("dkdt", m), r) for r in args.roots]
    steps.done("fig. 8 (roots)")
    one = LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0",
                       silence_logs=logging.ERROR)  # fmt: skip
    try:
        res["cells"] = [
            arm("cells, local engine", SearchOptions()),
            arm("cells, cluster of 1", SearchOptions(scheduler=str(one.scheduler_address))),
            arm(f"cells, cluster of {args.workers}", SearchOptions(scheduler=address)),
        ]
    finally:
        one.close()
    steps.done("cells placement")
    return res


def report(args: argparse.Namespace, res: dict[str, list[Row]], steps: Steps) -> None:
    out.print(table("Fig. 4: S_t (DKdt)", res["fig4"]))
    out.print(table("Fig. 5: budget B", res["fig5"]))
    out.print(table("Fig. 6: machines M", res["fig6"]))
    out.print(table("Fig. 8 centre: root replicas", res["fig8"], res["fig8"][0]))
    cells = res["cells"]
    out.print(table("Cells placement", cells, cells[0]))
    same = [
        sum(a == b for a, b in zip(r.answers, cells[0].answers, strict=True)) for r in cells[1:]
    ]
    n = len(cells[0].answers)
    out.print(f"cells on the cluster: identical top-5 answers {same[0]}/{n} and {same[1]}/{n}")
    m = max(args.leaves)
    by = {r.arm: r for r in res["fig6"]}
    ik, dk = by[f"ikdt M={m}"], by[f"dkdt M={m}"]
    out.print(
        f"targets at M={m}, B={args.budget}: DKdt/IKdt feature copies "
        f"{dk.copies_per_query / ik.copies_per_query:.3f} (<= 0.25), throughput "
        f"{dk.throughput_qps / ik.throughput_qps:.2f}x (>= 1.5), precision@1 "
        f"{dk.precision_at_1:.3f} vs {ik.precision_at_1:.3f} (DKdt no lower)"
    )
    out.print("step seconds: " + ", ".join(f"{k} {v}" for k, v in steps.seconds.items()))
    body = {k: [{**asdict(r), "answers": None} for r in v] for k, v in res.items()}
    body["conditions"] = {**{k: str(v) for k, v in vars(args).items()}, "steps": steps.seconds}
    (args.output / "kdtrees.json").write_text(json.dumps(body, indent=1))
    plot(res, args.output / "kdtrees.png", f"{args.images} images, {len(cells[0].answers)} "
         f"queries, {args.workers} workers, B={args.budget}")  # fmt: skip
    print(f"wrote {args.output / 'kdtrees.png'}", file=sys.stderr)


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    say(f"total {time.perf_counter() - t0:.0f} s")
