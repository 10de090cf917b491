"""The Dask engine on a real LocalCluster of worker processes, over the real Lund photos:
partition builds equal whichever engine runs them, a worker killed mid-build, unreachable
schedulers, workers that cannot see the data, damaged indexes, resident indexes."""

import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
import pytest
from clusters import ingest_lund, local_cluster
from distributed import Client, LocalCluster
from flow import cli
from photos import shared_data
from sqlalchemy import Engine, text

from geolocate.distributed.executor import open_executor
from geolocate.distributed.record import tls_dir
from geolocate.distributed.roots import cell_refs, open_set, search_cells, search_visits
from geolocate.distributed.search import search_all
from geolocate.distributed.site import Site, make_site
from geolocate.distributed.tls import client_security
from geolocate.distributed.worker import resident_report
from geolocate.errors import WorkerSetupError
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.flann import CorruptIndex, IndexNotPortable, LoadedIndex
from geolocate.query.match import MatchParams, candidates, correspondences, match_cell, verify


@pytest.fixture(scope="module")
def lund(module_db_url) -> Iterator[tuple[object, Path, Engine]]:  # type: ignore[no-untyped-def]
    """Lund's database photos ingested once (500 features each) for the whole module."""
    url = module_db_url
    data, engine = ingest_lund(url, "gldd-")
    try:
        yield url, data, engine
    finally:
        engine.dispose()
        shutil.rmtree(data, ignore_errors=True)


def _cluster() -> LocalCluster:
    return local_cluster()


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """A LocalCluster of two one-thread worker processes shared by the module."""
    cluster = _cluster()
    try:
        yield str(cluster.scheduler_address)
    finally:
        cluster.close()


def build(lund, *args: str) -> dict:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    result = cli(url, data, "index", "build", "-c", "lund", *args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)  # type: ignore[no-any-return]


def _chain(exc: BaseException | None) -> list[BaseException]:
    out = []
    while exc is not None and exc not in out:
        out.append(exc)
        exc = exc.__cause__ or exc.__context__
    return out


def query_desc() -> np.ndarray:
    root = shared_data() / "lund"
    photo = sorted((root / "images").glob("*"))[-1]
    for line in (root / "manifest.csv").read_text().splitlines():
        if line.endswith(",query"):
            photo = root / line.split(",")[0]
            break
    return extract(load_gray(photo).gray, 500)


@pytest.mark.slow
def test_a_dask_build_equals_a_local_build(lund, scheduler: str) -> None:  # type: ignore[no-untyped-def]
    _url, data, engine = lund
    for placement in ("ikdt", "dkdt"):
        local = build(lund, "--placement", placement, "--leaves", "3", "--fresh")
        dask = build(
            lund, "--placement", placement, "--leaves", "3", "--fresh", "--scheduler", scheduler
        )
        assert local["set_id"] != dask["set_id"]
        assert [b["status"] for b in dask["built"]] == ["built"] * 3
        # descriptors and rows are byte-identical; flann.idx holds node pointers (see README)
        assert [b["data_sha256"] for b in local["built"]] == [
            b["data_sha256"] for b in dask["built"]
        ]
        assert local["top_tree_sha256"] == dask["top_tree_sha256"]
        assert (placement == "dkdt") == (local["top_tree_sha256"] is not None)
        with engine.connect() as conn:
            rows = conn.execute(
                text(
                    "SELECT s.partition, p.manifest, s.share FROM partition_stats s "
                    "JOIN partitions p ON p.set_id = s.set_id AND p.partition = s.partition "
                    "WHERE s.set_id IN (:a, :b) ORDER BY s.set_id, s.partition"
                ),
                {"a": local["set_id"], "b": dask["set_id"]},
            ).all()
        assert len(rows) == 6 and abs(sum(float(r.share) for r in rows[:3]) - 1) < 1e-3
        for a, b in zip(rows[:3], rows[3:], strict=True):
            for name in ("desc.npy", "rows.npy"):
                assert a.manifest["files"][name] == b.manifest["files"][name]
        assert sum(b["n_features"] for b in local["built"]) == local["n_features"]
    # the same build again: nothing to do
    again = build(lund, "--placement", "dkdt", "--leaves", "3", "--scheduler", scheduler)
    assert again["built"] == [] and again["up_to_date"] == [0, 1, 2]
    assert again["set_id"] == dask["set_id"]
    assert data.is_dir()


