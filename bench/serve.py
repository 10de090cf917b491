"""Queries per second and latency of `geolocate serve` beside in-process queries, one run.

    .venv/bin/python bench/serve.py --lund                       # the 14 Lund queries
    .venv/bin/python bench/serve.py --images 240 --queries 16    # a small demo city
    .venv/bin/python bench/serve.py --requests 80 --concurrency 8   # the demo city, 2,000 images

Over the same photos, without a prior and with a simulated GPS prior (a circle of
``--prior-m`` around a point drawn within it, as bench/latency.py), in this order:

* **in-process** and **R=1 C=1**: one warm Localizer in this process (what `query
  --batch` does) and a real server with one root (``--warm``), photo by photo in turn,
  one request at a time: the HTTP path's own cost is the median of the paired
  differences.
* **R=1 C=C**, **R=2 C=C**: ``--requests`` requests at concurrency ``--concurrency``
  against one root and two roots behind one socket: queries/s and the ratio.
* **overload**: one root with ``--max-queue 2`` at concurrency C: beyond the queue the
  server answers 503 at once; timeouts (past the client's 120 s) and crashes are counted.

Everything runs on loopback, bounded by the request counts, and the servers are stopped
(SIGTERM) before the next starts; their request lines go to bench-serve.log in the data
folder. Resident memory per root is read from /proc after its
run. The city or Lund world is prepared once into ``--data-dir`` and reused.
"""

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import psutil

from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.config import Settings
from geolocate.errors import RejectedItem
from geolocate.evaluate.runner import simulated_prior
from geolocate.evaluate.truth import QueryCase, load_queries
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace

GEOLOCATE = str(Path(sys.executable).parent / "geolocate")
LUND = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lund"


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def prepare(args: argparse.Namespace, settings: Settings) -> tuple[Workspace, Path]:
    """The world's collection, ingested, split and indexed (reused when done)."""
    if args.lund:
        ws, manifest = Workspace.open(settings, "bench-serve-lund"), LUND / "manifest.csv"
        n_max = 6
    else:
        sys.path.insert(0, str(Path(__file__).parent))
        from latency import prepare as prepare_city  # the same city bench/latency.py makes

        ws, world = prepare_city(args)
        return ws, world / "manifest.csv"
    say("ingest, cells, indexes (reused when done)")
    ingest(ws, [manifest], IngestOptions(role="db", retry_failed=False))
    build_dynamic(ws, DynamicOptions(n_max=n_max))
    build_indexes(ws, IndexOptions(workers=0))
    return ws, manifest


def usable(ws: Workspace, cases: list[QueryCase]) -> list[QueryCase]:
    """The queries with features (a city's query facing open country has none)."""
    kept = []
    with Localizer(ws, QueryOptions()) as localizer:
        for case in cases:
            try:
                localizer.localize(case.photo)
            except RejectedItem as exc:
                say(f"left out: {exc}")
                continue
            kept.append(case)
    return kept


def prior_text(case: QueryCase, prior_m: float | None, i: int) -> str | None:
    if prior_m is None:
        return None
    prior = simulated_prior(case, prior_m, 0, i)
    lon, lat = json.loads(prior.geojson)["coordinates"]
    return f"{lat},{lon},{prior_m:g}"


def paired(
    ws: Workspace, url: str, cases: list[QueryCase], prior_m: float | None
) -> tuple[dict[str, float], dict[str, float]]:
    """Each photo in-process and over HTTP (one request at a time), in turn, the first of
    the two alternating: load that drifts during the run (a shared machine) hits both
    alike."""
    from geolocate.query import prior as priors

    inside, http = [], []
    with Localizer(ws, QueryOptions()) as localizer, httpx.Client(timeout=120) as client:
        for i, case in enumerate(cases):  # warm: the indexes it meets stay loaded
            text = prior_text(case, prior_m, i)
            localizer.localize(case.photo, priors.from_text(text) if text else None)
        for i, case in enumerate(cases):
            text = prior_text(case, prior_m, i)

            def here(case: QueryCase = case, text: str | None = text) -> None:
                localizer.localize(case.photo, priors.from_text(text) if text else None)

            def there(case: QueryCase = case, text: str | None = text) -> None:
                got = client.post(f"{url}/v1/collections/{ws.collection}/localize",
                                  files={"photo": (case.photo.name, case.photo.read_bytes())},
                                  data={} if text is None else {"prior": text})  # fmt: skip
                assert got.status_code == 200, got.text

            # Which goes first alternates, so neither gains from following the other.
            for fn, into in [(here, inside), (there, http)][:: 1 if i % 2 == 0 else -1]:
                t = time.perf_counter()
                fn()
                into.append(time.perf_counter() - t)
    diff = statistics.median(h - i for h, i in zip(http, inside, strict=True)) * 1e3
    n = len(cases)
    return summary(inside, sum(inside), n, 0), summary(http, sum(http), n, 0, paired_ms=diff)


def summary(
    times: list[float], wall: float, n: int, errors: int, **more: float
) -> dict[str, float]:
    return {
        "n": n,
        "errors": errors,
        "p50_ms": statistics.median(times) * 1e3 if times else float("nan"),
        "p95_ms": float(np.percentile(times, 95)) * 1e3 if times else float("nan"),
        "qps": (n - errors) / wall if wall > 0 else float("nan"),
        **more,
    }


