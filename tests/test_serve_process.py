"""`geolocate serve` as a user runs it: a real process on loopback over a Lund world.

It answers every Lund query photo as `geolocate query --json` does; SIGTERM lets the
requests in flight finish, refuses new ones with 503 and exits 0 (one root or two); and
its own OpenAPI, fuzzed by schemathesis (bounded, fixed seed), finds no 5xx and no
response that breaks the declared schema.
"""

import json
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from flow import cli
from hypothesis import HealthCheck, given, seed, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from serve_process import Served, serving
from serve_world import LUND, lund_world, query_photos
from sqlalchemy.engine import URL

from geolocate.config import Settings

TIMEOUT_S = 30


@pytest.fixture(scope="module")
def world(module_db_url: URL, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    return lund_world(module_db_url, tmp_path_factory.mktemp("serve-process"))


@pytest.fixture(scope="module")
def server(world: Settings) -> Iterator[Served]:
    with serving(world, "-c", LUND, "--warm", "--timeout", str(TIMEOUT_S)) as served:
        yield served


def post(url: str, photo: Path, **form: Any) -> httpx.Response:
    return httpx.post(
        f"{url}/v1/collections/{LUND}/localize",
        files={"photo": (photo.name, photo.read_bytes(), "image/jpeg")},
        data={k: str(v) for k, v in form.items()},
        timeout=120,
    )


def test_every_lund_query_is_answered_as_query_json_answers_it(
    server: Served, world: Settings, module_db_url: URL, tmp_path: Path
) -> None:
    photos = query_photos()
    listing = tmp_path / "photos.txt"
    listing.write_text("".join(f"{p}\n" for p in photos))
    done = cli(module_db_url, world.data_dir, "query", "--batch", str(listing), "-c", LUND,
               "--json", "-q")  # fmt: skip
    assert done.exit_code == 0, done.output
    local = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(local) == len(photos) == 14
    for photo, want in zip(photos, local, strict=True):
        got = post(server.url, photo)
        assert got.status_code == 200, got.text
        answer = got.json()
        assert [r["image_id"] for r in answer["results"]] == [
            r["image_id"] for r in want["results"]
        ], photo.name
        assert answer["estimate"] == want["estimate"], photo.name
        assert answer["photo"] == photo.name and want["photo"] == str(photo)
    log = "".join(server.stderr)
    assert "POST /v1/collections/lund/localize 200" in log and "Traceback" not in log


def test_the_api_keeps_its_own_openapi(server: Served) -> None:
    """Every operation, 20 examples each from a fixed seed: no 5xx, every status, media type
    and body as declared, none past --timeout."""
    checks = [not_a_server_error, status_code_conformance, content_type_conformance,
              response_schema_conformance]  # fmt: skip
    api = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    operations = [found.ok() for found in api.get_all_operations()]
    assert len(operations) == 8
    before = len(server.stderr)
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=20, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        @seed(35)
        def fuzz(case: Any) -> None:
            started = time.monotonic()
            case.call_and_validate(base_url=server.url, timeout=TIMEOUT_S + 10, checks=checks)
            assert time.monotonic() - started < TIMEOUT_S, case  # never past --timeout

        fuzz()
    time.sleep(0.5)  # the last request's log line
    assert len(server.stderr) - before > 8 * 10  # it ran: a log line per request
    assert "Traceback" not in "".join(server.stderr)


def _in_flight(
    url: str, photos: list[Path], answers: list[httpx.Response]
) -> list[threading.Thread]:
    threads = [threading.Thread(target=lambda p=p: answers.append(post(url, p))) for p in photos]
    for thread in threads:
        thread.start()
    return threads


def test_sigterm_lets_requests_in_flight_finish_and_exits_0(world: Settings) -> None:
    photos = query_photos()[:3]
    with serving(world, "-c", LUND) as served:
        answers: list[httpx.Response] = []
        threads = _in_flight(served.url, photos, answers)
        deadline = time.monotonic() + 60
        while httpx.get(f"{served.url}/readyz", timeout=5).json()["queued"] < len(photos):
            assert time.monotonic() < deadline, "the queries never all reached the queue"
            time.sleep(0.02)
        served.process.send_signal(signal.SIGTERM)
        time.sleep(0.2)
        refused = httpx.get(f"{served.url}/v1/collections", timeout=10)
        for thread in threads:
            thread.join(120)
        assert served.process.wait(60) == 0, "".join(served.stderr)
    assert refused.status_code == 503 and refused.headers["retry-after"]
    assert refused.json()["detail"].startswith("the server is shutting down")
    assert sorted(a.status_code for a in answers) == [200, 200, 200]
    assert all(a.json()["results"] for a in answers)
    assert served.process.stdout is not None and served.process.stdout.read() == ""  # the URL only


def test_two_roots_share_one_port_and_drain_together(world: Settings) -> None:
    photo = query_photos()[0]
    with serving(world, "-c", LUND, "-j", "2") as served:
        answers: list[httpx.Response] = []
        threads = _in_flight(served.url, [photo, photo], answers)
        time.sleep(0.3)
        served.process.send_signal(signal.SIGTERM)
        for thread in threads:
            thread.join(120)
        assert served.process.wait(60) == 0, "".join(served.stderr)
    assert {a.status_code for a in answers} <= {200, 503} and answers
    log = "".join(served.stderr)
    assert log.count("draining") == 2 and "Traceback" not in log


def test_what_cannot_be_served_is_one_line_before_any_server(
    world: Settings, module_db_url: URL
) -> None:
    unknown = cli(module_db_url, world.data_dir, "serve", "-c", "nope")
    assert unknown.exit_code == 1
    assert unknown.output == "error: collection 'nope' does not exist (known: lund)\n"
    open_to_all = cli(module_db_url, world.data_dir, "serve", "--host", "0.0.0.0")
    assert open_to_all.exit_code == 2
    assert open_to_all.output.startswith(
        "error: --host 0.0.0.0 listens beyond this machine: give --api-token TOKEN"
    )
