"""The answer to one photo, written down once: what `query --json` prints and what
`POST /v1/collections/{name}/localize` returns.

Both shells build it with :func:`answer` and serialise it with :meth:`Answer.document`,
so a field added to :meth:`~geolocate.query.result.QueryResult.as_dict` that this model
does not declare fails their tests instead of reaching one shell only.
"""

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from geolocate import jsonio
from geolocate.query.result import QueryResult


class Estimate(BaseModel):
    """Where the photo was taken: the best result's position, or none."""

    model_config = ConfigDict(extra="forbid")

    lat: float | None = Field(description="WGS84 latitude; null when nothing matched.")
    lon: float | None = Field(description="WGS84 longitude; null when nothing matched.")
    confidence: float = Field(
        description="On a calibrated collection the probability that the position is "
        "right, else the inlier-lead curve (0 to 1)."
    )
    known: bool = Field(description="False: 'place not in the database' (below the threshold).")
    calibrated: bool = Field(description="Whether the confidence is a calibrated probability.")


class Result(BaseModel):
    """One ranked database image."""

    model_config = ConfigDict(extra="forbid")

    rank: int = Field(ge=1)
    image_id: int = Field(description="The image's id in the catalogue (its thumbnail's id).")
    path: str = Field(description="The database photo's source path.")
    lat: float
    lon: float
    score: int = Field(description="Fundamental-matrix RANSAC inliers.")
    votes: int = Field(description="Correspondences that voted for the image.")
    cells: list[int] = Field(description="The cells that offered it.")


class Answer(BaseModel):
    """Where one photo was taken, and the database images that say so."""

    model_config = ConfigDict(extra="forbid")

    photo: str = Field(description="The photo's path (CLI) or its upload's file name (API).")
    prior: str | None = Field(description="The prior, described; null without one.")
    estimate: Estimate
    results: list[Result]
    notes: list[str] = Field(description="What the user should know about this answer.")
    explain: dict[str, Any] | None = Field(
        default=None, description="Per-stage times and counts (only when asked)."
    )
    matches_png: str | None = Field(
        default=None, description="CLI --output: the PNG drawn of the best match."
    )

    def document(self) -> dict[str, Any]:
        """The JSON document: the fields set (no ``explain`` unless asked)."""
        return self.model_dump(mode="json", exclude_unset=True)


def answer(result: QueryResult, explain: bool = False, **extra: Any) -> Answer:
    """The answer to ``result``; ``extra``: the shell's own fields (``matches_png``)."""
    return Answer.model_validate(jsonio.clean({**result.as_dict(explain), **extra}))