class Server:
    def __init__(self, settings: Settings, collection: str, roots: int, *extra: str) -> None:
        argv = [GEOLOCATE, "--data-dir", str(settings.data_dir), "serve", "-c", collection,
                "--port", "0", "-j", str(roots), "--warm", "--timeout", "120", *extra]  # fmt: skip
        log = settings.data_dir / "bench-serve.log"  # the servers' request lines
        with log.open("a") as handle:
            self.process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=handle, text=True)
        assert self.process.stdout is not None
        self.url = self.process.stdout.readline().strip()
        if not self.url.startswith("http://127.0.0.1:"):
            raise SystemExit(f"the server did not start ({self.process.wait()})")
        while httpx.get(f"{self.url}/readyz", timeout=10).status_code != 200:
            time.sleep(0.1)

    def rss_mb(self) -> list[float]:
        """Resident MB of each root (the process itself with one root, else its roots)."""
        me = psutil.Process(self.process.pid)
        roots = [c for c in me.children() if "spawn_main" in " ".join(c.cmdline())] or [me]
        return [p.memory_info().rss / 2**20 for p in roots]

    def stop(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(120)


def load(url: str, collection: str, cases: list[QueryCase], prior_m: float | None,
         n: int, concurrency: int) -> dict[str, float]:  # fmt: skip
    """``n`` requests (the photos in turn) at ``concurrency``; per-request latency."""
    photos = {c.photo: c.photo.read_bytes() for c in cases}
    statuses: list[int] = []

    def one(i: int) -> float:
        case = cases[i % len(cases)]
        form = {} if prior_m is None else {"prior": prior_text(case, prior_m, i % len(cases))}
        t = time.perf_counter()
        try:
            got = httpx.post(f"{url}/v1/collections/{collection}/localize",
                             files={"photo": (case.photo.name, photos[case.photo])},
                             data=form, timeout=120)  # fmt: skip
            statuses.append(got.status_code)
        except httpx.TimeoutException:
            statuses.append(-1)
        return time.perf_counter() - t

    t = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        times = list(pool.map(one, range(n)))
    wall = time.perf_counter() - t
    ok = [d for d, s in zip(times, statuses, strict=True) if s == 200]
    return summary(ok, wall, n, sum(s != 200 for s in statuses),
                   refused=sum(s == 503 for s in statuses),
                   timeouts=sum(s == -1 for s in statuses))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lund", action="store_true", help="the Lund photos, not a city")
    parser.add_argument("--images", type=int, default=2000)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--n-max", type=int, default=None)
    parser.add_argument("--prior-m", type=float, default=200.0)
    parser.add_argument("--requests", type=int, default=40, help="requests per server run")
    parser.add_argument("--concurrency", type=int, default=8)
    parser.add_argument("--data-dir", type=Path, default=None)
    args = parser.parse_args()

    settings = Settings(data_dir=args.data_dir) if args.data_dir else Settings()
    ws, manifest = prepare(args, settings)
    cases = usable(ws, load_queries(manifest)[0])
    c, n = args.concurrency, args.requests
    rows: list[tuple[str, str, dict[str, float]]] = []
    memory: dict[str, list[float]] = {}
    for prior_m in (None, args.prior_m):
        label = "none" if prior_m is None else f"{prior_m:g} m"
        for roots in (1, 2):
            server = Server(settings, ws.collection, roots)
            try:
                if roots == 1:
                    say(f"prior {label}: in-process and R=1 C=1, photo by photo")
                    inside, http = paired(ws, server.url, cases, prior_m)
                    rows += [("in-process", label, inside), ("R=1 C=1", label, http)]
                say(f"prior {label}: R={roots} C={c}")
                rows.append((f"R={roots} C={c}", label,
                             load(server.url, ws.collection, cases, prior_m, n, c)))  # fmt: skip
                memory[f"R={roots}"] = server.rss_mb()
            finally:
                server.stop()
    say("overload: R=1 --max-queue 2")
    server = Server(settings, ws.collection, 1, "--max-queue", "2")
    try:
        over = load(server.url, ws.collection, cases, None, n, c)
        alive = server.process.poll() is None
    finally:
        code = server.stop()
    rows.append((f"R=1 C={c} max-queue 2", "none", over))

    cpu = os.cpu_count()
    print(f"# geolocate serve, {cpu} cores, load {os.getloadavg()[0]:.1f} at the end")
    print(f"world: {ws.collection}, {len(cases)} query photos, {n} requests per server run\n")
    print("| arm | prior | requests | errors | p50 ms | p95 ms | q/s | q/s vs R=1 | "
          "HTTP over in-process, paired p50 |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for arm, prior, r in rows:
        one = next((x for a, p, x in rows if p == prior and a == f"R=1 C={c}"), None)
        vs = f"{r['qps'] / one['qps']:.2f}" if one and arm.startswith("R=2") else ""
        over_ms = f"{r['paired_ms']:+.0f} ms" if "paired_ms" in r else ""
        print(f"| {arm} | {prior} | {r['n']:.0f} | {r['errors']:.0f} | {r['p50_ms']:.0f} | "
              f"{r['p95_ms']:.0f} | {r['qps']:.2f} | {vs} | {over_ms} |")  # fmt: skip
    print(f"\noverload: {over['refused']:.0f} of {n} refused with 503, {over['timeouts']:.0f} "
          f"timeouts, server alive {alive}, exit status {code}")  # fmt: skip
    for arm, mb in memory.items():
        print(f"resident memory per root, {arm}: " + ", ".join(f"{m:.0f} MB" for m in mb))


if __name__ == "__main__":
    main()
