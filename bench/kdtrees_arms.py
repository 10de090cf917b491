"""The arms of bench/kdtrees.py: one batch of queries through one searcher, measured.

A batch runs in the calling process (one root) or in R root processes at once, each with its
own Localizer and its own connection to the scheduler (the paper's root replicas, Fig. 8).
What a batch measures is what the kd-tree paper plots: precision@1 (top-1 is a true match),
recall within 80 m at 1 and 5, summed search CPU over the workers, indexes visited per
feature, feature copies and descriptor bytes sent per query, latency and throughput.
"""

import multiprocessing
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.errors import RejectedItem
from geolocate.evaluate.metrics import metres
from geolocate.evaluate.truth import QueryCase
from geolocate.query.match import MatchParams
from geolocate.query.pipeline import Localizer, QueryOptions, QueryResult
from geolocate.query.searchers import SearchOptions
from geolocate.workspace import Workspace


@dataclass(frozen=True)
class Row:
    arm: str
    precision_at_1: float
    within80_at_1: float
    within80_at_5: float
    cpu_ms_per_query: float  # search CPU summed over where it ran
    leaves_per_feature: float
    copies_per_query: float
    kb_shipped_per_query: float
    p50_s: float
    p95_s: float
    throughput_qps: float
    answers: tuple[Any, ...]  # ranked (image id, inliers) per query: to compare arms


def _answer(result: QueryResult) -> tuple[tuple[int, int], ...]:
    return tuple((r.image_id, r.inliers) for r in result.ranked[:5])


MISS: dict[str, Any] = {
    "match1": False,
    "within": [],
    "cpu": 0.0,
    "leaves": 0.0,
    "copies": 0,
    "bytes": 0,
    "answer": (),
}


def _one_root(
    data_dir: Path,
    collection: str,
    search: SearchOptions,
    cases: list[QueryCase],
    barrier: Any = None,
) -> tuple[list[dict[str, Any]], float, float]:
    """The queries of one root, and the wall-clock span of its query loop (opened first,
    then, with ``barrier``, started together with the other roots)."""
    settings = Settings(data_dir=data_dir)
    ws = Workspace(open_catalogue(settings), data_dir, collection)
    out = []
    # cells: every cell, as the kd-tree paper's baseline (no coarse index first)
    every_cell = MatchParams(preselect=0)
    with Localizer(ws, QueryOptions(search=search, threads=1, match=every_cell)) as localizer:
        if barrier is not None:
            barrier.wait()
        began = time.time()
        for case in cases:
            t = time.perf_counter()
            try:
                res = localizer.localize(case.photo)
            except RejectedItem:  # e.g. a photo of sky: no feature, a miss in every arm
                out.append({**MISS, "seconds": time.perf_counter() - t, "has_matches": True})
                continue
            seconds = time.perf_counter() - t
            top = res.ranked[:5]
            out.append(
                {
                    "seconds": seconds,
                    "match1": bool(top and case.matches and top[0].place.path in case.matches),
                    "has_matches": bool(case.matches),
                    "within": [
                        metres(r.place.lat, r.place.lon, case.lat, case.lon) <= 80 for r in top
                    ],
                    "cpu": res.traffic.cpu_s,
                    "leaves": res.traffic.mean_leaves,
                    "copies": res.traffic.feature_copies,
                    "bytes": res.traffic.bytes_shipped,
                    "answer": _answer(res),
                    "searched": True,
                }
            )
        ended = time.time()
    ws.engine.dispose()
    return out, began, ended


def _root_process(args: tuple[Any, ...], barrier: Any, queue: Any, i: int) -> None:
    queue.put((i, _one_root(*args, barrier=barrier)))


def _roots(
    data_dir: Path, collection: str, search: SearchOptions, cases: list[QueryCase], roots: int
) -> tuple[list[dict[str, Any]], float]:
    """``roots`` processes, each with its share of the cases, started together once each has
    opened its Localizer (and its connection to the scheduler)."""
    ctx = multiprocessing.get_context("forkserver")
    barrier, queue = ctx.Barrier(roots), ctx.Queue()
    shares = [cases[i::roots] for i in range(roots)]
    procs = [
        ctx.Process(
            target=_root_process, args=((data_dir, collection, search, s), barrier, queue, i)
        )
        for i, s in enumerate(shares)
    ]
    for p in procs:
        p.start()
    got = dict(queue.get() for _ in procs)
    for p in procs:
        p.join()
    per: list[dict[str, Any]] = [{}] * len(cases)
    for i, (part, _, _) in got.items():
        for j, item in enumerate(part):  # share i holds cases i, i + roots, ...
            per[i + j * roots] = item
    span = max(e for _, _, e in got.values()) - min(b for _, b, _ in got.values())
    return per, span


def run_arm(
    arm: str,
    data_dir: Path,
    collection: str,
    search: SearchOptions,
    cases: list[QueryCase],
    roots: int = 1,
    warm: int = 3,
) -> Row:
    """Run ``cases`` through ``roots`` root processes; the first ``warm`` queries once
    before, unmeasured, so that the workers hold the indexes (resident, as in service)."""
    if warm:
        _one_root(data_dir, collection, search, cases[:warm])
    if roots == 1:
        per, began, ended = _one_root(data_dir, collection, search, cases)
        wall = ended - began
    else:
        per, wall = _roots(data_dir, collection, search, cases, roots)
    n = len(per)
    with_matches = [q for q in per if q["has_matches"]]
    secs = sorted(q["seconds"] for q in per)
    searched = [q for q in per if q.get("searched")] or [MISS]
    return Row(
        arm=arm,
        precision_at_1=sum(q["match1"] for q in with_matches) / max(1, len(with_matches)),
        within80_at_1=sum(bool(q["within"][:1] and q["within"][0]) for q in per) / n,
        within80_at_5=sum(any(q["within"][:5]) for q in per) / n,
        cpu_ms_per_query=1000 * statistics.fmean(q["cpu"] for q in searched),
        leaves_per_feature=statistics.fmean(q["leaves"] for q in searched),
        copies_per_query=statistics.fmean(q["copies"] for q in searched),
        kb_shipped_per_query=statistics.fmean(q["bytes"] for q in searched) / 1024,
        p50_s=secs[n // 2],
        p95_s=secs[min(n - 1, round(0.95 * (n - 1)))],
        throughput_qps=n / wall,
        answers=tuple(q["answer"] for q in per),
    )
