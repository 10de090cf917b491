"""The data folder and what geolocate writes into it are private to the user."""

import grp
import os
import shutil
import stat
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from flow import cli
from photos import copy_photos
from sqlalchemy.engine import URL

from geolocate.embedded import SERVER_ACCOUNT, EmbeddedCluster

AS_ROOT = os.geteuid() == 0


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def readable_by_nobody(path: Path) -> bool:
    """Whether another, unprivileged account can read ``path`` (needs root to ask)."""
    argv = ["runuser", "-u", "nobody", "--", "cat", str(path)]
    return subprocess.run(argv, capture_output=True).returncode == 0


@pytest.fixture
def parent() -> Iterator[Path]:
    """A folder anyone may enter (as /var/lib is), to create data folders in."""
    root = Path(tempfile.mkdtemp(prefix="glp-", dir="/tmp"))
    root.chmod(0o755)
    try:
        yield root
    finally:
        EmbeddedCluster(root / "data").stop()
        shutil.rmtree(root, ignore_errors=True)


def test_new_embedded_data_dir_is_private(parent: Path) -> None:
    data = parent / "data"
    result = cli_embedded(data, "db", "status")
    assert result.exit_code == 0, result.output
    if AS_ROOT:  # the server runs as postgres and must reach pg/ inside
        assert mode(data) == 0o750
        assert grp.getgrgid(data.stat().st_gid).gr_name == SERVER_ACCOUNT
    else:
        assert mode(data) == 0o700
    for name in ("features", "indexes", "evaluations", "pg"):
        assert mode(data / name) == 0o700, name


def cli_embedded(data: Path, *args: str):  # type: ignore[no-untyped-def]
    from flow import runner

    from geolocate.cli import app

    return runner.invoke(app, ["--data-dir", str(data), *args])


@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing 0755"])
def test_features_are_not_readable_by_others(
    existing: bool, db_url: URL, parent: Path, tmp_path: Path
) -> None:
    data = parent / "data"
    if existing:
        data.mkdir(mode=0o755)
        data.chmod(0o755)
    copy_photos("lund", tmp_path / "photos", ["01.jpg", "02.jpg"])
    result = cli(db_url, data, "ingest", str(tmp_path / "photos"), "-c", "lund", "-q")
    assert result.exit_code == 0, result.output
    assert mode(data) == (0o755 if existing else 0o700)  # a chosen folder is left alone
    assert mode(data / "features") == 0o700
    (shard,) = (data / "features").glob("collection-*/*.npy")
    if AS_ROOT:
        control = parent / "public.txt"  # the probe itself can see a readable file
        control.write_text("x")
        control.chmod(0o644)
        assert readable_by_nobody(control)
        assert not readable_by_nobody(shard)
