"""The rotated-query retry on Lund: its queries turned 90° without an EXIF orientation.

    .venv/bin/python bench/rotated_retry.py

Lund's database photos are ingested into a fresh embedded catalogue (dynamic cells of at
most 6 images, an upright collection); its 14 query photos, upright and turned 90° (as a
phone held sideways writes them when it drops the orientation tag), are asked without
and with ``rotated_retry``, the arms in turn per query. Per arm: within 80 m @1, the
answers called known (right / all), and the p50 query time.
"""

import statistics
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from bench.features import DATA, queries
from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.config import Settings
from geolocate.embedded import EmbeddedCluster
from geolocate.evaluate.metrics import metres
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.query.pipeline import Localizer, QueryOptions
from geolocate.workspace import Workspace


def main() -> None:
    data_dir = Path(tempfile.mkdtemp(prefix="bench-rotated-"))
    data_dir.chmod(0o755)  # the embedded server's account must reach it when run as root
    try:
        run(Workspace.open(Settings(data_dir=data_dir), "lund"), data_dir)
    finally:
        EmbeddedCluster(data_dir).stop()


def run(ws: Workspace, tmp: Path) -> None:
    ingest(ws, [DATA / "lund" / "manifest.csv"], IngestOptions(role="db", workers=2))
    build_dynamic(ws, DynamicOptions(n_max=6))
    build_indexes(ws, IndexOptions(workers=1))
    cases = queries(DATA / "lund")
    turned = []
    for q in cases:
        out = tmp / f"turned-{q.photo.name}"
        with Image.open(q.photo) as img:
            img.transpose(Image.Transpose.ROTATE_90).save(out, quality=92)
        turned.append(out)
    arms = {"no retry": False, "rotated retry": True}
    lines = [
        "| queries | arm | within 80 m @1 | known: right / all | p50 s |",
        "|---|---|---|---|---|",
    ]
    for kind, photos in (("upright", [q.photo for q in cases]), ("turned 90°", turned)):
        got = {name: {"at1": 0, "known": 0, "right": 0, "s": []} for name in arms}
        locs = {name: Localizer(ws, QueryOptions(rotated_retry=on)) for name, on in arms.items()}
        try:
            for q, photo in zip(cases, photos, strict=True):
                for name, loc in locs.items():
                    t = time.perf_counter()
                    result = loc.localize(photo)
                    g = got[name]
                    g["s"].append(time.perf_counter() - t)
                    top = result.ranked[:1]
                    g["at1"] += bool(top) and metres(top[0].place.lat, top[0].place.lon,
                                                     q.lat, q.lon) <= 80  # fmt: skip
                    est = result.estimate
                    if est.known and est.lat is not None and est.lon is not None:
                        g["known"] += 1
                        g["right"] += metres(est.lat, est.lon, q.lat, q.lon) <= 80
        finally:
            for loc in locs.values():
                loc.close()
        for name, g in got.items():
            p50 = statistics.median(g["s"])
            lines.append(
                f"| {kind} | {name} | {g['at1']} / {len(cases)} | "
                f"{g['right']} / {g['known']} | {p50:.2f} |"
            )
            print(lines[-1], file=sys.stderr, flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
