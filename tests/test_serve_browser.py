"""The map page in a real browser: playwright drives Debian's chromium against a real server.

The app (:func:`geolocate.serve.app.create_app`) runs under uvicorn on a loopback socket in
a thread of this process, on a Lund world; the browser loads ``/``, gets a real photo
through the file input and waits for what a person would read. Chromium is an optional
test dependency (`apt-get install chromium`; never `playwright install`): without it the
tests are skipped. GEOLOCATE_SCREENSHOT_DIR, when set, receives copies of the screenshots.
"""

import base64
import io
import math
import os
import re
import shutil
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
import uvicorn
from fastapi import FastAPI, Response
from flow import metres
from pgtools import short_tmpdir
from photos import manifest, shared_data
from PIL import Image
from playwright.sync_api import Browser, sync_playwright
from serve_world import LUND, lund_world
from sqlalchemy.engine import URL

from geolocate.config import Settings
from geolocate.serve.app import create_app
from geolocate.serve.page import find_leaflet
from geolocate.serve.settings import ServeSettings

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.skipif(not CHROMIUM.is_file(), reason="chromium is not installed (optional)"),
    pytest.mark.skipif(find_leaflet() is None, reason="libjs-leaflet is not installed"),
]
WIDE, PHONE = {"width": 1280, "height": 800}, {"width": 390, "height": 844}
# Read at import: the autouse fixture clears GEOLOCATE_* variables before each test.
KEEP = os.environ.get("GEOLOCATE_SCREENSHOT_DIR")
ANSWER_S = 120  # the first query loads the indexes on a shared 2-core machine


@dataclass
class Served:
    url: str
    shots: Path


@contextmanager
def running(app: FastAPI) -> Iterator[str]:
    """``app`` under uvicorn on 127.0.0.1 (an ephemeral port) in a thread; its URL."""
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        for _ in range(600):
            if server.started or not thread.is_alive():
                break
            threading.Event().wait(0.1)
        assert server.started, "the server never started"
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()


@pytest.fixture(scope="module")
def lund(module_db_url: URL) -> Iterator[Settings]:
    data = short_tmpdir("gls-")
    try:
        yield lund_world(module_db_url, data)
    finally:
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture(scope="module")
def served(lund: Settings, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """The real app over the Lund world, without --tiles."""
    with running(create_app(ServeSettings(catalogue=lund, collections=[LUND]))) as url:
        yield Served(url, tmp_path_factory.mktemp("screenshots"))


def tile_server() -> tuple[FastAPI, list[str]]:
    """A basemap on loopback: one grey PNG for every tile; the tiles asked for."""
    buffer = io.BytesIO()
    Image.new("RGB", (256, 256), (200, 200, 190)).save(buffer, "PNG")
    png, asked = buffer.getvalue(), []
    tiles = FastAPI()

    @tiles.get("/{z}/{x}/{y}.png")
    def tile(z: int, x: int, y: int) -> Response:
        asked.append(f"{z}/{x}/{y}")
        return Response(png, media_type="image/png")

    return tiles, asked


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        try:
            yield chromium
        finally:
            chromium.close()


class Page:
    """One tab on the map page, collecting whatever the console says is wrong."""

    def __init__(self, browser: Browser, served: Served, viewport: dict[str, int]) -> None:
        self.served = served
        self.page = browser.new_page(viewport=viewport)  # type: ignore[arg-type]
        self.problems: list[str] = []
        self.page.on(
            "console",
            lambda m: m.type in ("error", "warning") and self.problems.append(m.text),
        )
        self.page.on("pageerror", lambda e: self.problems.append(str(e)))
        self.requested: list[str] = []
        self.page.on("request", lambda r: self.requested.append(r.url))
        self.page.goto(served.url + "/")
        # The collections are listed and the chosen one's cells are drawn.
        self.page.wait_for_function(
            "document.getElementById('status').textContent.includes('cells')"
        )

    def localize(self, photo: Path) -> None:
        self.page.set_input_files("#photo", str(photo))
        self.page.wait_for_selector("#answer:not([hidden])", timeout=ANSWER_S * 1000)

    def drop(self, photo: Path) -> None:
        """Drop ``photo`` on the drop target, as a file dragged from the desktop."""
        self.page.evaluate(
            """([name, b64]) => {
                const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
                const data = new DataTransfer();
                data.items.add(new File([bytes], name, { type: "image/jpeg" }));
                const target = document.getElementById("drop");
                for (const type of ["dragenter", "dragover", "drop"]) {
                    const init = { dataTransfer: data, bubbles: true };
                    target.dispatchEvent(new DragEvent(type, init));
                }
            }""",
            [photo.name, base64.b64encode(photo.read_bytes()).decode()],
        )
        self.page.wait_for_selector("#answer:not([hidden])", timeout=ANSWER_S * 1000)

    def shot(self, name: str, full_page: bool = False) -> Path:
        path = self.served.shots / name
        self.page.screenshot(path=str(path), full_page=full_page)
        if KEEP:  # for a person to look at
            Path(KEEP).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, Path(KEEP) / name)
        return path


