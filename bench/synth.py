"""Rendering speed of `geolocate synth city`, and of `synth positions`.

    PYTHONPATH=. .venv/bin/python bench/synth.py [--images 600] [--positions 10000000]

Renders database images (640x640) with one worker and with all cores and prints images/s:
with one worker also per CPU second, the per-core figure that does not depend on what else
the machine runs; then the time for 1,000 images with all cores.
"""

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from geolocate.synth.city import CityParams, make_city
from geolocate.synth.positions import write_positions


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def city(images: int, workers: int, seed: int = 1) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cpu0, t0 = cpu_seconds(), time.perf_counter()
        make_city(Path(tmp) / "c", CityParams(images=images, queries=0, seed=seed, workers=workers))
        return time.perf_counter() - t0, cpu_seconds() - cpu0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--images", type=int, default=600)
    parser.add_argument("--positions", type=int, default=0, help="also time N positions")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    print(f"cores {cores}, load average {os.getloadavg()[0]:.2f} (other work slows wall times)")
    wall, cpu = city(args.images, 1)
    print(f"1 worker : {args.images} db images in {wall:.1f} s: {args.images / wall:.1f} images/s, "
          f"{args.images / cpu:.1f} images per CPU second")  # fmt: skip
    # Pool workers are the forkserver's children, not ours: only wall time is measurable.
    wall, _ = city(args.images, cores)
    print(f"{cores} workers: {args.images} db images in {wall:.1f} s: {args.images / wall:.1f} "
          "images/s (wall, including worker start-up)")  # fmt: skip
    wall, _ = city(1000, cores, seed=2)
    print(f"1000 db images with {cores} workers: {wall:.1f} s")
    if args.positions:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            write_positions(Path(tmp) / "p.csv", args.positions, seed=1)
            dt = time.perf_counter() - t0
        rate = args.positions / dt / 1e6
        print(f"positions: {args.positions} rows in {dt:.1f} s ({rate:.2f} M rows/s)")


if __name__ == "__main__":
    main()
