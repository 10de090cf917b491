"""A real `geolocate serve` process on loopback for the tests: started on a free port,
ready when /readyz answers 200, stopped (SIGTERM, then killed) whatever the test did."""

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx

from geolocate.config import Settings

GEOLOCATE = str(Path(sys.executable).parent / "geolocate")


@dataclass
class Served:
    process: subprocess.Popen[str]
    url: str
    stderr: list[str] = field(default_factory=list)

    def stop(self, timeout: float = 90) -> int:
        """SIGTERM, and the exit status once it has drained."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        return self.process.wait(timeout)


def _drain(stream: IO[str], into: list[str]) -> None:
    for line in stream:
        into.append(line)


@contextmanager
def serving(world: Settings, *args: str, ready_s: float = 120) -> Iterator[Served]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    argv = [GEOLOCATE, "--database-url", str(world.database_url), "--data-dir",
            str(world.data_dir), "serve", "--port", "0", *args]  # fmt: skip
    process = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    assert process.stdout is not None and process.stderr is not None
    served = Served(process, "")
    threading.Thread(target=_drain, args=(process.stderr, served.stderr), daemon=True).start()
    try:
        served.url = _first_line(process, ready_s)
        _wait_ready(served, ready_s)
        yield served
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _first_line(process: subprocess.Popen[str], timeout: float) -> str:
    found: list[str] = []
    assert process.stdout is not None
    reader = threading.Thread(target=lambda: found.append(process.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    reader.start()
    reader.join(timeout)
    line = found[0].strip() if found else ""
    assert line.startswith("http://127.0.0.1:"), (line, process.poll())
    return line


def _wait_ready(served: Served, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert served.process.poll() is None, "".join(served.stderr)
        try:
            if httpx.get(f"{served.url}/readyz", timeout=5).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{served.url} never became ready")
