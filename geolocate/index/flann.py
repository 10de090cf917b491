"""A FLANN randomized kd-tree forest over uint8 descriptors, saved with a verified manifest.

FLANN's index file holds the trees but not the descriptors, carries no checksum, and
returns garbage when loaded against the wrong descriptor matrix (or crashes on a damaged
file). So an index lives in a folder with everything it needs and a manifest:

    flann.idx     FLANN's save_index output
    desc.npy      the (n, 128) uint8 descriptor matrix the trees point into
    rows.npy      per descriptor: image id and keypoint x, y, angle (ROW_DTYPE)
    manifest.json sizes and sha256 of the three files, parameters, library versions

and nothing is handed to FLANN before the files match the manifest the catalogue recorded.
A folder is built under a temporary name, flushed and renamed, so readers never see half.
"""

import json
import os
import shutil
import uuid
from dataclasses import asdict, dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pyflann

from geolocate.errors import GeolocateError
from geolocate.hashing import sha256_hex

ROW_DTYPE = np.dtype([("image_id", "<i8"), ("x", "<f4"), ("y", "<f4"), ("angle", "<f4")])
FILES = ("flann.idx", "desc.npy", "rows.npy")
BACKEND = "flann-kdtree"


class CorruptIndex(GeolocateError):
    """An index folder is missing, damaged, or does not match its catalogue manifest."""


class IndexNotPortable(GeolocateError, TypeError):
    """A loaded index was about to be pickled (a task argument or result, a queue)."""


def _refuse_pickle(what: str) -> IndexNotPortable:
    # A pyflann FLANN object pickles without error and then segfaults in the process that
    # unpickles it (its trees are a C pointer). Send the folder and manifest instead and
    # load on the worker (geolocate.distributed.worker keeps a cache of loaded indexes).
    return IndexNotPortable(
        f"{what} cannot leave the process that loaded it: pass its folder and manifest "
        "and load it where it is searched"
    )


class _ProcessLocalFLANN(pyflann.FLANN):  # type: ignore[misc]
    """pyflann's FLANN, refusing to be pickled."""

    def __reduce__(self) -> tuple[object, ...]:
        raise _refuse_pickle("a FLANN index")


@dataclass(frozen=True)
class IndexParams:
    trees: int = 4
    seed: int = 1  # FLANN picks split dimensions at random: fixed for reproducible builds

    def as_dict(self) -> dict[str, Any]:
        return {"algorithm": "kdtree", **asdict(self)}

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> "IndexParams":
        """The parameters an index was built with (as recorded by ``as_dict``)."""
        return cls(trees=int(params["trees"]), seed=int(params["seed"]))


@dataclass(frozen=True)
class Manifest:
    backend: str
    params: dict[str, Any]
    n_features: int
    files: dict[str, dict[str, Any]]  # name -> {"bytes": int, "sha256": str}
    versions: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, indent=1)


def library_versions() -> dict[str, str]:
    return {"pyflann-py3": version("pyflann-py3"), "numpy": np.__version__}


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def build(
    parent: Path, name: str, desc: np.ndarray, rows: np.ndarray, params: IndexParams
) -> tuple[Path, Manifest]:
    """Build and save an index folder ``parent/<name>.<uuid>``; returns it and its manifest."""
    if desc.dtype != np.uint8 or desc.ndim != 2 or desc.shape[1] != 128:
        raise TypeError(f"expected (n, 128) uint8 descriptors, got {desc.dtype} {desc.shape}")
    if len(desc) != len(rows) or rows.dtype != ROW_DTYPE:
        raise TypeError("rows must be ROW_DTYPE records, one per descriptor")
    parent.mkdir(parents=True, exist_ok=True)
    final = parent / f"{name}.{uuid.uuid4().hex[:12]}"
    tmp = final.with_name(final.name + ".tmp")
    tmp.mkdir()
    try:
        np.save(tmp / "desc.npy", np.ascontiguousarray(desc), allow_pickle=False)
        np.save(tmp / "rows.npy", rows, allow_pickle=False)
        flann = _ProcessLocalFLANN()
        flann.build_index(desc, algorithm="kdtree", trees=params.trees, random_seed=params.seed)
        flann.save_index(str(tmp / "flann.idx").encode())  # pyflann passes c_char_p: bytes
        flann.delete_index()
        files = {}
        for fname in FILES:
            _fsync(tmp / fname)
            files[fname] = {
                "bytes": (tmp / fname).stat().st_size,
                "sha256": sha256_hex(tmp / fname),
            }
        manifest = Manifest(BACKEND, params.as_dict(), len(desc), files, library_versions())
        (tmp / "manifest.json").write_text(manifest.to_json())
        _fsync(tmp / "manifest.json")
        _fsync(tmp)
        os.rename(tmp, final)
        _fsync(parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final, manifest


def verify(folder: Path, expected: Manifest) -> None:
    """Raise CorruptIndex unless every file has the size and sha256 the manifest records."""
    for fname, meta in expected.files.items():
        path = folder / fname
        if not path.is_file():
            raise CorruptIndex(f"index file {path} is missing")
        size = path.stat().st_size
        if size != meta["bytes"]:
            raise CorruptIndex(f"index file {path} has {size} bytes, expected {meta['bytes']}")
        if sha256_hex(path) != meta["sha256"]:
            raise CorruptIndex(f"index file {path} does not match its checksum")


class LoadedIndex:
    """A verified index in memory: FLANN trees, descriptors (memory-mapped) and rows."""

    def __init__(self, folder: Path, expected: Manifest) -> None:
        verify(folder, expected)
        self.folder = folder
        self.manifest = expected
        self.desc = np.load(folder / "desc.npy", mmap_mode="r", allow_pickle=False)
        self.rows = np.load(folder / "rows.npy", allow_pickle=False)
        if self.desc.shape != (expected.n_features, 128) or len(self.rows) != len(self.desc):
            raise CorruptIndex(f"index in {folder} holds {self.desc.shape}, not its manifest's")
        self._flann = _ProcessLocalFLANN()
        self._flann.load_index(str(folder / "flann.idx").encode(), self.desc)

    def __len__(self) -> int:
        return len(self.rows)

    def __reduce__(self) -> tuple[object, ...]:
        raise _refuse_pickle(f"the loaded index of {self.folder}")

    def search(self, queries: np.ndarray, k: int, checks: int) -> tuple[np.ndarray, np.ndarray]:
        """k approximate nearest neighbours: row indices and *squared* L2 distances."""
        k = min(k, len(self))
        idx, dist = self._flann.nn_index(
            np.ascontiguousarray(queries, dtype=np.uint8), k, checks=checks
        )
        return idx.reshape(len(queries), k), dist.reshape(len(queries), k)

    def close(self) -> None:
        self._flann.delete_index()

    @property
    def file_bytes(self) -> int:
        return sum(int(m["bytes"]) for m in self.manifest.files.values())
