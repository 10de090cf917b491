"""The compact backend: faiss IVF with 8-bit scalar quantisation over uint8 SIFT.

SIFT descriptors are integers 0-255, so faiss's ``QT_8bit_direct`` quantiser stores them
exactly: the inverted lists' codes *are* the descriptors, the distances it returns are
the same squared L2 as FLANN's (one --max-dist for both), and no raw descriptor matrix
is kept beside them. Per feature: 128 B of code + 8 B of faiss id + 10 B of row, plus
the coarse centroids (nlist x 512 B, about 1 B per feature at nlist = sqrt(n)).

    ivf.faiss     faiss.write_index output: centroids, inverted lists of codes and ids

A search visits the ``nprobe`` lists nearest the query (scaled by checks / 128, so
--checks still trades speed for accuracy) and compares exactly within them.
"""

import math
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from geolocate.index.folder import LAYOUT, CorruptIndex, Manifest

BACKEND = "faiss-ivfsq8"
FILES = ("ivf.faiss",)
DEFAULT_CHECKS = 128  # the budget at which nprobe applies as given
TRAIN_POINTS_PER_LIST = 64  # k-means sample: enough for coarse lists, cheap to build
THREADS = 1  # parallelism comes from processes (index build --workers, query pools)


@dataclass(frozen=True)
class IvfParams:
    nprobe: int = 24  # lists probed per query feature at the default checks
    lists_per_sqrt_n: float = 1.0  # nlist = round(this * sqrt(n)): ~1 B/feature of centroids
    seed: int = 1

    @property
    def backend(self) -> str:
        return BACKEND

    def as_dict(self) -> dict[str, Any]:
        return {
            "algorithm": "ivf-sq8",
            "nprobe": self.nprobe,
            "lists_per_sqrt_n": self.lists_per_sqrt_n,
            "seed": self.seed,
            "layout": LAYOUT,
        }

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> "IvfParams":
        return cls(
            nprobe=int(params["nprobe"]),
            lists_per_sqrt_n=float(params["lists_per_sqrt_n"]),
            seed=int(params["seed"]),
        )

    def nlist(self, n: int) -> int:
        # faiss's k-means wants >= 39 points per list: small cells get fewer lists.
        return max(1, min(n // 39, round(self.lists_per_sqrt_n * math.sqrt(n))))


def default_checks(params: dict[str, Any]) -> int:
    """The budget of a search that names none: the index's own nprobe."""
    return DEFAULT_CHECKS


def versions() -> dict[str, str]:
    return {"faiss-cpu": version("faiss-cpu"), "numpy": np.__version__}


def write(folder: Path, desc: np.ndarray, params: IvfParams) -> dict[str, Any]:
    faiss.omp_set_num_threads(THREADS)
    nlist = params.nlist(len(desc))
    index = faiss.IndexIVFScalarQuantizer(
        faiss.IndexFlatL2(128), 128, nlist, faiss.ScalarQuantizer.QT_8bit_direct, faiss.METRIC_L2
    )
    index.by_residual = False  # residuals are not integers 0-255: code the vectors themselves
    index.cp.seed = params.seed
    index.cp.max_points_per_centroid = TRAIN_POINTS_PER_LIST
    vectors = desc.astype(np.float32)
    index.train(vectors)
    index.add(vectors)  # ids 0..n-1: the rows
    index.nprobe = min(nlist, params.nprobe)
    faiss.write_index(index, str(folder / "ivf.faiss"))
    return {"nlist": nlist}


class Searcher:
    desc: np.ndarray | None = None  # the codes are the descriptors, inside faiss

    def __init__(self, folder: Path, manifest: Manifest) -> None:
        faiss.omp_set_num_threads(THREADS)
        self._index = faiss.read_index(str(folder / "ivf.faiss"))
        if self._index.ntotal != manifest.n_features or self._index.d != 128:
            raise CorruptIndex(
                f"index in {folder} holds {self._index.ntotal} vectors, not its manifest's"
            )
        self._nlist = int(manifest.built["nlist"])
        self._nprobe = int(manifest.params["nprobe"])

    def search(self, queries: np.ndarray, k: int, checks: int) -> tuple[np.ndarray, np.ndarray]:
        nprobe = max(1, min(self._nlist, round(self._nprobe * checks / DEFAULT_CHECKS)))
        params = faiss.SearchParametersIVF()
        params.nprobe = nprobe
        dist, idx = self._index.search(
            np.ascontiguousarray(queries, dtype=np.float32), k, params=params
        )
        return idx, dist

    def close(self) -> None:
        self._index.reset()
