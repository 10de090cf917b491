"""The HTTP API's contract on a real Lund world (PostGIS, SIFT, FLANN), through FastAPI's
TestClient: every status code the API promises, problem+json bodies carrying the command
line's own messages, request ids, and one answer schema shared with `query --json`."""

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from flow import cli, metres
from photos import bomb, manifest, truncated
from PIL import Image
from serve_world import LUND, lund_world, query_photos
from sqlalchemy import text
from sqlalchemy.engine import URL

from geolocate.config import Settings
from geolocate.database import make_engine
from geolocate.query.answer import Answer
from geolocate.query.result import QueryOptions
from geolocate.query.searchers import SearchOptions
from geolocate.serve.app import create_app
from geolocate.serve.settings import ServeSettings

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def world(module_db_url: URL, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    settings = lund_world(module_db_url, tmp_path_factory.mktemp("serve-data"))
    engine = make_engine(module_db_url)
    with engine.begin() as conn:  # a collection with nothing in it yet: not ready
        conn.execute(text("INSERT INTO collections (name, srid) VALUES ('empty', 32633)"))
    engine.dispose()
    return settings


def client_of(world: Settings, **overrides: Any) -> TestClient:
    return TestClient(create_app(ServeSettings(catalogue=world, **overrides)))


@pytest.fixture(scope="module")
def client(world: Settings) -> Iterator[TestClient]:
    with client_of(world) as c:
        yield c


def upload(path: Path, name: str | None = None, **form: Any) -> dict[str, Any]:
    return {
        "files": {"photo": (name or path.name, path.read_bytes(), "image/jpeg")},
        "data": {k: str(v) for k, v in form.items()},
    }


def assert_problem(response: Any, status: int, detail: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == PROBLEM
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["request_id"] == response.headers["x-request-id"]
    assert "Traceback" not in response.text
    if detail is not None:
        assert body["detail"] == detail
    return body


def localize(client: TestClient, name: str = LUND) -> str:
    return f"/v1/collections/{name}/localize"


def test_a_photo_is_answered_as_query_json_answers_it(
    client: TestClient, world: Settings, module_db_url: URL
) -> None:
    photo = query_photos()[0]
    truth = manifest(LUND)[photo.name]
    got = client.post(localize(client), **upload(photo, top_k=5, explain="true"))
    assert got.status_code == 200, got.text
    api = Answer.model_validate(got.json())  # the declared schema, extra fields forbidden
    done = cli(module_db_url, world.data_dir, "query", str(photo), "-c", LUND, "-k", "5",
               "--json", "--explain")  # fmt: skip
    assert done.exit_code == 0, done.output
    local = Answer.model_validate(json.loads(done.stdout))
    assert api.photo == photo.name and local.photo == str(photo)
    assert [r.image_id for r in api.results] == [r.image_id for r in local.results]
    assert len(api.results) == 5 and api.estimate == local.estimate and api.estimate.known
    assert metres(api.estimate.lat, api.estimate.lon, float(truth["lat"]),  # type: ignore[arg-type]
                  float(truth["lon"])) <= 30  # fmt: skip
    assert api.explain is not None and api.explain["cells_searched"]
    plain = client.post(localize(client), **upload(photo)).json()
    assert "explain" not in plain and len(plain["results"]) <= 10


def test_a_prior_in_each_of_the_command_lines_forms(client: TestClient) -> None:
    photo = query_photos()[0]
    lat, lon = (float(manifest(LUND)[photo.name][k]) for k in ("lat", "lon"))
    box = f"{lon - 0.0005},{lat - 0.0003},{lon + 0.0005},{lat + 0.0003}"
    ring = [[lon - 0.001, lat - 0.001], [lon + 0.001, lat - 0.001], [lon + 0.001, lat + 0.001],
            [lon - 0.001, lat - 0.001]]  # fmt: skip
    polygon = json.dumps({"type": "Polygon", "coordinates": [ring]})
    for prior, described in ((f"{lat},{lon},50", "within 50 m"), (box, "box "),
                             (polygon, "GeoJSON")):  # fmt: skip
        got = client.post(localize(client), **upload(photo, prior=prior))
        assert got.status_code == 200, got.text
        assert got.json()["prior"].startswith(described)
        assert got.json()["results"]
    far = client.post(localize(client), **upload(photo, prior="48.85,2.35,1000")).json()
    assert not far["estimate"]["known"] and "covers no cell" in " ".join(far["notes"])
    exif = client.post(localize(client), **upload(photo, prior_exif=100)).json()
    assert exif["prior"].startswith("within 100 m of ")


def test_bad_priors_and_options_are_400_with_the_command_lines_message(
    client: TestClient,
) -> None:
    photo = query_photos()[0]
    assert_problem(
        client.post(localize(client), **upload(photo, prior="13.19,55.70")),
        400,
        "prior '13.19,55.70' is not of the form LAT,LON,RADIUS_M (e.g. 55.698,13.195,500)",
    )
    body = assert_problem(client.post(localize(client), **upload(photo, prior='{"type":1')), 400)
    assert body["detail"].startswith("prior: not readable GeoJSON")
    assert_problem(client.post(localize(client), **upload(photo, top_k=0)), 400)
    both = client.post(localize(client), **upload(photo, prior="55.7,13.19,50", prior_exif=9))
    assert_problem(both, 400, "prior_exif cannot be given with prior: give one (got 9.0)")
    missing = client.post(localize(client), data={"top_k": "3"})
    assert_problem(missing, 400, "photo: Field required")
    assert_problem(client.get("/v1/collections/lund/cells?bbox=1,2,3"), 400)


def test_unknown_things_are_404(client: TestClient) -> None:
    photo = query_photos()[0]
    line = "collection 'nope' does not exist (known: empty, lund)"
    assert_problem(client.post(localize(client, "nope"), **upload(photo)), 404, line)
    assert_problem(client.get("/v1/collections/nope"), 404, line)
    assert_problem(client.get("/v1/collections/nope/cells"), 404, line)
    assert_problem(client.get("/v1/collections/lund/images/99999/thumbnail"), 404,
                   "collection 'lund' has no image 99999")  # fmt: skip
    assert_problem(client.get("/v1/nothing"), 404)


def test_a_collection_not_ready_says_what_to_run(client: TestClient) -> None:
    got = client.post(localize(client, "empty"), **upload(query_photos()[0]))
    body = assert_problem(got, 409)
    assert "collection 'empty' has no features yet" in body["detail"]
    assert_problem(client.get("/v1/collections/empty/cells"), 409,
                   "collection 'empty' has no cells yet: run `geolocate cells build -c empty` "
                   "first")  # fmt: skip


def test_photos_the_server_refuses(client: TestClient, world: Settings, tmp_path: Path) -> None:
    text_file = tmp_path / "notes.txt"
    text_file.write_text("not a photo")
    assert_problem(client.post(localize(client), **upload(text_file)), 415,
                   "notes.txt: not an image Pillow can read")  # fmt: skip
    blank = tmp_path / "blank.png"
    Image.new("L", (640, 480), 128).save(blank)
    assert_problem(client.post(localize(client), **upload(blank)), 422,
                   "blank.png: SIFT finds no features in it")  # fmt: skip
    half = truncated(query_photos()[0], tmp_path / "half.jpg")
    body = assert_problem(client.post(localize(client), **upload(half)), 422)
    assert body["detail"].startswith("half.jpg: image data is truncated")
    huge = bomb(tmp_path / "bomb.png")
    body = assert_problem(client.post(localize(client), **upload(huge)), 413)
    assert body["detail"].startswith("bomb.png: 12000x12000 = 144 MP exceeds the 120 MP limit")
    # The file name is the upload's last part: never a path on the server.
    sneaky = client.post(localize(client), **upload(text_file, name="../../etc/passwd"))
    assert_problem(sneaky, 415, "passwd: not an image Pillow can read")


def test_an_upload_over_max_bytes_is_413(world: Settings) -> None:
    photo = query_photos()[0]
    with client_of(world, max_bytes=10_000) as small:
        body = assert_problem(small.post(localize(small), **upload(photo)), 413)
    assert "--max-bytes" in body["detail"]


def test_a_full_queue_is_503_with_retry_after_and_a_slow_query_504(world: Settings) -> None:
    photo = query_photos()[0]
    with client_of(world, max_queue=1) as busy:
        first: list[Any] = []
        running = threading.Thread(
            target=lambda: first.append(busy.post(localize(busy), **upload(photo)))
        )
        running.start()
        deadline = time.monotonic() + 30
        while busy.app.state.runtime.queue.held == 0:  # type: ignore[attr-defined]
            assert time.monotonic() < deadline
            time.sleep(0.005)
        refused = busy.post(localize(busy), **upload(photo))
        running.join()
    body = assert_problem(refused, 503)
    assert body["detail"].startswith("the server is busy: 1 queries are queued")
    assert int(refused.headers["retry-after"]) >= 1
    assert first[0].status_code == 200
    with client_of(world, timeout_s=0.05) as slow:
        assert_problem(slow.post(localize(slow), **upload(photo)), 504,
                       "the query took longer than the server's --timeout of 0.05 s")  # fmt: skip


def test_a_token_guards_everything_but_healthz(world: Settings) -> None:
    with client_of(world, host="0.0.0.0", api_token="s3cret") as guarded:
        assert guarded.get("/healthz").status_code == 200
        for path in ("/readyz", "/v1/collections", "/openapi.json", "/docs"):
            refused = guarded.get(path)
            assert_problem(refused, 401)
            assert refused.headers["www-authenticate"] == "Bearer"
            assert guarded.get(path, headers={"Authorization": "Bearer wrong"}).status_code == 401
            assert guarded.get(path, headers={"Authorization": "Bearer s3cret"}).status_code == 200
    with pytest.raises(Exception, match="listens beyond this machine: give --api-token"):
        ServeSettings(catalogue=world, host="0.0.0.0")


def test_collections_stats_cells_and_thumbnails(client: TestClient, world: Settings) -> None:
    listed = client.get("/v1/collections").json()
    lund = next(c for c in listed if c["name"] == LUND)
    assert lund["served"] and lund["n_images"] == 15 and lund["n_cells"] > 1
    assert not next(c for c in listed if c["name"] == "empty")["served"]
    one = client.get("/v1/collections/lund").json()
    assert one["collection"]["name"] == LUND and one["cells"]["n_cells"] == lund["n_cells"]
    cells = client.get("/v1/collections/lund/cells")
    assert cells.headers["content-type"] == "application/geo+json"
    features = cells.json()["features"]
    assert len(features) == lund["n_cells"] and features[0]["geometry"]["type"] == "Polygon"
    w, s, e, n = lund["extent_wgs84"]
    inside = client.get(f"/v1/collections/lund/cells?bbox={w},{s},{e},{n}").json()["features"]
    away = client.get("/v1/collections/lund/cells?bbox=2.3,48.8,2.4,48.9").json()["features"]
    assert len(inside) == len(features) and away == []
    image_id = client.post(localize(client), **upload(query_photos()[0])).json()["results"][0][
        "image_id"
    ]
    thumb = client.get(f"/v1/collections/lund/images/{image_id}/thumbnail")
    assert thumb.status_code == 200 and thumb.headers["content-type"] == "image/jpeg"
    cached = list((world.data_dir / "thumbnails").rglob("*.jpg"))
    assert len(cached) == 1
    with Image.open(cached[0]) as img:
        assert max(img.size) == 320
    again = client.get(f"/v1/collections/lund/images/{image_id}/thumbnail")
    assert again.content == thumb.content
    assert list((world.data_dir / "thumbnails").rglob("*.jpg")) == cached


def test_health_ready_config_docs_and_request_ids(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and ready["collections"] == [LUND]
    config = client.get("/v1/config").json()
    assert config["collections"] == [LUND] and config["tiles"] is None and not config["auth"]
    assert "/v1/collections/{name}/localize" in client.get("/openapi.json").json()["paths"]
    assert client.get("/docs").status_code == 200
    mine = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert mine.headers["x-request-id"] == "abc-123"
    odd = client.get("/healthz", headers={"X-Request-ID": "no spaces/allowed"})
    assert odd.headers["x-request-id"] != "no spaces/allowed"
    secret = str(client.app.state.settings.catalogue.database_url)  # type: ignore[attr-defined]
    for path in ("/readyz", "/v1/config", "/v1/collections", "/v1/collections/lund"):
        assert secret not in client.get(path).text


def test_with_a_scheduler_the_workers_search_and_the_answer_is_the_same(
    client: TestClient, world: Settings
) -> None:
    photo = query_photos()[1]
    here = client.post(localize(client), **upload(photo)).json()
    on_cluster = QueryOptions(search=SearchOptions(scheduler="local:1"))
    with client_of(world, query=on_cluster) as clustered:
        assert clustered.get("/readyz").json()["status"] == "ready"  # its worker has joined
        there = clustered.post(localize(clustered), **upload(photo, explain="true")).json()
        assert "scheduler" not in json.dumps(clustered.get("/v1/config").json())
    assert [r["image_id"] for r in there["results"]] == [r["image_id"] for r in here["results"]]
    assert there["estimate"] == here["estimate"]
    assert there["explain"]["search"]["placement"] == "cells"


def test_with_ogc_the_gis_layers_are_served_under_ogc_behind_the_token(world: Settings) -> None:
    """`serve --ogc`: one app — tipg's OGC API - Features at /ogc, guarded like the rest."""
    with client_of(world, host="0.0.0.0", api_token="s3cret", ogc=True) as guarded:
        assert_problem(guarded.get("/ogc/collections"), 401)
        auth = {"Authorization": "Bearer s3cret"}
        listed = guarded.get("/ogc/collections", headers=auth)
        assert listed.status_code == 200, listed.text
        ids = {c["id"] for c in listed.json()["collections"]}
        assert {"gis.cells", "gis.images"} <= ids
        items = guarded.get("/ogc/collections/gis.cells/items?collection=lund", headers=auth)
        assert items.status_code == 200, items.text
        features = items.json()["features"]
        cells = guarded.get("/v1/collections/lund/cells", headers=auth).json()["features"]
        assert len(features) == len(cells) > 1 and features[0]["geometry"]["type"] == "Polygon"
        links = [link["href"] for link in items.json()["links"]]
        assert all("/ogc/" in href for href in links), links  # tipg knows where it is mounted