@pytest.mark.slow
def test_search_on_the_cluster_equals_the_local_search(lund, scheduler: str) -> None:  # type: ignore[no-untyped-def]
    _url, data, engine = lund
    query = query_desc()
    site = make_site(data)
    for placement, m in (("ikdt", 3), ("dkdt", 4)):
        built = build(lund, "--placement", placement, "--leaves", str(m))
        opened = open_set(engine, data, built["set_id"])
        visits = opened.visits(query["desc"], 512, 12.8)
        loaded = {
            p: LoadedIndex(data / ref.path, ref.manifest)
            for p, ref in opened.refs.items()
            if ref.path and ref.manifest
        }
        local = search_all(loaded, query["desc"], visits, 4)
        with open_executor(None, 2, site) as pool:
            pooled = search_visits(pool, site, opened.refs, query["desc"], visits, 4)
        with open_executor(scheduler, 1, site) as executor:
            remote = search_visits(executor, site, opened.refs, query["desc"], visits, 4)
            # a loaded index can never be a task argument: Dask wraps our refusal
            with executor.client.as_current(), pytest.raises(TypeError) as caught:
                executor.client.submit(len, loaded[0]).result()
            assert any(isinstance(e, IndexNotPortable) for e in _chain(caught.value))
        for got in (pooled, remote):
            assert (got.db_key == local.db_key).all() and (got.rows == local.rows).all()
            assert np.array_equal(got.dist, local.dist)
        # the merged neighbours feed the matching steps unchanged
        params = MatchParams()
        corr, _stats = correspondences(query, remote.rows, remote.db_key, remote.dist, params)
        best = verify(query, corr, candidates(corr, params), params)
        assert best and best[0].inliers >= 20, placement


@pytest.mark.slow
def test_cells_built_and_searched_on_the_cluster(lund, scheduler: str) -> None:  # type: ignore[no-untyped-def]
    url, data, engine = lund
    made = cli(url, data, "cells", "build", "-c", "lund", "--n-max", "6")
    assert made.exit_code == 0, made.output
    local = build(lund, "--cells", "all")
    with engine.connect() as conn:
        before = dict(conn.execute(text("SELECT cell_id, manifest FROM cell_indexes")).all())
    dask = build(lund, "--cells", "all", "--scheduler", scheduler)
    assert sorted(r["cell_id"] for r in dask) == sorted(r["cell_id"] for r in local)
    with engine.connect() as conn:
        after = dict(conn.execute(text("SELECT cell_id, manifest FROM cell_indexes")).all())
    for cell, manifest in after.items():
        for name in ("desc.npy", "rows.npy"):
            assert manifest["files"][name] == before[cell]["files"][name]
    query = query_desc()
    refs = cell_refs(engine, sorted(after))
    site = make_site(data)
    with open_executor(scheduler, 1, site) as executor:
        hits = search_cells(executor, site, refs, query["desc"], 4)  # the indexes' budgets
    params = MatchParams()
    for ref in refs:
        index = LoadedIndex(data / str(ref.path), ref.manifest)  # type: ignore[arg-type]
        want, _ = match_cell(index, query, params)
        hit = hits[ref.owner_id]
        corr, _ = correspondences(query, hit.rows, hit.row_idx, hit.dist, params)
        got = verify(query, corr, candidates(corr, params), params)
        assert [(m.image_id, m.votes) for m in got] == [(m.image_id, m.votes) for m in want]


