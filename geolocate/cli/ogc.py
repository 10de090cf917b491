"""`geolocate ogc`: the catalogue's GIS layers as OGC API - Features, served by tipg."""

import socket
from typing import Annotated

import typer
from rich.console import Console

from geolocate.cli.context import settings_of
from geolocate.cli.options import Quiet, Verbose
from geolocate.database import open_catalogue
from geolocate.errors import ConfigError

err = Console(stderr=True, highlight=False, soft_wrap=True)
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _bind(host: str, port: int) -> socket.socket:
    """The listening socket, bound here so that a busy port is one line, not a traceback."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        family, kind, proto, _name, address = infos[0]
        sock = socket.socket(family, kind, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
    except OSError as exc:
        raise ConfigError(
            f"cannot listen on {host}:{port} ({exc.strerror or exc}): choose another --port "
            "or --host"
        ) from None
    sock.set_inheritable(True)
    return sock


def ogc(
    ctx: typer.Context,
    host: Annotated[
        str,
        typer.Option(
            "--host", help="Address to listen on; anything but loopback opens it to the network."
        ),
    ] = "127.0.0.1",
    port: Annotated[
        int, typer.Option("--port", help="TCP port (0: any free one).", min=0, max=65535)
    ] = 8081,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Serve the GIS layers (schema gis) as OGC API - Features, with vector tiles.

    Collections gis.images, gis.cells, gis.cell_membership, gis.query_results,
    gis.plan_points and gis.coverage, all in EPSG:4326: items as GeoJSON (bbox, property
    filters, paging) and Mapbox Vector Tiles.
    Runs until Ctrl-C.

    Examples:

    \b
      geolocate ogc --port 8081
      ogrinfo OAPIF:http://127.0.0.1:8081/
      ogr2ogr -f GPKG cells.gpkg OAPIF:http://127.0.0.1:8081/ gis.cells
    """
    settings = settings_of(ctx)
    engine = open_catalogue(settings)  # starts and migrates the embedded one
    url = engine.url
    engine.dispose()
    sock = _bind(host, port)

    import uvicorn  # FastAPI, tipg: only when serving

    from geolocate.gis.ogc import LAYERS, ogc_app

    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    if not quiet:
        if host not in LOOPBACK:
            err.print(f"note: listening on {host}, beyond this machine")
        err.print(
            f"OGC API - Features on http://{shown}:{bound}/ ({', '.join(LAYERS)}); Ctrl-C stops"
        )
    config = uvicorn.Config(
        ogc_app(url),
        host=host,
        port=bound,
        log_level="info" if verbose else "warning",
        access_log=verbose,
        lifespan="on",
    )
    uvicorn.Server(config).run(sockets=[sock])
