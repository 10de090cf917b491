"""POST /v1/collections/{name}/localize: where was this photo taken?

The upload is read (at most --max-bytes) into an anonymous temporary folder under a fixed
name, localized by the collection's Localizer on the root's query thread, and removed
when the request ends; no request value becomes a path. The answer is the document
`geolocate query --json` prints (:class:`~geolocate.query.answer.Answer`); errors carry
the upload's file name where the library's message names the temporary file.
"""

import re
import tempfile
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, File, Form, UploadFile
from fastapi import Path as PathParam

from geolocate.errors import InvalidOption, RejectedItem
from geolocate.query import prior as priors
from geolocate.query.answer import Answer, answer
from geolocate.query.pipeline import Localizer
from geolocate.serve import problems
from geolocate.serve.deps import RuntimeDep
from geolocate.serve.errors import TooLarge

router = APIRouter(prefix="/collections", tags=["localize"])
CHUNK = 1 << 20
SAFE_NAME = re.compile(r"[^A-Za-z0-9._ -]")


@router.post(
    "/{name}/localize",
    response_model=Answer,
    response_model_exclude_unset=True,
    summary="Localize a photo: the answer `geolocate query --json` gives for it",
    responses=problems.responses(400, 404, 409, 413, 415, 422, 503, 504),
)
async def localize(
    name: Annotated[str, PathParam(description="The collection to search.", max_length=200)],
    runtime: RuntimeDep,
    photo: Annotated[UploadFile, File(description="The photo (JPEG, PNG, ...).")],
    prior: Annotated[
        str | None,
        Form(
            description="Where it was taken, roughly: LAT,LON,RADIUS_M (latitude first), "
            "WEST,SOUTH,EAST,NORTH (longitude first) or a GeoJSON (Multi)Polygon, WGS84.",
            max_length=100_000,
        ),
    ] = None,
    prior_exif: Annotated[
        float | None,
        Form(description="A circle of this radius (m) around the photo's own EXIF GPS."),
    ] = None,
    top_k: Annotated[int, Form(description="Results to rank.", ge=1, le=100)] = 10,
    explain: Annotated[bool, Form(description="Per-stage times and counts.")] = False,
) -> dict[str, Any]:
    localizer = runtime.localizer(name)  # 404 before the upload is read
    if prior is not None and prior_exif is not None:
        raise InvalidOption("prior_exif", prior_exif, "cannot be given with prior: give one")
    the_prior = priors.from_text(prior) if prior is not None and prior.strip() else None
    label = _label(photo.filename)
    limit = runtime.settings.max_bytes
    with tempfile.TemporaryDirectory(prefix="geolocate-upload-") as folder:
        path = Path(folder) / "photo"
        size = 0
        with path.open("wb") as handle:
            while chunk := await photo.read(CHUNK):
                size += len(chunk)
                if size > limit:
                    raise TooLarge(f"{label}: over the server's --max-bytes of {limit:,} bytes")
                handle.write(chunk)
        done = await runtime.queue.run(
            _localize, localizer, path, label, the_prior, prior_exif, top_k, explain
        )
    return done


def _localize(
    localizer: Localizer,
    path: Path,
    label: str,
    prior: priors.Prior | None,
    prior_exif: float | None,
    top_k: int,
    explain: bool,
) -> dict[str, Any]:
    """On the query thread: the prior from EXIF, the query, the answer document."""
    try:
        if prior_exif is not None:
            prior = priors.from_exif(path, prior_exif)
        result = localizer.localize(path, prior, top=top_k)
    except RejectedItem as exc:  # the message names the temporary file: name the upload
        raise RejectedItem(exc.reason, str(exc).replace(str(path), label)) from None
    except InvalidOption as exc:
        raise InvalidOption(exc.field, exc.value, exc.problem.replace(str(path), label)) from None
    result.photo = label
    return answer(result, explain).document()


def _label(filename: str | None) -> str:
    """The upload's file name as the answer shows it: its last part, plain characters."""
    base = (filename or "").replace("\\", "/").rsplit("/", 1)[-1]
    return SAFE_NAME.sub("_", base)[:100] or "photo"