@pytest.mark.slow
def test_a_worker_killed_during_a_build(lund) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    undisturbed = build(lund, "--placement", "ikdt", "--leaves", "4")
    cluster = _cluster()
    client = Client(cluster, set_as_default=False)
    try:
        address = str(cluster.scheduler_address)
        outcome: dict[str, object] = {}

        def run() -> None:
            outcome["result"] = cli(
                url, data, "index", "build", "-c", "lund", "--placement", "ikdt", "--leaves",
                "4", "--trees", "64", "--fresh", "--scheduler", address, "--json",
            )  # fmt: skip

        worker = threading.Thread(target=run)
        worker.start()
        victim = None
        deadline = time.monotonic() + 120
        while victim is None and worker.is_alive() and time.monotonic() < deadline:
            for addr, keys in client.processing().items():
                if any(str(k).startswith("build_partition-") for k in keys):
                    victim = addr
                    break
            else:
                time.sleep(0.01)
        assert victim is not None, "no build task was seen running"
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)
        worker.join(300)
        result = outcome["result"]
        assert result.exit_code == 0, result.output  # type: ignore[attr-defined]
        report = json.loads(result.stdout)  # type: ignore[attr-defined]
        retried = [line for line in result.stderr.splitlines() if "re-run elsewhere" in line]  # type: ignore[attr-defined]
        assert retried and all(victim in line for line in retried)
        assert report["retries"] and all(r.startswith("partition ") for r in report["retries"])
        assert [b["data_sha256"] for b in report["built"]] == [
            b["data_sha256"] for b in undisturbed["built"]
        ]
        opened = open_set(_engine, data, report["set_id"])
        assert sorted(opened.refs) == [0, 1, 2, 3]
        folder = data / str(opened.refs[0].path)
        on_disk = sorted(p.name for p in folder.parent.glob("part-*"))
        assert on_disk == sorted(Path(str(r.path)).name for r in opened.refs.values())
        for ref in opened.refs.values():
            LoadedIndex(data / str(ref.path), ref.manifest).close()  # type: ignore[arg-type]
    finally:
        client.close()
        cluster.close()


