"""`geolocate serve`: localization as an HTTP service (FastAPI on uvicorn)."""

from typing import Annotated, Any

import typer

from geolocate.cli.context import settings_of
from geolocate.cli.options import (
    Budget,
    Checks,
    DistanceThreshold,
    Leaves,
    MaxDist,
    MemoryBudget,
    MinConfidence,
    Placement,
    Preselect,
    Scheduler,
    SearchPlacement,
    search_options,
)
from geolocate.query.match import DEFAULT_MAX_DIST_SQ, MatchParams
from geolocate.query.pool import PoolParams
from geolocate.query.result import DEFAULT_MEMORY_BUDGET, QueryOptions
from geolocate.query.searchers import DEFAULT_ST


def serve(
    ctx: typer.Context,
    collection: Annotated[
        list[str] | None,
        typer.Option(
            "--collection",
            "-c",
            help="A collection to serve (repeat for several). Default: every collection "
            "that is ready (indexed); the others are named on stderr.",
            show_default=False,
        ),
    ] = None,
    host: Annotated[
        str,
        typer.Option("--host", help="Address to listen on; beyond loopback only with --api-token."),
    ] = "127.0.0.1",
    port: Annotated[
        int, typer.Option("--port", help="TCP port (0: a free one).", min=0, max=65535)
    ] = 8000,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            "-j",
            help="Root processes behind the one socket, each with its own Localizer and "
            "resident indexes.",
            min=1,
        ),
    ] = 1,
    warm: Annotated[
        bool,
        typer.Option("--warm", help="Load and verify every index before answering ready."),
    ] = False,
    max_queue: Annotated[
        int,
        typer.Option(
            "--max-queue",
            help="Queries a root holds (running and waiting); past it: 503 with Retry-After.",
            min=1,
        ),
    ] = 8,
    timeout: Annotated[
        float,
        typer.Option("--timeout", help="Seconds a query may take (queue included): 504.", min=0.1),
    ] = 60.0,
    max_bytes: Annotated[
        int, typer.Option("--max-bytes", help="Largest photo upload in bytes: 413.", min=1)
    ] = 20 << 20,
    api_token: Annotated[
        str | None,
        typer.Option(
            "--api-token",
            help="Every request but /healthz needs `Authorization: Bearer TOKEN`. Required "
            "off loopback. Default: GEOLOCATE_API_TOKEN.",
            show_default=False,
        ),
    ] = None,
    cors: Annotated[
        list[str] | None,
        typer.Option("--cors", help="An origin allowed by CORS (repeat). Default: CORS off."),
    ] = None,
    tiles: Annotated[
        str | None,
        typer.Option(
            "--tiles",
            help="XYZ basemap tile URL template for the map page "
            "(https://tile.example.org/{z}/{x}/{y}.png). Default: no basemap.",
            show_default=False,
        ),
    ] = None,
    ogc: Annotated[
        bool,
        typer.Option(
            "--ogc",
            help="Also serve the GIS layers (schema gis) as OGC API - Features under /ogc, "
            "as `geolocate ogc` does alone.",
        ),
    ] = False,
    checks: Checks = MatchParams.checks,
    preselect: Preselect = MatchParams.preselect,
    max_dist: MaxDist = DEFAULT_MAX_DIST_SQ,
    min_confidence: MinConfidence = PoolParams.unknown_below,
    memory_budget_mb: MemoryBudget = DEFAULT_MEMORY_BUDGET >> 20,
    placement: SearchPlacement = Placement.cells,
    leaves: Leaves = None,
    budget: Budget = None,
    st: DistanceThreshold = DEFAULT_ST,
    scheduler: Scheduler = None,
) -> None:
    """Serve localization over HTTP: a REST API (OpenAPI at /docs) on the resident indexes.

    Prints the URL on stdout when every root is ready. Each query is answered as
    `geolocate query --json` answers it with the same options (top_k, the prior and
    explain come with each request). SIGTERM drains: requests in flight finish, new ones
    get 503, then it exits 0.

    Examples:

    \b
      geolocate serve -c lund --warm
      curl -F photo=@q.jpg -F prior=55.698,13.195,300 http://127.0.0.1:8000/v1/collections/lund/localize
      geolocate serve -c city -j 2 --max-queue 16 --timeout 30
      GEOLOCATE_API_TOKEN=s3cret geolocate serve --host 0.0.0.0 --cors https://maps.example.org
      geolocate serve -c lund --placement dkdt --scheduler cluster
      geolocate serve -c lund --ogc   # and ogrinfo OAPIF:http://127.0.0.1:8000/ogc/
    """
    from geolocate.serve.runtime import open_runtime
    from geolocate.serve.server import serve as run
    from geolocate.serve.settings import ServeSettings

    settings = settings_of(ctx)
    options = QueryOptions(
        match=MatchParams(checks=checks, max_dist_sq=max_dist, preselect=preselect),
        pool=PoolParams(unknown_below=min_confidence),
        memory_budget=memory_budget_mb << 20,
        search=search_options(settings, placement, scheduler, leaves, budget, st),
    )
    # Unset ones are left to the environment (GEOLOCATE_API_TOKEN) and the defaults.
    given: dict[str, Any] = {"api_token": api_token, "tiles": tiles}
    serve_settings = ServeSettings(
        catalogue=settings,
        query=options,
        collections=collection or [],
        host=host,
        port=port,
        roots=workers,
        warm=warm,
        max_queue=max_queue,
        timeout_s=timeout,
        max_bytes=max_bytes,
        cors=cors or [],
        ogc=ogc,
        **{k: v for k, v in given.items() if v is not None},
    )
    # Refuse what cannot be served (an unknown or unready -c, no catalogue) with the
    # command line's one-line errors, before a server starts.
    open_runtime(serve_settings.model_copy(update={"warm": False}), quiet=True).close()
    raise typer.Exit(run(serve_settings))
