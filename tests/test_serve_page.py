"""The map page's router: the page, its files, Leaflet's folder, and the page without it."""

from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from geolocate.serve.page import DEBIAN_LEAFLET, find_leaflet, mount_page


def client(**kwargs: object) -> TestClient:
    app = FastAPI()
    mount_page(app, **kwargs)  # type: ignore[arg-type]
    return TestClient(app)


def npm_layout(root: Path) -> Path:
    """A folder shaped as an npm install of leaflet: the files under ``dist/``."""
    dist = root / "leaflet" / "dist"
    (dist / "images").mkdir(parents=True)
    (dist / "leaflet.js").write_text("/* the library */\n")
    (dist / "leaflet.css").write_text(".leaflet-container {}\n")
    (dist / "images" / "layers.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    return root / "leaflet"


def test_the_page_its_files_and_leaflet_are_served(tmp_path: Path) -> None:
    web = client(leaflet=npm_layout(tmp_path))  # the package root: its dist/ is used
    page = web.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert '<script src="/leaflet/leaflet.js"></script>' in page.text
    assert '<script type="module" src="/static/app.js"></script>' in page.text
    assert 'name="geolocate-tiles"' not in page.text  # no basemap unless asked
    assert web.get("/leaflet/leaflet.js").text == "/* the library */\n"
    assert web.get("/leaflet/images/layers.png").status_code == 200
    script = web.get("/static/app.js")
    assert script.status_code == 200 and "/v1/collections" in script.text
    for name in ("dom.js", "answer.js"):  # the modules app.js imports
        module = web.get(f"/static/{name}")
        assert module.status_code == 200, name
        # A module script is refused unless it is served as JavaScript.
        kind = module.headers["content-type"].split(";")[0]
        assert kind in ("text/javascript", "application/javascript"), name
    assert web.get("/static/app.css").status_code == 200
    # Only the static folder is served: not the module beside it.
    assert web.get("/static/../page.py").status_code == 404
    assert web.get("/static/%2e%2e/page.py").status_code == 404


def test_without_leaflet_the_page_says_what_to_install(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    web = client(leaflet=tmp_path / "empty")
    page = web.get("/")
    assert page.status_code == 200
    assert "apt install libjs-leaflet" in page.text
    assert "npm install leaflet" in page.text and "GEOLOCATE_LEAFLET_DIR" in page.text
    assert str(tmp_path / "empty") in page.text
    assert "/leaflet/leaflet.js" not in page.text
    assert web.get("/leaflet/leaflet.js").status_code == 404


def test_a_tile_template_reaches_the_page_escaped(tmp_path: Path) -> None:
    template = 'https://tiles.example/{z}/{x}/{y}.png?key=a&style="x"'
    page = client(leaflet=npm_layout(tmp_path), tiles=template).get("/").text
    assert (
        '<meta name="geolocate-tiles" '
        'content="https://tiles.example/{z}/{x}/{y}.png?key=a&amp;style=&quot;x&quot;">'
    ) in page


def test_a_folder_without_both_files_is_no_leaflet(tmp_path: Path) -> None:
    folder = npm_layout(tmp_path) / "dist"
    (folder / "leaflet.css").unlink()
    assert find_leaflet(folder) is None
    assert find_leaflet(folder.parent) is None


@pytest.mark.skipif(
    not (DEBIAN_LEAFLET / "leaflet.js").is_file(), reason="libjs-leaflet is not installed"
)
def test_debian_leaflet_is_the_default() -> None:
    assert find_leaflet(None) == DEBIAN_LEAFLET
    web = client()
    assert web.get("/leaflet/leaflet.css").status_code == 200
    assert "/leaflet/leaflet.js" in web.get("/").text
