"""The README's main job from a cold start, then re-run: wall seconds per step.

Target (issue 7): `geolocate demo` under 10 minutes on a 2-core machine from a cold start
(fresh data folder: embedded PostGIS init, city rendering, ingest, cells, indexes, two
evaluations, plots); a re-run reuses everything, so it should take seconds.

    python bench/demo.py                 # the default demo (2,000 images, 50 queries)
    python bench/demo.py --small         # the CI size
"""

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(data: Path, extra: list[str]) -> tuple[float, dict[str, object]]:
    geolocate = Path(sys.executable).with_name("geolocate")
    t = time.perf_counter()
    done = subprocess.run(
        [str(geolocate), "--data-dir", str(data), "demo", "--json", *extra],
        capture_output=True,
        text=True,
        check=True,
    )
    return time.perf_counter() - t, json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true")
    args = parser.parse_args()
    extra = ["--small"] if args.small else []
    data = Path(tempfile.mkdtemp(prefix="geolocate-demo-bench-"))
    data.chmod(0o755)  # as root the embedded server runs as postgres
    try:
        cold, result = run(data, extra)
        warm, again = run(data, extra)
        subprocess.run(
            [
                str(Path(sys.executable).with_name("geolocate")),
                "--data-dir",
                str(data),
                "db",
                "stop",
            ],
            capture_output=True,
            check=False,
        )
    finally:
        shutil.rmtree(data, ignore_errors=True)
    print(f"cold start: {cold:7.1f} s wall (target < 600 s)")
    for step, seconds in result["seconds"].items():  # type: ignore[union-attr]
        print(f"  {step:24} {seconds:7.1f} s")
    print(f"re-run:     {warm:7.1f} s wall ({warm / cold:.3f} of the cold run)")
    print(f"  reused: {', '.join(again['reused'])}")  # type: ignore[arg-type]
    for label, summary in result["summaries"].items():  # type: ignore[union-attr]
        print(
            f"{label:12} within 80 m @1 {100 * summary['recall']['1']:.1f}%, "
            f"@10 {100 * summary['recall']['10']:.1f}%, p50 {summary['latency_p50_s']:.2f} s"
        )


if __name__ == "__main__":
    main()
