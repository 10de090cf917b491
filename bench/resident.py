"""Resident bytes per feature of one loaded index, measured in this fresh process.

    .venv/bin/python bench/resident.py INDEX_FOLDER < manifest.json

Prints the growth of this process's RSS from loading the index (FLANN's trees and the
memory-mapped descriptors, faiss's lists), touching its descriptors and searching it
once, divided by its features: what a loaded index keeps while it sits in the cache. The
libraries are imported and exercised on a tiny index first, and freed memory is handed
back to the system (malloc_trim) before each reading, so neither their code nor a
search's temporary buffers (faiss's BLAS blocks: per query batch, not per feature) are
counted, and an allocation cannot hide in memory freed earlier.
"""

import ctypes
import resource
import sys
from pathlib import Path

import numpy as np

from geolocate.index.flann import IndexParams
from geolocate.index.folder import LoadedIndex, Manifest, build
from geolocate.index.ivf import IvfParams
from geolocate.index.rows import ROW_DTYPE


def rss() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * resource.getpagesize()


def warm_up(scratch: Path) -> None:
    rng = np.random.default_rng(0)
    desc = rng.integers(0, 256, (2000, 128), dtype=np.uint8)
    rows = np.zeros(2000, ROW_DTYPE)
    for params in (IndexParams(), IvfParams()):
        folder, manifest = build(scratch, "warm", desc, rows, params)
        index = LoadedIndex(folder, manifest)
        index.search(desc[:100], 4, 128)
        index.close()


def main() -> None:
    folder = Path(sys.argv[1])
    manifest = Manifest.from_json(sys.stdin.read())
    warm_up(folder.parent / "warm-up")
    trim = ctypes.CDLL("libc.so.6").malloc_trim
    queries = np.random.default_rng(1).integers(0, 256, (1000, 128), dtype=np.uint8)
    trim(0)
    before = rss()
    index = LoadedIndex(folder, manifest)
    if index.desc is not None:
        int(np.asarray(index.desc).sum())  # fault in the mapped descriptors
    index.search(queries, 4, 128)
    trim(0)
    print(f"resident bytes per feature {(rss() - before) / len(index):.1f}")


if __name__ == "__main__":
    main()