def shown_position(page: Page) -> tuple[float, float]:
    text = page.page.inner_text("#where")
    found = re.fullmatch(r"\s*(-?\d+\.\d+), (-?\d+\.\d+)\s*", text)
    assert found, f"no position shown: {text!r}"
    return float(found[1]), float(found[2])


def test_a_lund_photo_is_placed_within_30_m(browser: Browser, served: Served) -> None:
    name = "02.jpg"
    truth = manifest(LUND)[name]
    page = Page(browser, served, WIDE)
    # What a keyboard reaches: real, labelled controls.
    assert page.page.get_by_label("Collection").input_value() == LUND
    assert page.page.get_by_label("Radius (m)").is_visible()
    assert page.page.get_by_role("button", name="Localize").is_disabled()  # no photo yet
    # No --tiles: nothing fetched from elsewhere, the vector layers over a scale bar.
    assert page.page.locator(".leaflet-control-scale").is_visible()
    assert page.page.locator(".leaflet-tile").count() == 0
    page.localize(shared_data() / LUND / "images" / name)
    page.shot("serve-page-wide.png")

    assert page.page.inner_text("#verdict") == "Estimated position"
    lat, lon = shown_position(page)
    assert metres(lat, lon, float(truth["lat"]), float(truth["lon"])) < 30
    assert re.search(r"Confidence \d\.\d\d", page.page.inner_text("#detail"))
    # The estimate and the ranked database photos are on the map; the best one's popup
    # shows its photo (a thumbnail the server made) and its inliers.
    assert page.page.locator(".est-icon").count() == 1
    hits = page.page.locator(".hit-icon")
    assert hits.count() >= 1
    page.page.locator("#results button").first.click()
    popup = page.page.locator(".match-popup")
    popup.wait_for()
    assert re.search(r"rank 1: \d+ inliers, \d+ votes", popup.inner_text())
    thumb = popup.locator("img").nth(1)
    thumb.wait_for()
    page.page.wait_for_function(
        "img => img.complete && img.naturalWidth > 0", arg=thumb.element_handle()
    )
    # The link gives the answer's JSON document.
    href = page.page.get_attribute("#json-link", "href")
    assert href and href.startswith("blob:")
    document = page.page.evaluate("url => fetch(url).then(r => r.json())", href)
    assert document["estimate"]["known"] is True
    assert document["results"][0]["rank"] == 1
    page.shot("serve-page-match.png")
    assert page.problems == []
    # Everything came from this server: no CDN, no tiles, nothing else on the network.
    elsewhere = [u for u in page.requested if not u.startswith((served.url, "blob:", "data:"))]
    assert elsewhere == []
    assert f"{served.url}/leaflet/leaflet.js" in page.requested


def test_every_control_is_reached_by_the_keyboard(browser: Browser, served: Served) -> None:
    page = Page(browser, served, WIDE)
    reached = []
    for _ in range(20):
        page.page.keyboard.press("Tab")
        reached.append(page.page.evaluate("document.activeElement.id"))
    assert {"collection", "photo", "radius", "prior-centre", "top-k", "map"} <= set(reached)
    # A prior without a mouse: the map's centre, from the keyboard.
    page.page.focus("#prior-centre")
    page.page.keyboard.press("Enter")
    assert page.page.inner_text("#prior-text").startswith("Prior: 55.69")
    assert page.page.is_enabled("#prior-clear")
    assert page.problems == []


