"""Queries on a real Dask LocalCluster over the real Lund photos: the cells placement
answers as the local engine does, IKdt and DKdt from the command line, a worker killed
between queries of a batch changes no answer, a missing partition set is one message."""

import json
import os
import shutil
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from clusters import ingest_lund, local_cluster
from distributed import LocalCluster
from flow import cli
from photos import shared_data
from sqlalchemy import Engine

from geolocate.distributed.worker import resident_report
from geolocate.errors import ClusterError
from geolocate.evaluate.metrics import metres
from geolocate.query.pipeline import Localizer, QueryOptions, QueryResult
from geolocate.query.searchers import SearchOptions
from geolocate.workspace import Workspace


@pytest.fixture(scope="module")
def lund(module_db_url) -> Iterator[tuple[object, Path, Engine]]:  # type: ignore[no-untyped-def]
    """Lund's database photos with cells (n_max 1: 8 or more, so the coarse index is built and
    searched first), cell indexes and IKdt/DKdt sets of 4 partitions."""
    url = module_db_url
    data, engine = ingest_lund(url, "gldq-")
    for args in (
        ("cells", "build", "-c", "lund", "--n-max", "1"),
        ("index", "build", "-c", "lund"),
        ("index", "build", "-c", "lund", "--placement", "ikdt", "-m", "4"),
        ("index", "build", "-c", "lund", "--placement", "dkdt", "-m", "4"),
    ):
        made = cli(url, data, *args)
        assert made.exit_code == 0, made.output
    try:
        yield url, data, engine
    finally:
        engine.dispose()
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster() -> Iterator[LocalCluster]:
    found = local_cluster()
    try:
        yield found
    finally:
        found.close()


def queries() -> list[tuple[Path, float, float]]:
    root = shared_data() / "lund"
    rows = [line.split(",") for line in (root / "manifest.csv").read_text().splitlines()[1:]]
    return [(root / r[0], float(r[1]), float(r[2])) for r in rows if r[-1] == "query"]


def answers(results: list[QueryResult]) -> list[tuple[object, ...]]:
    return [
        (
            tuple((r.image_id, r.inliers, r.votes) for r in res.ranked),
            res.estimate.lat,
            res.estimate.lon,
            res.estimate.confidence,
        )
        for res in results
    ]


def localize_all(ws: Workspace, search: SearchOptions) -> list[QueryResult]:
    with Localizer(ws, QueryOptions(search=search, threads=1)) as localizer:
        return [localizer.localize(photo) for photo, _, _ in queries()]


@pytest.mark.slow
def test_cells_on_the_cluster_answer_as_the_local_engine(lund, cluster) -> None:  # type: ignore[no-untyped-def]
    _url, data, engine = lund
    ws = Workspace(engine, data, "lund")
    local = localize_all(ws, SearchOptions())
    remote = localize_all(ws, SearchOptions(scheduler=str(cluster.scheduler_address)))
    assert answers(remote) == answers(local)
    assert all(r.traffic.bytes_shipped > 0 for r in remote)  # it did search on the workers
    # the coarse index first, then the cells of its best images: on the workers too
    assert all("coarse" in r.timings for r in local + remote)
    assert [r.cells for r in remote] == [r.cells for r in local]
    right = sum(
        metres(r.estimate.lat, r.estimate.lon, lat, lon) <= 80
        for r, (_, lat, lon) in zip(remote, queries(), strict=True)
        if r.estimate.lat is not None
    )
    assert right == len(queries())


@pytest.mark.slow
def test_ikdt_and_dkdt_from_the_command_line(lund, cluster) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    photo, lat, lon = queries()[0]
    copies = {}
    for placement in ("ikdt", "dkdt"):
        run = cli(
            url, data, "query", str(photo), "-c", "lund", "--placement", placement,
            "-m", "4", "--budget", "256", "--scheduler", str(cluster.scheduler_address),
            "--json", "--explain",
        )  # fmt: skip
        assert run.exit_code == 0, run.output
        body = json.loads(run.stdout)
        assert metres(body["estimate"]["lat"], body["estimate"]["lon"], lat, lon) <= 80
        search = body["explain"]["search"]
        assert search["placement"] == placement
        copies[placement] = search["feature_copies"]
        n = body["explain"]["features"]
        if placement == "ikdt":  # every feature to every partition
            assert search["feature_copies"] == 4 * n and search["leaves_per_feature"] == 4
        else:  # the leaves within S_t: at least one, here fewer than all
            assert n <= search["feature_copies"] < 4 * n
    assert copies["dkdt"] < copies["ikdt"]


