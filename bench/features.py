"""Features per image: database settings x query settings on real photos, in one run.

    .venv/bin/python bench/features.py                    # Lund and Brighton, the grid below
    .venv/bin/python bench/features.py --sets lund --query-features 1000,2000

Each set (``../shared/data``: its ``db`` photos ingested, its ``query`` photos asked) is
ingested once per database setting (features @ max side) into a fresh embedded catalogue,
split into dynamic cells (n_max 6, as the tests) and indexed. Every query setting then asks
every query photo through one warm :class:`Localizer` (the first photo is asked once before
the timed pass, so loading indexes is not timed), no prior, defaults otherwise. The
baseline (1,000 @ 1,024 against 1,000 @ 1,024, the tool's defaults) is in the same run.

Per arm: recall within 80 m @1 and @5 (with 95% Wilson intervals: these sets are small),
the precision of the answers called known (today's curve: the collections are not
calibrated), the p50 query time, and what the database costs per stored feature (feature
shard + index files, bytes per feature, and in all). A query side larger than a set's
photos (Lund's are 1,024 px) takes nothing more, so that arm is skipped there.
"""

import argparse
import csv
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from geolocate.catalogue import collections
from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.config import Settings
from geolocate.embedded import EmbeddedCluster
from geolocate.evaluate.intervals import wilson
from geolocate.evaluate.metrics import metres
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace

WITHIN_M = 80.0
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass(frozen=True)
class Query:
    photo: Path
    lat: float
    lon: float


def queries(root: Path) -> list[Query]:
    with (root / "manifest.csv").open() as f:
        return [
            Query(root / r["path"], float(r["lat"]), float(r["lon"]))
            for r in csv.DictReader(f)
            if r["role"] == "query"
        ]


def pairs(text: str) -> list[tuple[int, int]]:
    """``1000@1024,2000@1600`` -> [(1000, 1024), (2000, 1600)]."""
    out = []
    for item in text.split(","):
        n, _, side = item.partition("@")
        out.append((int(n), int(side)))
    return out


def prepare(settings: Settings, set_name: str, db: tuple[int, int]) -> tuple[Workspace, dict]:
    """Ingest, cells, indexes for one database setting; what it costs on disk."""
    n, side = db
    ws = Workspace.open(settings, f"{set_name}-{n}-{side}")
    t = time.perf_counter()
    summary = ingest(
        ws,
        [DATA / set_name / "manifest.csv"],
        IngestOptions(role="db", max_features=n, max_side=side, workers=2),
    )
    assert not summary.failures, summary.failures
    build_dynamic(ws, DynamicOptions(n_max=6))
    build_indexes(ws, IndexOptions(workers=1))
    seconds = time.perf_counter() - t
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        counts = collections.image_counts(conn, col)
    folders = [ws.data_dir / kind / f"collection-{col.id}" for kind in ("features", "indexes")]
    stored = sum(p.stat().st_size for f in folders for p in f.rglob("*") if p.is_file())
    n_features = counts["n_features"]
    return ws, {
        "ingest_s": seconds,
        "features": n_features,
        "bytes": stored,
        "b_per_feature": stored / max(1, n_features),
    }


def ask(ws: Workspace, cases: list[Query], arms: list[tuple[int, int]]) -> list[dict]:
    """Every query under every arm, in turn per query (so load drifts hit all alike)."""
    localizers = [Localizer(ws, QueryOptions(max_features=n, max_side=s, threads=2))
                  for n, s in arms]  # fmt: skip
    got = [{"n": len(cases), "at1": 0, "at5": 0, "known": 0, "known_right": 0, "s": []}
           for _ in arms]  # fmt: skip
    try:
        for loc in localizers:
            loc.localize(cases[0].photo)  # warm: every index it meets is loaded
        for q in cases:
            for loc, g in zip(localizers, got, strict=True):
                t = time.perf_counter()
                result = loc.localize(q.photo)
                g["s"].append(time.perf_counter() - t)
                near = [metres(r.place.lat, r.place.lon, q.lat, q.lon) <= WITHIN_M
                        for r in result.ranked[:5]]  # fmt: skip
                g["at1"] += bool(near[:1] and near[0])
                g["at5"] += any(near)
                est = result.estimate
                if est.known and est.lat is not None and est.lon is not None:
                    g["known"] += 1
                    g["known_right"] += metres(est.lat, est.lon, q.lat, q.lon) <= WITHIN_M
    finally:
        for loc in localizers:
            loc.close()
    for g in got:  # each query's time against the first arm's, then the median
        g["p50_s"] = statistics.median(g["s"])
        g["ratio"] = statistics.median(a / b for a, b in zip(g["s"], got[0]["s"], strict=True))
    return got


def share(k: int, n: int) -> str:
    ci = wilson(k, n)
    return f"{k / n:.2f} [{ci.low:.2f}, {ci.high:.2f}]" if ci else f"{k}/{n}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default="lund,brighton")
    parser.add_argument("--db", default="1000@1024,2000@1600", help="features@max-side, ...")
    parser.add_argument("--query-features", default="1000,2000,4000")
    parser.add_argument("--query-sides", default="1024,1600")
    parser.add_argument("--data-dir", type=Path, default=None, help="default: a fresh temp dir")
    args = parser.parse_args()
    data_dir = args.data_dir or Path(tempfile.mkdtemp(prefix="bench-features-"))
    data_dir.chmod(0o755)  # the embedded server's account must reach it when run as root
    settings = Settings(data_dir=data_dir)
    q_features = [int(v) for v in args.query_features.split(",")]
    q_sides = [int(v) for v in args.query_sides.split(",")]
    lines = [
        "| set | database | query | recall @1 | recall @5 | known precision | p50 query s "
        "| time vs first arm | B/feature (db MB) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    try:
        run(settings, args.sets.split(","), pairs(args.db), q_features, q_sides, lines)
    finally:  # the embedded server this run started in its fresh folder
        EmbeddedCluster(data_dir).stop()
    print("\n".join(lines))


def run(
    settings: Settings,
    sets: list[str],
    dbs: list[tuple[int, int]],
    q_features: list[int],
    q_sides: list[int],
    lines: list[str],
) -> None:
    for set_name in sets:
        cases = queries(DATA / set_name)
        long_side = _long_side(cases[0].photo)
        for db in dbs:
            if db[1] > long_side:
                say(f"{set_name}: database side {db[1]} exceeds the photos' {long_side}")
            say(f"{set_name}: database {db[0]} @ {db[1]}: ingest, cells, indexes")
            ws, cost = prepare(settings, set_name, db)
            arms = [(n, side) for side in q_sides for n in q_features
                    if side <= long_side or side == min(q_sides)]  # fmt: skip
            say(f"  query arms {arms} (a side above the photos' {long_side} px is skipped)")
            for (n, side), got in zip(arms, ask(ws, cases, arms), strict=True):
                precision = f"{got['known_right']}/{got['known']}" if got["known"] else "none"
                lines.append(
                    f"| {set_name} | {db[0]:,} @ {db[1]:,} | {n:,} @ {side:,} "
                    f"| {share(got['at1'], got['n'])} | {share(got['at5'], got['n'])} "
                    f"| {precision} | {got['p50_s']:.2f} | {got['ratio']:.2f}x "
                    f"| {cost['b_per_feature']:.0f} ({cost['bytes'] / 2**20:.1f}) |"
                )
                say(lines[-1])


def _long_side(photo: Path) -> int:
    from PIL import Image

    with Image.open(photo) as img:
        return max(img.size)


if __name__ == "__main__":
    main()
