"""Build an IKdt or DKdt partition set: a map over partitions on the executor (pool or Dask).

Algorithm 3 of the kd-tree paper, as batch jobs:

- DKdt Feature Map/Reduce: workers read one feature in every ``skip`` (a map over runs of
  images); the client builds the top tree from them, saves it and records its sha256.
- Index Map/Reduce: one task per partition reads the features it owns — IKdt: the images
  with id mod M = p; DKdt: the features that descend to leaf p — and builds its FLANN
  forest. Rows keep (image id, feature) order, so a partition's descriptors and rows are
  the same bytes whichever engine or worker builds them.

A build holds an advisory lock on the set; a killed build leaves the set ``building`` and
the next run builds only the partitions that are missing or damaged (every file checked
against its manifest), never a duplicate. A damaged top tree is rebuilt from the same
sample (same bytes, so the leaves stay valid).
"""

import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import locks
from geolocate.catalogue.locks import Lock
from geolocate.distributed import partitions as parts
from geolocate.distributed import toptree
from geolocate.distributed.executor import Executor, Retry
from geolocate.distributed.site import Site
from geolocate.distributed.tasks import (
    PartitionBuilt,
    PartitionJob,
    SampleJob,
    build_partition,
    chunks,
    sample_features,
)
from geolocate.errors import CellBuildBusy, EmptyCollection, InvalidOption
from geolocate.index.flann import CorruptIndex
from geolocate.index.flann import verify as verify_files
from geolocate.progress import Event, Progress, silent
from geolocate.workspace import Workspace, writes

TASK = "building partitions"

SAMPLE_CHUNK_FEATURES = 500_000


@dataclass
class SetReport:
    set_id: int
    placement: str
    n_partitions: int
    source: str
    n_images: int
    n_features: int
    top_tree_sha256: str | None
    built: list[PartitionBuilt] = field(default_factory=list)
    up_to_date: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    retries: list[Retry] = field(default_factory=list)
    seconds: float = 0.0


def check_spec(spec: parts.PartitionSpec) -> None:
    if spec.placement not in ("ikdt", "dkdt"):
        raise InvalidOption("placement", spec.placement, "must be ikdt or dkdt for partition sets")
    if spec.n_partitions < 1:
        raise InvalidOption("leaves", spec.n_partitions, "must be at least 1")
    if spec.skip < 1:
        raise InvalidOption("skip", spec.skip, "must be at least 1")
    if spec.split not in toptree.SPLITS:
        raise InvalidOption("split", spec.split, "must be median or mean")


@contextmanager
def _set_lock(engine: Engine, set_id: int) -> Iterator[None]:
    with engine.connect() as conn:
        conn = conn.execution_options(isolation_level="AUTOCOMMIT")

        def busy(who: str) -> CellBuildBusy:
            return CellBuildBusy(
                f"another build of partition set {set_id} is running{who}: wait for it to finish"
            )

        with locks.exclusive(conn, Lock.PARTITIONS, set_id, busy):
            yield


def _damage(data_dir: Path, ref: parts.IndexRef) -> str | None:
    if ref.path is None:
        return None if ref.n_features == 0 else "no index folder"
    if ref.manifest is None:
        return "no manifest"
    try:
        verify_files(data_dir / ref.path, ref.manifest)
    except CorruptIndex as exc:
        return f"damaged ({exc})"
    return None


def _remove_leftovers(folder: Path) -> None:
    """Temporary folders of builds killed before their rename (never in service)."""
    if folder.is_dir():
        for tmp in folder.glob("*.tmp"):
            shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink()


def _remove_unlisted(data_dir: Path, folder: Path, in_service: set[str]) -> None:
    """Partition folders no row points to: a killed task's work, re-done by its retry."""
    for part in folder.glob("part-*"):
        if part.is_dir() and str(part.relative_to(data_dir)) not in in_service:
            shutil.rmtree(part, ignore_errors=True)


