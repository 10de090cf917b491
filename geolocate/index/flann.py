"""The FLANN backend: a randomized kd-tree forest over uint8 descriptors (the default).

Files in the index folder (see index.folder for the folder, manifest and swap):

    flann.idx     FLANN's save_index output (the trees, not the descriptors)
    desc.npy      the (n, 128) uint8 descriptor matrix the trees point into, memory-mapped

In memory FLANN's trees cost 64 bytes per feature per tree (two 32-byte nodes per point:
the randomized trees split down to single points), beside the 128 of the descriptors.

``build``, ``LoadedIndex``, ``Manifest``, ``CorruptIndex``, ``verify`` and ``ROW_DTYPE``
are re-exported here, where callers have always found them; they dispatch on the backend.
"""

from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pyflann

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


@dataclass(frozen=True)
class IndexParams:
    trees: int = 4
    seed: int = 1  # FLANN picks split dimensions at random: fixed for reproducible builds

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
    np.save(folder / "desc.npy", desc, allow_pickle=False)
    flann = pyflann.FLANN()
    flann.build_index(desc, algorithm="kdtree", trees=params.trees, random_seed=params.seed)
    flann.save_index(str(folder / "flann.idx").encode())  # pyflann passes c_char_p: bytes
    flann.delete_index()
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
