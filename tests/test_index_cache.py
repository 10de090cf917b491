"""The index cache never closes an index that is being searched (issue 25, item 2).

Before: with cells larger than --memory-budget, ``IndexCache.get`` closed an index the
same query had loaded moments before, and the search then died with a segmentation fault
(exit 139) or ``FLANNException ... current index deleted``. Real FLANN indexes of real
SIFT features from the Lund photos; the end-to-end check runs ``geolocate query`` as a
subprocess, so a crash shows as its exit status.
"""

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from flow import prepared
from photos import photo
from sqlalchemy.engine import URL

from geolocate.database import make_engine
from geolocate.features.image import load_gray
from geolocate.features.sift import extract
from geolocate.index.cache import IndexCache, turns
from geolocate.index.flann import ROW_DTYPE, IndexParams, LoadedIndex, Manifest, build

GEOLOCATE = str(Path(sys.executable).with_name("geolocate"))
World = tuple[URL, Path, Path]  # catalogue, data folder, query photo


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, Manifest]]:
    """Three real FLANN index folders, one per Lund photo."""
    parent = tmp_path_factory.mktemp("indexes")
    out = []
    for n, name in enumerate(("01.jpg", "03.jpg", "05.jpg")):
        feats = extract(load_gray(photo("lund", name)).gray, 1500)
        rows = np.zeros(len(feats), ROW_DTYPE)
        rows["image_id"] = n
        for field in ("x", "y", "angle"):
            rows[field] = feats[field]
        out.append(build(parent, f"cell-{n}", feats["desc"], rows, IndexParams()))
    return out


@pytest.fixture(scope="module")
def probe() -> np.ndarray:
    return extract(load_gray(photo("lund", "02.jpg")).gray, 300)["desc"]


def loader(folder: Path, manifest: Manifest):  # type: ignore[no-untyped-def]
    return lambda: LoadedIndex(folder, manifest)


def reference(folders: list[tuple[Path, Manifest]], probe: np.ndarray) -> list[np.ndarray]:
    found = []
    for folder, manifest in folders:
        index = LoadedIndex(folder, manifest)
        found.append(index.search(probe, 2)[0])
        index.close()
    return found


def test_an_index_being_searched_survives_loads_past_the_budget(
    folders: list[tuple[Path, Manifest]], probe: np.ndarray
) -> None:
    expected = reference(folders, probe)
    one = LoadedIndex(*folders[0]).file_bytes
    cache = IndexCache(one + one // 2)  # room for one index between searches
    with cache.use(0, loader(*folders[0])) as first:
        with cache.use(1, loader(*folders[1])), cache.use(2, loader(*folders[2])) as third:
            # Three loaded, two over the budget: all three are in use, none is closed.
            assert len(cache) == 3 and cache.pinned() == 3
            assert np.array_equal(first.search(probe, 2)[0], expected[0])
            assert np.array_equal(third.search(probe, 2)[0], expected[2])
        # 1 and 2 were released over the budget: closed; 0 still in use.
        assert [key for key, _ in cache.items()] == [0]
        assert np.array_equal(first.search(probe, 2)[0], expected[0])
    # Released within the budget: kept for the next search.
    assert [key for key, _ in cache.items()] == [0]
    with cache.use(0, loader(*folders[0])) as again:
        assert np.array_equal(again.search(probe, 2)[0], expected[0])
    assert cache.loads == 3 and cache.hits == 1
    with cache.use(1, loader(*folders[1])):
        assert [key for key, _ in cache.items()] == [1]  # 0, unpinned, made room


def test_an_index_larger_than_the_budget_is_searched_then_closed(
    folders: list[tuple[Path, Manifest]], probe: np.ndarray
) -> None:
    expected = reference(folders, probe)
    cache = IndexCache(1)
    with cache.use(0, loader(*folders[0])) as index:
        assert np.array_equal(index.search(probe, 2)[0], expected[0])
    assert len(cache) == 0 and cache.resident_bytes == 0


def test_discarded_while_searched_is_closed_by_its_last_user(
    folders: list[tuple[Path, Manifest]], probe: np.ndarray
) -> None:
    expected = reference(folders, probe)
    cache = IndexCache(1 << 40)
    with cache.use(0, loader(*folders[0])) as index:
        cache.clear()
        assert len(cache) == 0
        assert np.array_equal(index.search(probe, 2)[0], expected[0])
    with pytest.raises(Exception, match="current index deleted"):
        index.search(probe, 2)


def test_threads_sharing_a_tiny_cache_all_find_their_neighbours(
    folders: list[tuple[Path, Manifest]], probe: np.ndarray
) -> None:
    """A server's requests (or a worker's tasks) share one cache smaller than one index."""
    expected = reference(folders, probe)
    cache = IndexCache(1)
    errors: list[BaseException] = []
    wrong: list[int] = []

    def searches(seed: int) -> None:
        order = np.random.default_rng(seed).integers(0, len(folders), 25)
        try:
            for key in order:
                with cache.use(int(key), loader(*folders[key])) as index:
                    if not np.array_equal(index.search(probe, 2)[0], expected[key]):
                        wrong.append(int(key))
        except BaseException as exc:  # reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=searches, args=(seed,)) for seed in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == [] and wrong == []
    assert len(cache) == 0 and cache.pinned() == 0
    assert cache.loads + cache.hits == 6 * 25


def test_turns_keep_each_within_the_budget() -> None:
    sizes = {"a": 5, "b": 4, "c": 3, "d": 9, "e": 1}
    assert turns(list(sizes), sizes.__getitem__, 9) == [["a", "b"], ["c"], ["d"], ["e"]]
    assert turns(list(sizes), sizes.__getitem__, 2) == [["a"], ["b"], ["c"], ["d"], ["e"]]
    assert turns(list(sizes), sizes.__getitem__, 100) == [list(sizes)]
    assert turns([], sizes.__getitem__, 9) == []


@pytest.fixture(scope="module")
def lund_world(module_db_url: URL, tmp_path_factory: pytest.TempPathFactory) -> World:
    """Lund ingested, split into cells of about 1 MB of index each, and indexed; the query
    photo (module scope: resolved before the tests' environment is cleared)."""
    data = tmp_path_factory.mktemp("lund")
    engine = make_engine(module_db_url)
    try:
        prepared(engine, module_db_url, data, "lund", n_max=4)
    finally:
        engine.dispose()
    return module_db_url, data, photo("lund", "02.jpg")


def query(world: World, *extra: str) -> dict:  # type: ignore[type-arg]
    db_url, data, query_photo = world
    done = subprocess.run(
        [
            GEOLOCATE,
            "--database-url",
            db_url.render_as_string(hide_password=False),
            "--data-dir",
            str(data),
            "query",
            str(query_photo),
            "-c",
            "lund",
            "--json",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-2000:]}"
    answer: dict = json.loads(done.stdout)  # type: ignore[type-arg]
    return answer


def test_a_query_over_the_memory_budget_answers_as_without_it(
    lund_world: World,
) -> None:
    """The probe's repro: `query lund/images/02.jpg -c lund --memory-budget 2` crashed."""
    unbudgeted = query(lund_world)
    assert len(unbudgeted["results"]) > 1
    for budget in ("2", "1"):  # two indexes a turn, then one (each over 0.9 MB)
        budgeted = query(lund_world, "--memory-budget", budget)
        assert [r["image_id"] for r in budgeted["results"]] == [
            r["image_id"] for r in unbudgeted["results"]
        ]
        assert budgeted["estimate"] == unbudgeted["estimate"]
