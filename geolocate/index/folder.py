"""An index folder: rows, a backend's files, a verified manifest, and an atomic swap.

Every backend's index lives in a folder with everything it needs and a manifest:

    rows.npy       per descriptor: its keypoint (rows.STORED_ROW_DTYPE, 6 B)
    runs.npy       per run of one image's rows: first row and image id (8 B per image)
    <backend's>    FLANN: flann.idx + desc.npy; faiss IVF-SQ8: ivf.faiss (codes = descriptors)
    manifest.json  backend, parameters, sizes and sha256 of every file, library versions

Nothing is handed to a library before the files match the manifest the catalogue
recorded (FLANN returns garbage on the wrong descriptors and may crash on a damaged
file). A folder is built under a temporary name, flushed and renamed, so readers never
see half of one. ``build`` and ``LoadedIndex`` dispatch on the parameters' and the
manifest's backend; the backends are modules with ``write`` and ``Searcher``
(index.flann, index.ivf).
"""

import importlib
import json
import os
import shutil
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

import numpy as np

from geolocate import npyfile
from geolocate.errors import ConfigError, GeolocateError
from geolocate.hashing import sha256_hex
from geolocate.index import rows as row_codec

# 2: rows in 6 bytes + image runs (rows.py). An index of another layout is stale (rebuilt by
# `index build`) and refused by LoadedIndex, never read with the wrong dtype.
LAYOUT = 2
BACKENDS = {"flann-kdtree": "geolocate.index.flann", "faiss-ivfsq8": "geolocate.index.ivf"}
CHOICES = {"flann": "flann-kdtree", "faiss-ivfsq8": "faiss-ivfsq8"}  # --backend names


class CorruptIndex(GeolocateError):
    """An index folder is missing, damaged, or does not match its catalogue manifest."""


class Params(Protocol):
    """What a backend's parameter class offers (flann.IndexParams, ivf.IvfParams)."""

    @property
    def backend(self) -> str: ...

    def as_dict(self) -> dict[str, Any]: ...


class Searcher(Protocol):
    desc: np.ndarray | None  # the raw descriptors, where the backend keeps them

    def search(self, queries: np.ndarray, k: int, checks: int) -> tuple[np.ndarray, np.ndarray]: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Manifest:
    backend: str
    params: dict[str, Any]
    n_features: int
    files: dict[str, dict[str, Any]]  # name -> {"bytes": int, "sha256": str}
    versions: dict[str, str] = field(default_factory=dict)
    rows: dict[str, Any] = field(default_factory=dict)  # how rows.npy decodes (rows.encode)
    built: dict[str, Any] = field(default_factory=dict)  # what the backend chose (e.g. nlist)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "Manifest":
        return cls(**json.loads(text))


def backend_module(name: str) -> ModuleType:
    if name not in BACKENDS:
        raise CorruptIndex(
            f"unknown index backend {name!r} (this version knows {sorted(BACKENDS)})"
        )
    return importlib.import_module(BACKENDS[name])


def default_checks(manifest: Manifest) -> int:
    """The search budget of an index when the query names none. FLANN: 128 at 4 trees, more
    for fewer trees (flann.default_checks); faiss: 128, its own nprobe."""
    budget: int = backend_module(manifest.backend).default_checks(manifest.params)
    return budget


def params_from_dict(params: dict[str, Any]) -> Params:
    """The parameters an index was built with, as its backend's class (as_dict's inverse)."""
    if params.get("algorithm") == "ivf-sq8":
        from geolocate.index.ivf import IvfParams

        return IvfParams.from_dict(params)
    from geolocate.index.flann import IndexParams

    return IndexParams.from_dict(params)


def params_for(backend: str, **given: Any) -> Params:
    """Parameters of a backend named as on the command line (flann, faiss-ivfsq8)."""
    if backend not in CHOICES:
        raise ConfigError(
            f"--backend {backend}: unknown index backend (choose {' or '.join(CHOICES)})"
        )
    if CHOICES[backend] == "faiss-ivfsq8":
        from geolocate.index.ivf import IvfParams

        return IvfParams(**{k: v for k, v in given.items() if k in ("nprobe",) and v})
    from geolocate.index.flann import IndexParams

    return IndexParams(**{k: v for k, v in given.items() if k in ("trees",) and v})


def fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def build(
    parent: Path, name: str, desc: np.ndarray, rows: np.ndarray, params: Params
) -> tuple[Path, Manifest]:
    """Build and save an index folder ``parent/<name>.<uuid>``; returns it and its manifest."""
    if desc.dtype != np.uint8 or desc.ndim != 2 or desc.shape[1] != 128:
        raise TypeError(f"expected (n, 128) uint8 descriptors, got {desc.dtype} {desc.shape}")
    if len(desc) != len(rows) or rows.dtype != row_codec.ROW_DTYPE:
        raise TypeError("rows must be ROW_DTYPE records, one per descriptor")
    backend = backend_module(params.backend)
    stored, runs, decoding = row_codec.encode(rows)
    parent.mkdir(parents=True, exist_ok=True)
    final = parent / f"{name}.{uuid.uuid4().hex[:12]}"
    tmp = final.with_name(final.name + ".tmp")
    tmp.mkdir()
    try:
        npyfile.save(tmp / "rows.npy", stored)
        npyfile.save(tmp / "runs.npy", runs)
        built = backend.write(tmp, np.ascontiguousarray(desc), params)
        files = {}
        for fname in ("rows.npy", "runs.npy", *backend.FILES):
            fsync(tmp / fname)
            files[fname] = {
                "bytes": (tmp / fname).stat().st_size,
                "sha256": sha256_hex(tmp / fname),
            }
        manifest = Manifest(
            params.backend, params.as_dict(), len(desc), files, backend.versions(), decoding, built
        )
        (tmp / "manifest.json").write_text(manifest.to_json())
        fsync(tmp / "manifest.json")
        fsync(tmp)
        os.rename(tmp, final)
        fsync(parent)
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


class IndexNotPortable(GeolocateError, TypeError):
    """A loaded index was about to be pickled (a task argument or result, a queue)."""


def refuse_pickle(what: str) -> IndexNotPortable:
    # A pyflann FLANN object pickles without error and then segfaults in the process that
    # unpickles it (its trees are a C pointer). Send the folder and manifest instead and
    # load on the worker (geolocate.distributed.worker keeps a cache of loaded indexes).
    return IndexNotPortable(
        f"{what} cannot leave the process that loaded it: pass its folder and manifest "
        "and load it where it is searched"
    )


class LoadedIndex:
    """A verified index in memory, whatever its backend: rows, and a searcher."""

    def __init__(self, folder: Path, expected: Manifest) -> None:
        verify(folder, expected)
        if expected.params.get("layout") != LAYOUT or not expected.rows:
            raise CorruptIndex(
                f"index in {folder} was built by an older version (layout "
                f"{expected.params.get('layout', 1)}, this one reads {LAYOUT}): rebuild it "
                "with `geolocate index build`"
            )
        self.folder = folder
        self.manifest = expected
        stored = np.load(folder / "rows.npy", allow_pickle=False)
        runs = np.load(folder / "runs.npy", allow_pickle=False)
        if (
            stored.dtype != row_codec.STORED_ROW_DTYPE
            or runs.dtype != row_codec.RUN_DTYPE
            or len(stored) != expected.n_features
        ):
            raise CorruptIndex(f"index in {folder} holds rows {stored.dtype}, not its manifest's")
        self.rows = row_codec.Rows(stored, runs, float(expected.rows["xy_step"]))
        self._searcher: Searcher = backend_module(expected.backend).Searcher(folder, expected)
        self.desc = self._searcher.desc

    def __len__(self) -> int:
        return len(self.rows)

    def __reduce__(self) -> tuple[object, ...]:
        raise refuse_pickle(f"the loaded index of {self.folder}")

    def search(
        self, queries: np.ndarray, k: int, checks: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """k approximate nearest neighbours: row indices and *squared* L2 distances.

        ``checks`` is the search budget: FLANN's leaves visited; for faiss IVF it scales
        the lists probed (the index's nprobe at 128 checks). None: the index's own
        (:attr:`default_checks`), which follows how it was built.
        """
        budget = self.default_checks if checks is None else checks
        return self._searcher.search(queries, min(k, len(self)), budget)

    @property
    def default_checks(self) -> int:
        return default_checks(self.manifest)

    def close(self) -> None:
        self._searcher.close()

    @property
    def file_bytes(self) -> int:
        return sum(int(m["bytes"]) for m in self.manifest.files.values())
