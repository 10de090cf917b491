"""/v1/collections: what the catalogue holds, a collection's stats, its cells as GeoJSON,
and thumbnails of its photos."""

import json
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from geolocate import jsonio
from geolocate.catalogue import collections
from geolocate.cells.export import export
from geolocate.cells.stats import cell_stats
from geolocate.errors import CellSetMissing, ConfigError
from geolocate.query.prior import BBOX_FORM, bbox
from geolocate.serve import problems
from geolocate.serve.deps import RuntimeDep
from geolocate.serve.thumbnails import thumbnail

router = APIRouter(prefix="/collections", tags=["collections"])
Name = Annotated[str, Path(description="The collection's name.", max_length=200)]


class CollectionSummary(BaseModel):
    """What `geolocate collections list --json` says of one collection."""

    model_config = ConfigDict(extra="allow")

    name: str
    srid: int
    upright: bool
    n_images: int
    n_ready: int
    n_features: int
    n_cells: int
    cell_set_version: int | None
    extent_wgs84: list[float] | None = Field(description="[west, south, east, north]")
    served: bool = Field(description="Whether this server answers queries for it.")


class CollectionStats(BaseModel):
    collection: CollectionSummary
    cells: dict[str, Any] | None = Field(
        description="`geolocate cells stats --json` of its current cell set; null: no cells."
    )


class Feature(BaseModel):
    type: str = "Feature"
    geometry: dict[str, Any]
    properties: dict[str, Any]


class FeatureCollection(BaseModel):
    type: str = "FeatureCollection"
    features: list[Feature]


def _summaries(runtime: RuntimeDep) -> list[dict[str, Any]]:
    with runtime.engine.connect() as conn:
        found = collections.overview(conn)
    return [{**jsonio.clean(c), "served": c["name"] in runtime.localizers} for c in found]


@router.get("", response_model=list[CollectionSummary], summary="The catalogue's collections")
def list_collections(runtime: RuntimeDep) -> list[dict[str, Any]]:
    return _summaries(runtime)


@router.get(
    "/{name}",
    response_model=CollectionStats,
    summary="One collection and the stats of its cells",
    responses=problems.responses(404),
)
def get_collection(name: Name, runtime: RuntimeDep) -> dict[str, Any]:
    with runtime.engine.connect() as conn:
        collections.require(conn, name)  # 404 with the CLI's line
    summary = next(c for c in _summaries(runtime) if c["name"] == name)
    try:
        stats: dict[str, Any] | None = jsonio.clean(cell_stats(runtime.engine, name))
    except CellSetMissing:
        stats = None
    return {"collection": summary, "cells": stats}


@router.get(
    "/{name}/cells",
    response_model=FeatureCollection,
    summary="The current cells as GeoJSON (RFC 7946), optionally those meeting a box",
    responses={
        200: {"content": {"application/geo+json": {}}},
        **problems.responses(400, 404, 409),
    },
)
def get_cells(
    name: Name,
    runtime: RuntimeDep,
    bbox_text: Annotated[
        str | None,
        Query(alias="bbox", description=f"Only cells meeting the box {BBOX_FORM}."),
    ] = None,
) -> Response:
    box = _box(bbox_text) if bbox_text is not None else None
    document = json.loads(export(runtime.engine, "geojson", name))
    if box is not None:
        document["features"] = [f for f in document["features"] if _meets(f["geometry"], box)]
    return Response(jsonio.dumps(document), media_type="application/geo+json")


@router.get(
    "/{name}/images/{image_id}/thumbnail",
    summary="A small JPEG of a database photo (made once, then cached)",
    response_class=FileResponse,
    responses={200: {"content": {"image/jpeg": {}}}, **problems.responses(404)},
)
def get_thumbnail(
    name: Name,
    image_id: Annotated[int, Path(description="The image's id in the catalogue.", ge=1)],
    runtime: RuntimeDep,
) -> FileResponse:
    path = thumbnail(runtime.engine, runtime.settings.catalogue.data_dir, name, image_id)
    return FileResponse(
        path, media_type="image/jpeg", headers={"Cache-Control": "public, max-age=86400"}
    )


def _box(text: str) -> tuple[float, float, float, float]:
    try:
        ring = json.loads(bbox(text).geojson)["coordinates"][0]
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("prior box", "bbox").replace("prior", "bbox")) from None
    (w, s), (e, n) = ring[0], ring[2]
    return w, s, e, n


def _meets(geometry: dict[str, Any], box: tuple[float, float, float, float]) -> bool:
    """Whether a cell's polygon's bounds meet the box (a cell is a small circle)."""
    ring = geometry["coordinates"][0]
    xs, ys = [p[0] for p in ring], [p[1] for p in ring]
    w, s, e, n = box
    return bool(min(xs) <= e and max(xs) >= w and min(ys) <= n and max(ys) >= s)
