"""Run the app: one root in this process, or R root processes behind one socket.

Each root is a uvicorn server over its own app (its own Localizer and resident indexes).
SIGTERM (or Ctrl+C) drains a root: requests in flight finish, new ones get 503, and when
none is left it shuts down and exits 0. With R roots this process binds the socket, starts
them (spawned: no state shared), waits until every one is ready, prints the URL, and on
SIGTERM passes the signal on and waits for them all to drain.
"""

import multiprocessing
import os
import signal
import socket
import sys
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import uvicorn

from geolocate.serve.runtime import Drain
from geolocate.serve.settings import ServeSettings

STARTUP_WAIT_S = 0.5
GRACE_S = 5  # past --timeout, a drain stops waiting for what never finishes


class RootServer(uvicorn.Server):
    """uvicorn's server, draining on SIGTERM instead of closing the socket at once."""

    def __init__(self, config: uvicorn.Config, drain: Drain, on_ready: Callable[[str], None]):
        super().__init__(config)
        self.drain, self.on_ready = drain, on_ready
        self.drain_deadline = float("inf")
        self.drain_limit_s: float = GRACE_S

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        # uvicorn records the signal and raises it again after shutdown (exit status -15):
        # a drained root exits 0 instead. A second Ctrl+C still forces the exit.
        if self.drain.draining and sig == signal.SIGINT:
            self.force_exit = self.should_exit = True
            return
        if not self.drain.draining:
            self.drain.draining = True
            self.drain_deadline = time.monotonic() + self.drain_limit_s
            print(f"note: root {os.getpid()} draining", file=sys.stderr, flush=True)

    async def on_tick(self, counter: int) -> bool:
        if self.drain.draining and (
            self.drain.in_flight == 0 or time.monotonic() > self.drain_deadline
        ):
            self.should_exit = True
        return await super().on_tick(counter)

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self.started and not self.should_exit:
            bound = self.servers[0].sockets[0].getsockname() if self.servers else None
            self.on_ready(f"{bound[0]}:{bound[1]}" if bound else "")


def uvicorn_config(app: Any, settings: ServeSettings) -> uvicorn.Config:
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        access_log=False,  # the app writes one line per request, with its request id
        timeout_graceful_shutdown=GRACE_S,
        server_header=False,
    )


def run_root(
    settings: ServeSettings, sock: socket.socket | None, on_ready: Callable[[str], None]
) -> int:
    """Serve until drained; the exit status (uvicorn's 3: the startup failed)."""
    from geolocate.serve.app import create_app

    drain = Drain()
    server = RootServer(uvicorn_config(create_app(settings, drain), settings), drain, on_ready)
    server.drain_limit_s = settings.timeout_s + GRACE_S
    try:
        server.run(sockets=[sock] if sock is not None else None)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def serve(settings: ServeSettings) -> int:
    """Serve ``settings.roots`` roots; print the URL on stdout once all are ready."""
    if settings.roots == 1:
        return run_root(settings, None, lambda bound: _ready(settings, bound))
    sock = uvicorn_config(None, settings).bind_socket()
    host, port = sock.getsockname()[:2]
    spawn = multiprocessing.get_context("spawn")
    ready: Any = spawn.Queue()
    roots = [
        spawn.Process(target=_child, args=(settings, sock, ready), name=f"geolocate-root-{i}")
        for i in range(settings.roots)
    ]
    stopping = False

    def stop(sig: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True
        for root in roots:
            if root.pid is not None and root.is_alive():
                os.kill(root.pid, signal.SIGTERM)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        for root in roots:
            root.start()
        started = 0
        while started < len(roots) and not stopping:
            if any(r.exitcode is not None for r in roots):  # one failed to start
                stop(signal.SIGTERM, None)
                break
            try:
                ready.get(timeout=STARTUP_WAIT_S)
                started += 1
            except Exception:  # queue.Empty: keep watching the roots
                continue
        if started == len(roots) and not stopping:
            _ready(settings, f"{host}:{port}")
        for root in roots:
            root.join()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        sock.close()
    codes = [r.exitcode for r in roots]
    return 0 if all(c == 0 for c in codes) else 1


def _child(settings: ServeSettings, sock: socket.socket, ready: Any) -> None:
    sys.exit(run_root(settings, sock, lambda _: ready.put(os.getpid())))


def _ready(settings: ServeSettings, bound: str) -> None:
    port = bound.rpartition(":")[2]
    url = settings.model_copy(update={"port": int(port) if port else settings.port}).url
    print(url, flush=True)
    served = ", ".join(settings.collections) or "every ready collection"
    print(
        f"note: serving {served} with {settings.roots} root(s); API docs at {url}/docs; "
        "SIGTERM or Ctrl+C drains and stops",
        file=sys.stderr,
        flush=True,
    )