def _top_tree(
    engine: Engine,
    site: Site,
    row: parts.PartitionSetRow,
    images: list[tuple[int, int]],
    executor: Executor,
    notes: list[str],
) -> str:
    data_dir = site.path
    if row.top_tree_sha256 is not None and row.top_tree_path is not None:
        try:
            toptree.load(data_dir / row.top_tree_path, row.top_tree_sha256)
            return row.top_tree_sha256
        except CorruptIndex as exc:
            notes.append(f"{exc}: rebuilt")
    assert row.skip is not None and row.split is not None
    jobs, first = [], 0
    by_id = dict(images)
    for i, run in enumerate(chunks(images, SAMPLE_CHUNK_FEATURES)):
        jobs.append(SampleJob(site, i, tuple(run), first, row.skip))
        first += sum(by_id[image] for image in run)
    samples = dict(executor.map(sample_features, jobs, label=lambda j: f"sample {j.chunk}"))
    sample = np.concatenate([samples[i] for i in range(len(jobs))])
    tree = toptree.build_top_tree(sample, row.n_partitions, row.split, row.seed)
    path, digest = toptree.save(tree, parts.set_folder(data_dir, row.collection_id, row.id))
    if row.top_tree_sha256 is not None and digest != row.top_tree_sha256:
        raise CorruptIndex(
            f"the rebuilt top tree of partition set {row.id} differs from the one its leaves "
            "were built with: build a new set (`geolocate index build ... --fresh`)"
        )
    with engine.begin() as conn:
        parts.set_top_tree(conn, row.id, str(path.relative_to(data_dir)), digest)
    return digest


@writes
def build_partition_set(
    ws: Workspace,
    site: Site,
    spec: parts.PartitionSpec,
    executor: Executor,
    progress: Progress = silent,
    *,
    overwrite: bool = False,
) -> SetReport:
    """Build (or resume, or repair) the partition set ``spec`` describes: the index stage
    of the kd-tree paper's placements. Unless ``overwrite``, a set already built with this
    spec over the same images is resumed (only missing or damaged partitions are built)."""
    started = time.perf_counter()
    check_spec(spec)
    engine = ws.engine
    collection_id = ws.require().id
    with engine.begin() as conn:
        images = parts.source_images(conn, collection_id, spec.cell_set_id)
        if not images:
            raise EmptyCollection(f"no images with features in {spec.source}: ingest photos first")
        members = parts.members_sha256([i for i, _ in images])
        n_features = sum(n for _, n in images)
        row = None if overwrite else parts.find_set(conn, collection_id, spec, members)
        if row is None:
            row = parts.create_set(conn, collection_id, spec, members, len(images), n_features)
    report = SetReport(
        row.id, spec.placement, spec.n_partitions, spec.source, len(images), n_features, None
    )
    with _set_lock(engine, row.id):
        _remove_leftovers(parts.set_folder(site.path, collection_id, row.id))
        if spec.placement == "dkdt":
            report.top_tree_sha256 = _top_tree(engine, site, row, images, executor, report.notes)
        with engine.connect() as conn:
            existing = parts.partition_refs(conn, row.id)
        todo = []
        for p in range(spec.n_partitions):
            reason = "no index yet" if p not in existing else _damage(site.path, existing[p])
            if reason is None:
                report.up_to_date.append(p)
            else:
                todo.append(PartitionJob(site, row.id, p, reason))
        progress(Event(TASK, total=len(todo)))
        for built in executor.map(
            build_partition, todo, label=lambda j: f"partition {j.partition}"
        ):
            report.built.append(built)
            progress(Event(TASK, advance=1))
        report.built.sort(key=lambda b: b.partition)
        with engine.begin() as conn:
            parts.mark_ready(conn, row.id)
            in_service = {r.path for r in parts.partition_refs(conn, row.id).values() if r.path}
        _remove_unlisted(site.path, parts.set_folder(site.path, collection_id, row.id), in_service)
    report.retries = list(executor.retries)
    report.seconds = time.perf_counter() - started
    return report
