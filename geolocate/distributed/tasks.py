"""The functions workers run: sample features, build a partition, search an index.

Each is a module-level function of small picklable arguments (a :class:`Site`, ids, query
descriptors, :class:`IndexRef`), so the same call runs in the local process pool or on a
Dask worker. A loaded index never travels: a search task names the index and the worker
loads it from the verified folder into its cache (or finds it resident there).
"""

import shutil
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from sqlalchemy import Engine

from geolocate.database import make_engine
from geolocate.distributed import partitions as parts
from geolocate.distributed import toptree
from geolocate.distributed.search import PartitionHits, search_partition
from geolocate.distributed.site import Site, site_database
from geolocate.errors import ConfigError, NotReady
from geolocate.index.cache import IndexCache
from geolocate.index.flann import ROW_DTYPE, CorruptIndex, IndexParams, LoadedIndex, build
from geolocate.index.gather import gather

if TYPE_CHECKING:  # distributed is imported only where a task runs on a Dask worker
    from geolocate.distributed.worker import WorkerState

GATHER_CHUNK_FEATURES = 250_000  # features read at once while routing a DKdt leaf (~32 MB)


def _worker_state() -> "WorkerState | None":
    """This Dask worker's state, or None in the local pool (no Dask worker here)."""
    import sys

    if "distributed" not in sys.modules:  # a local-pool process never imported Dask
        return None
    from distributed import get_worker

    try:
        get_worker()
    except ValueError:
        return None
    from geolocate.distributed.worker import state

    return state()


def _engine(site: Site) -> Engine:
    if site.database_url is None:
        raise ConfigError("this task needs the catalogue, but no database URL was given")
    return make_engine(site_database(site))


def chunks(images: list[tuple[int, int]], limit: int) -> list[list[int]]:
    """Image ids in order, cut into runs of about ``limit`` features."""
    out: list[list[int]] = [[]]
    size = 0
    for image_id, n in images:
        if out[-1] and size + n > limit:
            out.append([])
            size = 0
        out[-1].append(image_id)
        size += n
    return [c for c in out if c]


@dataclass(frozen=True)
class SampleJob:
    site: Site
    chunk: int
    image_ids: tuple[int, ...]
    first: int  # index of the chunk's first feature among the set's features
    skip: int


def sample_features(job: SampleJob) -> tuple[int, np.ndarray]:
    """Algorithm 3's Feature Map: the descriptors whose index is a multiple of ``skip``."""
    state = _worker_state()
    if state is not None:
        state.ensure(job.site, need_database=True)
    engine = _engine(job.site)
    try:
        with engine.connect() as conn:
            desc, _rows = gather(conn, job.site.path, list(job.image_ids))
    finally:
        engine.dispose()
    offset = (-job.first) % job.skip
    return job.chunk, np.ascontiguousarray(desc[offset :: job.skip])


@dataclass(frozen=True)
class PartitionJob:
    site: Site
    set_id: int
    partition: int
    reason: str


@dataclass(frozen=True)
class PartitionBuilt:
    partition: int
    status: str  # built | empty
    reason: str
    n_features: int
    n_images: int
    data_sha256: str
    seconds: float


def _partition_features(
    engine: Engine, data_dir: Path, row: parts.PartitionSetRow, partition: int
) -> tuple[np.ndarray, np.ndarray]:
    with engine.connect() as conn:
        images = parts.source_images(conn, row.collection_id, row.cell_set_id)
        if parts.members_sha256([i for i, _ in images]) != row.members_sha256:
            raise NotReady(
                f"the images of partition set {row.id} changed since it was planned: "
                "run `geolocate index build` again for a new set"
            )
        if row.placement == "ikdt":  # Algorithm 3, IKdt Index Map: image id mod M
            mine = [i for i, _ in images if i % row.n_partitions == partition]
            return gather(conn, data_dir, mine)
        assert row.top_tree_path is not None and row.top_tree_sha256 is not None
        tree = toptree.load(data_dir / row.top_tree_path, row.top_tree_sha256)
        descs, tables = [], []
        for run in chunks(images, GATHER_CHUNK_FEATURES):  # DKdt Index Map: descend the top
            desc, table = gather(conn, data_dir, run)
            keep = toptree.leaf_of(tree, desc) == partition
            descs.append(desc[keep])
            tables.append(table[keep])
        return np.concatenate(descs), np.concatenate(tables)


