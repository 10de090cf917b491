"""A full or read-only data folder, on real mounts (tmpfs, as root): one line naming the
folder and the remedy, nothing half-made in the catalogue, no claim the disk did not make.

Skipped where this machine cannot mount (not root, or no CAP_SYS_ADMIN)."""

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from flow import cli
from photos import shared_data
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL


def _mount(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True)  # fmt: skip
    return done.returncode == 0


def _unmount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 200 KiB filesystem: Lund's features (about 1 MiB) do not fit."""
    where = tmp_path / "small"
    if not _mount(where, "200k"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        yield where
    finally:
        _unmount(where)


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    where = tmp_path / "ro"
    if not _mount(where, "1m"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        (where / "features").mkdir()  # a data folder made earlier, now mounted read-only
        remount = ["mount", "-o", "remount,ro", str(where)]
        assert subprocess.run(remount, capture_output=True).returncode == 0
        yield where
    finally:
        _unmount(where)


def _count(engine: Engine, table: str) -> int:
    with engine.connect() as conn:
        return int(conn.execute(text(f"SELECT count(*) FROM {table}")).scalar_one())


def test_ingest_into_a_read_only_data_folder_is_one_line_and_stores_nothing(
    engine: Engine, db_url: URL, read_only: Path
) -> None:
    manifest = shared_data() / "lund" / "manifest.csv"
    result = cli(db_url, read_only, "ingest", str(manifest), "-c", "lund")
    assert result.exit_code == 1, result.output
    assert result.output == (
        f"error: {read_only / 'features'} is not writable (Read-only file system): make room "
        "or make it writable, or choose another data folder with --data-dir or "
        "GEOLOCATE_DATA_DIR\n"
    )
    assert _count(engine, "collections") == 0  # no empty collection left behind


def test_ingest_onto_a_full_disk_is_one_line_and_keeps_the_catalogue_whole(
    engine: Engine, db_url: URL, small_disk: Path
) -> None:
    manifest = shared_data() / "lund" / "manifest.csv"
    result = cli(db_url, small_disk, "ingest", str(manifest), "-c", "lund")
    assert result.exit_code == 1, result.output
    last = next(line for line in result.output.splitlines() if line.startswith("error:"))
    assert "Traceback" not in result.output
    assert last.startswith(f"error: {small_disk}/features/") and last.endswith(
        "No space left on device: free space on that filesystem (or choose another "
        "--data-dir), then re-run the command"
    ), last
    # Every stored image points into a shard that is whole on disk (no row without its file).
    with engine.connect() as conn:
        shards = conn.execute(text("SELECT path, n_bytes FROM feature_shards")).all()
    for path, size in shards:
        assert (small_disk / path).stat().st_size == size, path
    assert not list(small_disk.rglob("*.tmp"))  # the shard that did not fit is not left half


def test_deleting_a_collection_on_a_read_only_folder_claims_no_removal(
    engine: Engine, db_url: URL, tmp_path: Path
) -> None:
    data = tmp_path / "data"
    if not _mount(data, "8m"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        photos = shared_data() / "lund" / "images"
        ok = cli(db_url, data, "ingest", str(photos / "01.jpg"), str(photos / "02.jpg"), "-c", "l")
        assert ok.exit_code == 0, ok.output
        assert subprocess.run(["mount", "-o", "remount,ro", str(data)]).returncode == 0
        result = cli(db_url, data, "collections", "delete", "l", "--yes")
        assert result.exit_code == 0, result.output
        assert "files: none (0.0 MiB)" in result.output, result.output
        assert f"warning: {data}/features/collection-1 could not be removed" in result.output
        assert _count(engine, "images") == 0  # the rows went: nothing points at the files
    finally:
        _unmount(data)
