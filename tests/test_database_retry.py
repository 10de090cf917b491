"""A database that is still starting is waited for; a wrong password is not."""

import shutil
import socket
import threading
import time
from pathlib import Path

import pytest
from pgtools import short_tmpdir
from sqlalchemy.engine import make_url

from geolocate import database
from geolocate.config import Settings
from geolocate.database import connect
from geolocate.embedded import EmbeddedCluster
from geolocate.errors import DatabaseUnreachable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_refused_connection_is_retried_until_the_server_is_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(database, "CONNECT_RETRY_S", 30.0)  # a loaded machine starts slowly
    root = short_tmpdir("glr-")
    cluster = EmbeddedCluster(root, tcp_port=free_port())
    cluster.start()
    url = cluster.url()  # TCP on 127.0.0.1, with its password: what a container is given
    cluster.stop()
    later = threading.Timer(1.0, cluster.start)
    try:
        started = time.monotonic()
        later.start()
        engine = connect(Settings(database_url=url, data_dir=root / "data"))
        waited = time.monotonic() - started
        engine.dispose()
        assert waited >= 1.0  # it was refused at first, and asked again

        wrong = make_url(url).set(password="wrong").render_as_string(hide_password=False)
        started = time.monotonic()
        with pytest.raises(DatabaseUnreachable, match="password authentication failed"):
            connect(Settings(database_url=wrong, data_dir=root / "data"))
        assert time.monotonic() - started < 10  # not retried: it will not get better
    finally:
        later.join()
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


def test_the_refusal_says_how_long_it_waited(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(database, "CONNECT_RETRY_S", 0.5)
    with pytest.raises(DatabaseUnreachable, match=r"Connection refused, still after 0.5 s"):
        connect(Settings(database_url=f"postgresql://u:p@127.0.0.1:{free_port()}/db",
                         data_dir=Path("/tmp")))  # fmt: skip
