"""The map page at ``/``: static files in the package, Leaflet from the system.

Leaflet is another project's code, so it is never copied into this one: it comes from
Debian's ``libjs-leaflet`` (``/usr/share/javascript/leaflet``) or from an npm install of
``leaflet`` named by ``GEOLOCATE_LEAFLET_DIR``. Without it ``/`` says what to install and
the API goes on working. Nothing is fetched from elsewhere at run time: basemap tiles
appear only when the server is given an XYZ template (``--tiles``).
"""

import html
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

DEBIAN_LEAFLET = Path("/usr/share/javascript/leaflet")
NEEDED = ("leaflet.js", "leaflet.css")

STATIC = Path(__file__).with_name("static")  # installed beside this module (package-data)


def find_leaflet(given: str | Path | None = None) -> Path | None:
    """The folder that holds leaflet.js and leaflet.css, or None when there is none.

    ``given`` (the server's ``GEOLOCATE_LEAFLET_DIR``) replaces Debian's folder; an npm
    package's root is accepted for its ``dist/``.
    """
    chosen = Path(given).expanduser() if given else None
    for folder in [chosen, chosen / "dist"] if chosen else [DEBIAN_LEAFLET]:
        if all((folder / name).is_file() for name in NEEDED):
            return folder
    return None


MISSING = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>geolocate: Leaflet missing</title>
<meta name="viewport" content="width=device-width, initial-scale=1"></head>
<body style="font-family: sans-serif; max-width: 40em; margin: 2em auto; padding: 0 1em">
<h1>The map page needs Leaflet</h1>
<p>{where}</p>
<p>Install it, then restart <code>geolocate serve</code>:</p>
<ul>
<li>Debian or Ubuntu: <code>apt install libjs-leaflet</code></li>
<li>or with npm: <code>npm install leaflet</code> and
<code>GEOLOCATE_LEAFLET_DIR=$PWD/node_modules/leaflet/dist</code></li>
</ul>
<p>The API works without it: <a href="/docs">/docs</a>.</p>
</body></html>
"""


def index_html(tiles: str | None) -> str:
    """The page, with the tile template (if any) in a ``<meta>`` the script reads."""
    page = (STATIC / "index.html").read_text(encoding="utf-8")
    meta = "" if tiles is None else f'<meta name="geolocate-tiles" content="{html.escape(tiles)}">'
    return page.replace("<!--tiles-->", meta)


def mount_page(
    app: FastAPI, *, tiles: str | None = None, leaflet: str | Path | None = None
) -> None:
    """Serve the page at ``/``, its files at ``/static`` and Leaflet at ``/leaflet``.

    ``tiles``: an XYZ template (``https://host/{z}/{x}/{y}.png``) for a basemap; None: the
    vector layers on a plain background. ``leaflet``: Leaflet's folder (default: see
    :func:`find_leaflet`).
    """
    found = find_leaflet(leaflet)
    if found is None:
        folder = html.escape(str(leaflet or DEBIAN_LEAFLET))
        named = " (GEOLOCATE_LEAFLET_DIR)" if leaflet else ""
        where = f"No leaflet.js and leaflet.css in {folder}{named}."
        body = MISSING.format(where=where)
    else:
        body = index_html(tiles)
        app.mount("/leaflet", StaticFiles(directory=found), name="leaflet")
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def page() -> HTMLResponse:
        return HTMLResponse(body, headers={"Cache-Control": "no-cache"})