def test_a_prior_set_on_the_map_goes_with_the_query(browser: Browser, served: Served) -> None:
    page = Page(browser, served, WIDE)
    map_box = page.page.locator("#map").bounding_box()
    assert map_box is not None
    page.page.mouse.click(map_box["x"] + map_box["width"] / 2, map_box["y"] + map_box["height"] / 2)
    page.page.get_by_label("Radius (m)").fill("250")
    assert re.fullmatch(r"Prior: 55\.69\d+, 13\.19\d+, 250 m", page.page.inner_text("#prior-text"))
    page.drop(shared_data() / LUND / "images" / "12.jpg")
    href = page.page.get_attribute("#json-link", "href")
    document = page.page.evaluate("url => fetch(url).then(r => r.json())", href)
    assert document["prior"] is not None and "250" in document["prior"]
    assert page.page.inner_text("#verdict") == "Estimated position"
    assert page.problems == []


def test_an_unrelated_place_is_not_in_the_database(browser: Browser, served: Served) -> None:
    brighton = sorted((shared_data() / "brighton" / "images").glob("*.JPG"))[0]
    page = Page(browser, served, PHONE)
    page.localize(brighton)
    assert page.page.inner_text("#verdict") == "Place not in the database"
    assert page.page.locator(".est-icon").count() == 0
    assert not page.page.locator("#where").is_visible()
    page.shot("serve-page-unknown-phone.png", full_page=True)
    assert page.problems == []


def test_a_file_that_is_no_photo_gets_the_servers_message(
    browser: Browser, served: Served, tmp_path: Path
) -> None:
    notes = tmp_path / "notes.jpg"
    notes.write_text("not a photo at all\n")
    page = Page(browser, served, WIDE)
    page.page.set_input_files("#photo", str(notes))
    status = page.page.locator("#status.error")
    status.wait_for(timeout=ANSWER_S * 1000)
    text = status.inner_text()
    assert text.startswith("notes.jpg: ") and "(request " in text, text
    assert not page.page.locator("#answer").is_visible()
    # The browser itself logs the refused request; nothing else may go wrong.
    assert [p for p in page.problems if "status of 415" not in p] == []


def test_the_page_fits_a_phone(browser: Browser, served: Served) -> None:
    page = Page(browser, served, PHONE)
    page.localize(shared_data() / LUND / "images" / "08.jpg")
    assert page.page.inner_text("#verdict") == "Estimated position"
    # Nothing wider than the screen: no sideways scrolling on a phone.
    width = page.page.evaluate("document.documentElement.scrollWidth")
    assert width <= PHONE["width"]
    assert page.page.locator("#map").bounding_box()["width"] == PHONE["width"]  # type: ignore[index]
    page.shot("serve-page-phone.png", full_page=True)
    assert page.problems == []


def test_with_tiles_the_basemap_comes_from_the_template(
    browser: Browser, lund: Settings, tmp_path_factory: pytest.TempPathFactory
) -> None:
    tiles, asked = tile_server()
    with running(tiles) as tile_url:
        template = tile_url + "/{z}/{x}/{y}.png"
        settings = ServeSettings(catalogue=lund, collections=[LUND], tiles=template)
        with running(create_app(settings)) as url:
            page = Page(browser, Served(url, tmp_path_factory.mktemp("tiled")), WIDE)
            page.page.locator(".leaflet-tile-loaded").first.wait_for()
            attribution = page.page.inner_text(".leaflet-control-attribution")
            assert f"Tiles: {tile_url.removeprefix('http://')}" in attribution
            assert page.problems == []
    # The map asked for the tile under Lund at the zoom it settled on.
    z = max(int(a.split("/")[0]) for a in asked)
    lat, lon = math.radians(55.6989), 13.1949
    x = int((lon + 180) / 360 * 2**z)
    y = int((1 - math.asinh(math.tan(lat)) / math.pi) / 2 * 2**z)
    assert z >= 15 and f"{z}/{x}/{y}" in asked