def build_partition(job: PartitionJob) -> PartitionBuilt:
    """Build one partition's FLANN forest and put it in service (Index Reduce)."""
    started = time.perf_counter()
    state = _worker_state()
    if state is not None:
        state.ensure(job.site, need_database=True)
    engine = _engine(job.site)
    data_dir = job.site.path
    try:
        with engine.connect() as conn:
            row = parts.get_set(conn, job.set_id)
        desc, table = _partition_features(engine, data_dir, row, job.partition)
        n_images = len(np.unique(table["image_id"]))
        manifest = None
        rel = None
        if len(desc):
            folder, manifest = build(
                parts.set_folder(data_dir, row.collection_id, row.id),
                f"part-{job.partition}",
                desc,
                table,
                IndexParams.from_dict(row.params),
            )
            rel = str(folder.relative_to(data_dir))
        with engine.begin() as conn:
            old = parts.record_partition(
                conn, row.id, job.partition, rel, manifest, len(desc), n_images
            )
        if old is not None:
            shutil.rmtree(data_dir / old, ignore_errors=True)  # out of service since commit
    finally:
        engine.dispose()
    return PartitionBuilt(
        job.partition,
        "built" if len(desc) else "empty",
        job.reason,
        len(desc),
        n_images,
        parts.data_sha256(manifest.files if manifest else None),
        time.perf_counter() - started,
    )


# Indexes loaded by a local-pool process (no Dask worker state there).
_LOCAL_CACHE = IndexCache(4096 << 20)


@dataclass(frozen=True)
class SearchJob:
    """One index to search for some features of one query (what a root sends a worker)."""

    ref: parts.IndexRef
    q_idx: np.ndarray  # int64: which query features these are
    desc: np.ndarray  # (n, 128) uint8: only the features that visit this index
    checks: np.ndarray  # int32: each feature's share of the budget


@contextmanager
def resident_index(ref: parts.IndexRef, site: Site) -> Iterator[LoadedIndex]:
    """The index ``ref`` names, from this worker's cache or loaded from its verified folder,
    pinned there while the block searches it (a worker's other tasks never close it).

    A damaged index fails its manifest check on load and is refused (CorruptIndex naming
    it), never searched.
    """
    assert ref.path is not None and ref.manifest is not None
    state = _worker_state()
    folder = site.path / ref.path
    manifest = ref.manifest
    with ExitStack() as stack:
        try:
            if state is not None:
                state.ensure(site)
                index = stack.enter_context(state.index(ref.key, ref.label, folder, manifest))
            else:
                load = partial(LoadedIndex, folder, manifest)
                index = stack.enter_context(_LOCAL_CACHE.use(ref.key, load))
        except CorruptIndex as exc:
            raise CorruptIndex(
                f"{ref.label} refused: {exc}; rebuild it with `{ref.remedy}`"
            ) from None
        yield index


def search_index(job: SearchJob, site: Site, k: int) -> PartitionHits:
    """Search one partition or cell index resident on this worker (see :func:`resident_index`)."""
    ref = job.ref
    if ref.path is None or ref.manifest is None or ref.n_features == 0:
        return PartitionHits(
            ref.number,
            job.q_idx,
            np.full((len(job.q_idx), k), -1, np.int64),
            np.full((len(job.q_idx), k), np.inf, np.float32),
            np.zeros((len(job.q_idx), k), ROW_DTYPE),
        )
    with resident_index(ref, site) as index:
        started = time.thread_time()
        hits = search_partition(
            index, ref.number, job.desc, np.arange(len(job.q_idx)), job.checks, k
        )
    return PartitionHits(
        ref.number, job.q_idx, hits.row_idx, hits.dist, hits.rows, time.thread_time() - started
    )