def test_an_unreachable_scheduler_is_one_line_naming_it(lund, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    monkeypatch.setenv("GEOLOCATE_DASK_CONNECT_TIMEOUT_S", "2")
    args = ("index", "build", "-c", "lund", "--placement", "ikdt")
    result = cli(url, data, *args, "--scheduler", "tcp://127.0.0.1:9")
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and result.stdout == ""
    assert lines[0].startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:9")
    monkeypatch.setenv("GEOLOCATE_DASK_SCHEDULER", "tcp://127.0.0.1:9")
    result = cli(url, data, *args)
    assert result.exit_code == 1 and "tcp://127.0.0.1:9" in result.stderr
    result = cli(url, data, *args, "--scheduler", "cluster")
    assert result.exit_code == 1
    assert "no cluster was started from the data folder" in result.stderr


def test_a_worker_that_cannot_see_the_data_or_the_database(scheduler: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    site = make_site(tmp_path / "data")
    worker_re = r"worker tcp://127\.0\.0\.1:\d+"
    blind = Site(str(tmp_path / "gone"), site.data_id)
    with (
        pytest.raises(WorkerSetupError, match=worker_re + " cannot see the data folder .*gone"),
        open_executor(scheduler, 1, blind),
    ):
        pass
    with (
        pytest.raises(WorkerSetupError, match=worker_re + " sees another data folder at"),
        open_executor(scheduler, 1, Site(site.data_dir, "f" * 32)),
    ):
        pass
    far = make_site(site.path, "postgresql://geo:s3cret@127.0.0.1:9/geolocate")
    with (
        pytest.raises(
            WorkerSetupError, match=worker_re + " cannot reach the database at 127.0.0.1:9"
        ) as caught,
        open_executor(scheduler, 1, far, need_database=True),
    ):
        pass
    assert "s3cret" not in str(caught.value) and "(and 1 more workers)" in str(caught.value)
    with open_executor(scheduler, 1, site) as executor:  # the same site, seen: fine
        assert len(executor.workers()) == 2


@pytest.mark.slow
def test_damaged_partition_and_top_tree_are_refused_then_rebuilt(lund, scheduler: str) -> None:  # type: ignore[no-untyped-def]
    url, data, engine = lund
    first = build(lund, "--placement", "dkdt", "--leaves", "2", "--seed", "7", "--fresh")
    opened = open_set(engine, data, first["set_id"])
    desc_file = data / str(opened.refs[0].path) / "desc.npy"
    raw = bytearray(desc_file.read_bytes())
    raw[-1] ^= 1
    desc_file.write_bytes(bytes(raw))
    query = query_desc()
    site = make_site(data)
    visits = opened.visits(query["desc"], 256, 300.0)  # every leaf
    with (
        open_executor(scheduler, 1, site) as executor,
        pytest.raises(
            CorruptIndex, match=f"partition set {first['set_id']} partition 0 refused"
        ) as refused,
    ):
        search_visits(executor, site, opened.refs, query["desc"], visits, 4)
    # The remedy names the set's own placement and M: a plain `index build` says "up to date".
    remedy = "`geolocate index build -c lund --placement dkdt --leaves 2 --split median"
    assert f"rebuild it with {remedy} --skip" in str(refused.value)
    assert "--seed 7`" in str(refused.value)
    assert opened.row.top_tree_path is not None
    tree_file = data / opened.row.top_tree_path
    raw = bytearray(tree_file.read_bytes())
    raw[-2] ^= 1
    tree_file.write_bytes(bytes(raw))
    with pytest.raises(CorruptIndex, match=r"top tree .* does not match its checksum"):
        open_set(engine, data, first["set_id"])
    repaired = build(lund, "--placement", "dkdt", "--leaves", "2", "--seed", "7")
    assert repaired["set_id"] == first["set_id"]
    assert [(b["partition"], b["reason"][:7]) for b in repaired["built"]] == [(0, "damaged")]
    assert repaired["up_to_date"] == [1]
    assert any("top tree" in n and "rebuilt" in n for n in repaired["notes"])
    assert repaired["top_tree_sha256"] == first["top_tree_sha256"]
    assert repaired["built"][0]["data_sha256"] == first["built"][0]["data_sha256"]
    reopened = open_set(engine, data, first["set_id"])
    with open_executor(scheduler, 1, site) as executor:
        got = search_visits(executor, site, reopened.refs, query["desc"], visits, 4)
    assert (got.db_key >= 0).any()
    del url


@pytest.mark.slow
def test_cluster_start_status_stop_with_resident_indexes(lund) -> None:  # type: ignore[no-untyped-def]
    url, data, engine = lund
    started = cli(url, data, "cluster", "start", "-j", "2", "--json")
    assert started.exit_code == 0, started.output
    record = json.loads(started.stdout)
    try:
        assert record["address"].startswith("tls://127.0.0.1:") and record["n_workers"] == 2
        again = cli(url, data, "cluster", "start", "-j", "2")
        assert again.exit_code == 1 and "already running at " + record["address"] in again.stderr
        built = build(lund, "--placement", "ikdt", "--leaves", "3", "--scheduler", "cluster")
        status = json.loads(cli(url, data, "cluster", "status", "--json").stdout)
        assert [w["name"] for w in status["workers"]] == ["geolocate-0", "geolocate-1"]
        assert all(w["indexes"] == [] for w in status["workers"])
        opened = open_set(engine, data, built["set_id"])
        query = query_desc()
        site = make_site(data)
        with open_executor("cluster", 1, site) as executor:
            search_visits(
                executor, site, opened.refs, query["desc"], opened.visits(query["desc"], 96, 0), 4
            )
        status = json.loads(cli(url, data, "cluster", "status", "--json").stdout)
        resident = {i["index"]: i["bytes"] for w in status["workers"] for i in w["indexes"]}
        want = {
            f"partition set {built['set_id']} partition {p}": ref.manifest.files
            for p, ref in opened.refs.items()
            if ref.manifest
        }
        assert set(resident) == set(want)
        for label, files in want.items():
            assert resident[label] == sum(f["bytes"] for f in files.values())
        table = cli(url, data, "cluster", "status")
        assert table.exit_code == 0 and "geolocate-1" in table.stdout
    finally:
        stopped = cli(url, data, "cluster", "stop")
    assert stopped.exit_code == 0, stopped.output
    assert "stopped the cluster at " + record["address"] in stopped.stderr
    pids = [record["scheduler_pid"], *record["worker_pids"]]
    assert not [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]
    gone = cli(url, data, "cluster", "status")
    assert gone.exit_code == 1 and "no cluster was started" in gone.stderr


@pytest.mark.slow
def test_a_local_cluster_started_by_the_command(lund) -> None:  # type: ignore[no-untyped-def]
    built = build(lund, "--placement", "ikdt", "--leaves", "2", "--fresh", "--scheduler", "local:2")
    assert [b["status"] for b in built["built"]] == ["built", "built"]
    url, data, _engine = lund
    bad = cli(
        url, data, "index", "build", "-c", "lund", "--placement", "ikdt", "--scheduler", "local:0"
    )
    assert bad.exit_code == 2 and "expected local:N with N >= 1" in bad.stderr


@pytest.mark.slow
def test_the_scheduler_gone_mid_build_is_one_error_naming_it(lund, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from geolocate.distributed import cluster as local_cluster

    monkeypatch.setenv("GEOLOCATE_DASK_CONNECT_TIMEOUT_S", "3")  # how long the client retries
    url, data, _engine = lund
    record = local_cluster.start(data, 1)
    try:
        client = Client(
            record.address, set_as_default=False, security=client_security(tls_dir(data))
        )
        outcome: dict[str, object] = {}

        def run() -> None:
            outcome["result"] = cli(
                url, data, "index", "build", "-c", "lund", "--placement", "ikdt", "--leaves",
                "4", "--trees", "64", "--fresh", "--scheduler", record.address, "--json",
            )  # fmt: skip

        worker = threading.Thread(target=run)
        worker.start()
        deadline = time.monotonic() + 120
        while worker.is_alive() and time.monotonic() < deadline:
            if any(
                str(k).startswith("build_partition-")
                for keys in client.processing().values()
                for k in keys
            ):
                break
            time.sleep(0.01)
        client.close()
        os.kill(record.scheduler_pid, signal.SIGKILL)
        worker.join(300)
        result = outcome["result"]
        assert result.exit_code == 1, result.output  # type: ignore[attr-defined]
        assert result.stdout == ""  # type: ignore[attr-defined]
        last = result.stderr.strip().splitlines()[-1]  # type: ignore[attr-defined]
        assert last.startswith(f"error: lost the Dask scheduler at {record.address} after ")
        assert "of 4 tasks: the job is incomplete" in last
    finally:
        local_cluster.stop(data)


@pytest.mark.slow
def test_a_search_whose_worker_died_reloads_elsewhere(lund) -> None:  # type: ignore[no-untyped-def]
    _url, data, engine = lund
    built = build(lund, "--placement", "dkdt", "--leaves", "4")
    opened = open_set(engine, data, built["set_id"])
    query = query_desc()
    visits = opened.visits(query["desc"], 512, 12.8)
    site = make_site(data)
    cluster = _cluster()
    try:
        with open_executor(str(cluster.scheduler_address), 1, site) as executor:
            first = search_visits(executor, site, opened.refs, query["desc"], visits, 4)
            client = executor.client
            holders = {addr: r["indexes"] for addr, r in client.run(resident_report).items()}
            victim = next(addr for addr, held in holders.items() if held)
            os.kill(client.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)
            # the snapshot of workers still names the dead one: loose placement runs elsewhere
            again = search_visits(executor, site, opened.refs, query["desc"], visits, 4)
        assert (again.db_key == first.db_key).all() and np.array_equal(again.dist, first.dist)
    finally:
        cluster.close()
