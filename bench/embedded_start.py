"""How long the embedded PostGIS takes to come up: cold (initdb + start + migrate), warm
(start a stopped cluster), and the no-op check every command pays when it already runs.

    .venv/bin/python bench/embedded_start.py [--repeat 3]

Prints one line per case with median and min/max seconds.
"""

import argparse
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from geolocate.config import Settings
from geolocate.database import open_catalogue
from geolocate.embedded import EmbeddedCluster


def timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    results: dict[str, list[float]] = {"cold": [], "warm": [], "running": [], "catalogue": []}
    for _ in range(args.repeat):
        root = Path(tempfile.mkdtemp(prefix="glb-", dir="/tmp"))
        root.chmod(0o755)
        settings = Settings(data_dir=root)
        cluster = EmbeddedCluster(root)
        try:
            results["cold"].append(timed(lambda s=settings: open_catalogue(s).dispose()))
            cluster.stop()
            results["warm"].append(timed(cluster.start))
            results["running"].append(timed(cluster.start))
            results["catalogue"].append(timed(lambda s=settings: open_catalogue(s).dispose()))
        finally:
            cluster.stop()
            shutil.rmtree(root, ignore_errors=True)
    labels = {
        "cold": "cold: initdb + start + create db + migrate",
        "warm": "warm: start a stopped cluster",
        "running": "start() on a running cluster",
        "catalogue": "open_catalogue() on a running cluster",
    }
    for key, label in labels.items():
        xs = results[key]
        median = statistics.median(xs)
        print(f"{label:45} median {median:6.3f} s  (min {min(xs):.3f}, max {max(xs):.3f})")


if __name__ == "__main__":
    main()
