"""The FLANN backend: a randomized kd-tree forest over uint8 descriptors (the default).

Files in the index folder (see index.folder for the folder, manifest and swap):

    flann.idx     FLANN's save_index output (the trees, not the descriptors)
    desc.npy      the (n, 128) uint8 descriptor matrix the trees point into, memory-mapped

In memory FLANN's trees cost 64 bytes per feature per tree (two 32-byte nodes per point:
the randomized trees split down to single points), beside the 128 of the descriptors.

``build``, ``LoadedIndex``, ``Manifest``, ``CorruptIndex``, ``verify`` and ``ROW_DTYPE``
are re-exported here, where callers have always found them; they dispatch on the backend.
"""

import ctypes
import threading
from ctypes import POINTER, byref, c_char_p, c_float, c_int, c_long, c_uint, c_void_p
from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pyflann
from numpy.ctypeslib import ndpointer
from pyflann.bindings import flann_ctypes

from geolocate import npyfile
from geolocate.errors import InvalidOption
from geolocate.index.folder import (  # the entry points, where they always were
    LAYOUT,
    CorruptIndex,
    IndexNotPortable,
    LoadedIndex,
    Manifest,
    build,
    refuse_pickle,
    verify,
)
from geolocate.index.rows import ROW_DTYPE

__all__ = [
    "BACKEND",
    "FILES",
    "LAYOUT",
    "ROW_DTYPE",
    "CorruptIndex",
    "IndexNotPortable",
    "IndexParams",
    "LoadedIndex",
    "Manifest",
    "Searcher",
    "build",
    "verify",
]

BACKEND = "flann-kdtree"
FILES = ("flann.idx", "desc.npy")


class _ProcessLocalFLANN(pyflann.FLANN):  # type: ignore[misc]
    """pyflann's FLANN, refusing to be pickled."""

    def __reduce__(self) -> tuple[object, ...]:
        raise refuse_pickle("a FLANN index")


class _BuildParams(ctypes.Structure):
    """FLANN 1.7's FLANNParameters, the layout of the libflann that pyflann-py3 0.1.0 ships.

    pyflann declares FLANN 1.6's struct, without the three LSH fields before ``log_level``
    and ``random_seed``: the seed it passes lands in ``key_size_``, and FLANN reads its seed
    from past the end of pyflann's struct (heap garbage), so builds were never reproducible.
    Builds go through this struct instead; searches keep pyflann's (``checks`` lies before
    the fields that differ).
    """

    _fields_ = [
        ("algorithm", c_int),
        ("checks", c_int),
        ("cb_index", c_float),
        ("eps", c_float),
        ("trees", c_int),
        ("leaf_max_size", c_int),
        ("branching", c_int),
        ("iterations", c_int),
        ("centers_init", c_int),
        ("target_precision", c_float),
        ("build_weight", c_float),
        ("memory_weight", c_float),
        ("sample_fraction", c_float),
        ("table_number", c_uint),
        ("key_size", c_uint),
        ("multi_probe_level", c_uint),
        ("log_level", c_int),
        ("random_seed", c_long),
    ]


_lib = flann_ctypes.flannlib
# Fresh function objects (item access, not attributes): pyflann's own argtypes stay as they are.
_build_index = _lib["flann_build_index_byte"]
_build_index.restype = c_void_p
_build_index.argtypes = [
    ndpointer(np.uint8, ndim=2, flags=("ALIGNED", "C_CONTIGUOUS")),
    c_int,
    c_int,
    POINTER(c_float),
    POINTER(_BuildParams),
]
_save_index = _lib["flann_save_index_byte"]
_save_index.restype = None
_save_index.argtypes = [c_void_p, c_char_p]
_free_index = _lib["flann_free_index_byte"]
_free_index.restype = None
_free_index.argtypes = [c_void_p, POINTER(_BuildParams)]
# FLANN draws its random splits from the C library's global rand(), seeded per build: two
# builds at once in one process would interleave their draws.
_BUILD_LOCK = threading.Lock()
_KDTREE, _LOG_ERROR = 1, 2


def default_checks(params: dict[str, Any]) -> int:
    """The search budget of a forest built with ``params`` when the query names none: 128
    at 4 trees, 32 more per tree fewer. Fewer trees need more leaves for the same recall (2
    trees at 192 hold 4 trees' nearest-neighbour recall at 128; `bench/flann_trees.py`)."""
    return 128 + 32 * max(0, 4 - int(params["trees"]))


TREES = 2  # a cell's forest: 267 B per feature at 4 trees' recall (searched at 192 checks)
PARTITION_TREES = 4  # IKdt/DKdt leaves keep the kd-tree paper's forests


@dataclass(frozen=True)
class IndexParams:
    trees: int = TREES
    # FLANN picks split dimensions at random: the seed makes the trees, and so the neighbours
    # found, the same in every build of the same descriptors. Not the bytes of flann.idx:
    # FLANN saves its tree nodes with their in-memory child pointers.
    seed: int = 1

    def __post_init__(self) -> None:
        if self.seed < 1:  # FLANN seeds rand() only with a positive seed
            raise InvalidOption("seed", self.seed, "must be a positive integer")

    @property
    def backend(self) -> str:
        return BACKEND

    def as_dict(self) -> dict[str, Any]:
        return {"algorithm": "kdtree", **asdict(self), "layout": LAYOUT}

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> "IndexParams":
        """The parameters an index was built with (as recorded by ``as_dict``)."""
        return cls(trees=int(params["trees"]), seed=int(params["seed"]))


def versions() -> dict[str, str]:
    return {"pyflann-py3": version("pyflann-py3"), "numpy": np.__version__}


def write(folder: Path, desc: np.ndarray, params: IndexParams) -> dict[str, Any]:
    npyfile.save(folder / "desc.npy", desc)
    build = _BuildParams(
        algorithm=_KDTREE,
        checks=32,
        cb_index=0.5,
        trees=params.trees,
        leaf_max_size=4,
        branching=32,
        iterations=5,
        target_precision=0.9,
        build_weight=0.01,
        sample_fraction=0.1,
        log_level=_LOG_ERROR,
        random_seed=params.seed,
    )
    data = np.ascontiguousarray(desc, dtype=np.uint8)
    with _BUILD_LOCK:
        index = _build_index(data, len(data), data.shape[1], byref(c_float(0)), byref(build))
    if not index:
        raise RuntimeError(f"FLANN could not build an index of {len(data)} descriptors")
    try:
        _save_index(index, str(folder / "flann.idx").encode())
    finally:
        _free_index(index, byref(build))
    return {}


class Searcher:
    def __init__(self, folder: Path, manifest: Manifest) -> None:
        self.desc: np.ndarray | None = np.load(
            folder / "desc.npy", mmap_mode="r", allow_pickle=False
        )
        if self.desc.shape != (manifest.n_features, 128):
            raise CorruptIndex(f"index in {folder} holds {self.desc.shape}, not its manifest's")
        self._flann = _ProcessLocalFLANN()
        self._flann.load_index(str(folder / "flann.idx").encode(), self.desc)

    def search(self, queries: np.ndarray, k: int, checks: int) -> tuple[np.ndarray, np.ndarray]:
        idx, dist = self._flann.nn_index(
            np.ascontiguousarray(queries, dtype=np.uint8), k, checks=checks
        )
        return idx.reshape(len(queries), k), dist.reshape(len(queries), k)

    def close(self) -> None:
        self._flann.delete_index()
