"""/healthz (the process answers), /readyz (it can answer queries) and /v1/config (what
the map page needs to know about this server)."""

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from geolocate import __version__
from geolocate.serve import problems
from geolocate.serve.deps import RuntimeDep, SettingsDep

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str = "ok"


class Ready(BaseModel):
    status: str = "ready"
    collections: list[str] = Field(description="The collections this root serves.")
    queued: int = Field(description="Queries this root holds now (running and waiting).")


class Config(BaseModel):
    version: str
    collections: list[str] = Field(description="The collections served.")
    tiles: str | None = Field(description="XYZ basemap tile template (--tiles); null: none.")
    max_bytes: int = Field(description="The largest photo accepted (bytes).")
    timeout_s: float = Field(description="A query past this many seconds answers 504.")
    auth: bool = Field(description="Whether requests need `Authorization: Bearer TOKEN`.")


@router.get("/healthz", response_model=Health, summary="The process answers")
def healthz() -> Health:
    return Health()


@router.get(
    "/readyz",
    response_model=Ready,
    summary="Ready for queries: catalogue reachable, indexes verified, workers joined",
    responses=problems.responses(503),
)
def readyz(request: Request, runtime: RuntimeDep) -> Ready | JSONResponse:
    why = runtime.ready()
    if why is not None:
        return problems.problem(request, 503, why, {"Retry-After": "5"})
    return Ready(collections=sorted(runtime.localizers), queued=runtime.queue.held)


@router.get("/v1/config", response_model=Config, summary="What a client of this server needs")
def config(runtime: RuntimeDep, settings: SettingsDep) -> Config:
    return Config(
        version=__version__,
        collections=sorted(runtime.localizers),
        tiles=settings.tiles,
        max_bytes=settings.max_bytes,
        timeout_s=settings.timeout_s,
        auth=settings.api_token is not None,
    )