def test_a_missing_partition_set_names_the_command(lund) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    photo, _, _ = queries()[0]
    run = cli(url, data, "query", str(photo), "-c", "lund", "--placement", "ikdt", "-m", "7")
    assert run.exit_code == 1, run.output
    assert "collection 'lund' has no ikdt partition set with 7 leaves" in run.output
    assert "geolocate index build" in run.output


@pytest.mark.slow
def test_a_worker_killed_between_queries_changes_no_answer(lund) -> None:  # type: ignore[no-untyped-def]
    _url, data, engine = lund
    ws = Workspace(engine, data, "lund")
    undisturbed = localize_all(ws, SearchOptions(placement="dkdt", leaves=4))
    own = local_cluster()
    try:
        search = SearchOptions(placement="dkdt", leaves=4, scheduler=str(own.scheduler_address))
        with Localizer(ws, QueryOptions(search=search, threads=1)) as localizer:
            photos = [photo for photo, _, _ in queries()]
            got = [localizer.localize(p) for p in photos[:3]]
            client = localizer.searcher.executor.client  # type: ignore[attr-defined]
            held = {a: r["indexes"] for a, r in client.run(resident_report).items()}
            victim = next(a for a, indexes in held.items() if indexes)
            os.kill(client.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)
            got += [localizer.localize(p) for p in photos[3:]]
    finally:
        own.close()
    assert answers(got) == answers(undisturbed)


@pytest.mark.slow
def test_the_scheduler_gone_between_queries_is_one_error_naming_it(lund) -> None:  # type: ignore[no-untyped-def]
    from geolocate.distributed import cluster as local_cluster

    _url, data, engine = lund
    ws = Workspace(engine, data, "lund")
    record = local_cluster.start(data, 1)
    try:
        search = SearchOptions(
            placement="ikdt", leaves=4, scheduler=record.address, connect_timeout_s=2.0
        )
        with Localizer(ws, QueryOptions(search=search, threads=1)) as localizer:
            photos = [photo for photo, _, _ in queries()]
            assert localizer.localize(photos[0]).ranked
            os.kill(record.scheduler_pid, signal.SIGKILL)
            with pytest.raises(ClusterError) as lost:
                localizer.localize(photos[1])
        assert str(lost.value).startswith(f"lost the Dask scheduler at {record.address}")
        assert "the job is incomplete" in str(lost.value)
    finally:
        local_cluster.stop(data)


@pytest.mark.slow
def test_schemes_compare_ikdt_with_dkdt(lund) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    manifest = str(shared_data() / "lund" / "manifest.csv")
    run = cli(
        url, data, "evaluate", "-c", "lund", "--queries", manifest,
        "--schemes", "ikdt:4,dkdt:2", "--json",
    )  # fmt: skip
    assert run.exit_code == 0, run.output
    body = json.loads(run.stdout)
    assert [r["scheme"] for r in body] == ["ikdt:4", "dkdt:2"]
    assert body[0]["set"]["set_label"].endswith("(ikdt, 4 trees)")
    assert body[1]["set"]["n_cells"] == 2  # dkdt:2 was built for the comparison
    assert "difference" in body[1]  # paired against the first, as the cell schemes are
    for r in body:  # Lund's queries are all answerable: every scheme finds them
        assert r["recall"]["1"] >= 0.9, r["scheme"]
    bad = cli(url, data, "evaluate", "-c", "lund", "--queries", manifest, "--schemes", "ikdt:0")
    assert bad.exit_code == 2
    assert "--schemes must be some of dynamic, fixed, single, ikdt:M, dkdt:M" in bad.output


def test_query_processes_cannot_share_a_cluster_each_would_start(lund) -> None:  # type: ignore[no-untyped-def]
    url, data, _engine = lund
    manifest = str(shared_data() / "lund" / "manifest.csv")
    run = cli(
        url, data, "evaluate", "-c", "lund", "--queries", manifest, "-j", "2",
        "--scheduler", "local:2",
    )  # fmt: skip
    assert run.exit_code == 2, run.output
    assert "error: --workers query processes cannot share a local:2 cluster" in run.output
    assert "(got 2)" in run.output
    assert "geolocate cluster start" in run.output
