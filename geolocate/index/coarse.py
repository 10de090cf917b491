"""The coarse index: one cell over all of a serving set's images, searched first by a query
that would otherwise search many cells (no prior, or a wide one).

Without a prior, a query searches every cell, and the cells overlap: on the demo city each
feature is searched in 49 indexes holding every image 2.2 times. One search in a single
index over everything costs about as much as one cell's, and its best-voted images point at
the place: on the demo city, the image that all 49 cells answered with was among its 4
best-voted in each of the 17 queries answered right, with 4 votes or more. So the query
searches the coarse index, then only the serving cells that hold its best candidates
(:mod:`geolocate.query.preselect`), with the cells' own neighbours, votes and
verification: the cell paper's answers, from a few cells.

It is a baseline cell set (``purpose = 'baseline'``, never current) of the single scheme,
keyed to the serving set it was built for (``params.baseline.coarse_for``), so cells built
again leave it stale and unused until `geolocate index build` builds the new one. It costs
one more index over the images (1/overlap of the cells' bytes: 45% on the demo city).
"""

from typing import Any

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue.cellsets import CellSet
from geolocate.catalogue.collections import Collection
from geolocate.catalogue.sql import DB
from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.index.build import BuildResult, IndexOptions, build_indexes, resolved_params
from geolocate.progress import Progress, note, silent
from geolocate.workspace import Workspace

MIN_CELLS = 8  # serving sets with fewer cells get no coarse index: a query searches them all


def key(serving_set_id: int) -> dict[str, Any]:
    return {"scheme": "single", "coarse_for": serving_set_id}


def find(conn: DB, collection_id: int, serving_set_id: int) -> int | None:
    """The indexed cell of the coarse index built for ``serving_set_id``, if there is one."""
    set_id = cellsets.find_baseline(conn, collection_id, key(serving_set_id))
    if set_id is None:
        return None
    cells = [cell for cell, _ in cellsets.cells(conn, set_id)]
    if len(cells) != 1 or not cellsets.indexed(conn, cells):
        return None
    return cells[0]


def for_serving(conn: DB, col: Collection) -> tuple[CellSet | None, int | None]:
    """The collection's serving set and the cell of its coarse index (None: either missing)."""
    serving = cellsets.current(conn, col)
    return serving, None if serving is None else find(conn, col.id, serving.id)


def ensure(ws: Workspace, workers: int = 1, progress: Progress = silent) -> list[BuildResult]:
    """Build the current serving set's coarse index when it has :data:`MIN_CELLS` cells or
    more and none is in order (missing, stale, damaged, or on other parameters than the
    serving indexes'); what was built (nothing when it is in order)."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        serving = cellsets.current(conn, col)
        if serving is None or serving.n_cells < MIN_CELLS:
            return []
        set_id = cellsets.find_baseline(conn, col.id, key(serving.id))
        params = resolved_params(conn, serving.id, None)
        n_images = max(serving.n_images, collections.usable_images(conn, col), 1)
    if set_id is None:
        note(progress, f"coarse index: one cell over the {n_images:,} images")
        report = build_dynamic(
            ws,
            DynamicOptions(
                n_max=n_images,  # one cell: the splitter splits only above n_max
                purpose="baseline",
                extra_params={"baseline": key(serving.id)},
            ),
        )
        set_id = report.set_id
    return build_indexes(
        ws, IndexOptions(params=params, workers=workers, cell_set_id=set_id), progress
    )
