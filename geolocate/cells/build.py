"""What every cell build does around its own splitting: the shared skeleton.

A build (dynamic or fixed) first asks whether the current set already is this build (then
it reports that set and writes nothing), takes the collection's build lock, stages the
positions in a scratch table, does its own work, and publishes one new version in one
transaction. The builders (:mod:`.splitter`, :mod:`.fixed`) only say what they split.
"""

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

from geolocate.catalogue import cellsets, collections
from geolocate.catalogue.cellsets import CellSet
from geolocate.catalogue.collections import Collection
from geolocate.cells import sets
from geolocate.cells.points import Scratch, drop_stale_scratch, scratch
from geolocate.errors import EmptyCollection
from geolocate.progress import Progress, note
from geolocate.words import plural
from geolocate.workspace import Workspace


@dataclass
class LevelReport:
    depth: int
    radius_m: float
    candidates: int
    kept: int
    split: int
    seconds: float


@dataclass
class BuildReport:
    """What a build or update did, for the CLI and the bench."""

    collection: str
    scheme: str
    set_id: int
    version: int
    n_cells: int
    n_images: int
    min_radius_m: float
    max_radius_m: float
    max_depth: int
    over_limit: list[int] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    levels: list[LevelReport] = field(default_factory=list)
    changed: dict[str, list[int]] = field(default_factory=dict)
    reused: bool = False  # the current set already was this build: nothing was written

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def __repr__(self) -> str:
        reused = ", reused" if self.reused else ""
        return (
            f"<BuildReport {self.collection!r}: {self.scheme} set version {self.version}, "
            f"{plural(self.n_cells, 'cell')} over {plural(self.n_images, 'image')}, radius "
            f"{self.min_radius_m:.0f}..{self.max_radius_m:.0f} m{reused}>"
        )


def already_built(
    ws: Workspace, scheme: str, params: dict[str, Any], purpose: str
) -> tuple[Collection, CellSet | None]:
    """The collection, and its current set if that set already is this build: same scheme
    and parameters, over every usable image the collection has now."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        current = cellsets.current(conn, col) if purpose == "serving" else None
        if current is None or current.scheme != scheme:
            return col, None
        same = all(current.params.get(k) == v for k, v in params.items())
        if not same or current.n_images != collections.usable_images(conn, col):
            return col, None
    return col, current


def start(
    ws: Workspace,
    scheme: str,
    params: dict[str, Any],
    purpose: str,
    overwrite: bool,
    progress: Progress,
) -> tuple[Collection, BuildReport | None]:
    """The collection, and the report of its current set when that already is this build
    (unless ``overwrite``): then the caller writes nothing."""
    col, done = already_built(ws, scheme, params, purpose)
    if done is None or overwrite:
        return col, None
    note(progress, f"the current cell set (version {done.version}) already is this build")
    with ws.engine.connect() as conn:
        return col, reused_report(conn, col, done)


@contextmanager
def staged(ws: Workspace, col: Collection) -> Iterator[tuple[Any, Scratch]]:
    """The build lock's connection and the staged positions of ``col``, for one build."""
    with ws.engine.connect() as conn, sets.build_lock(conn, col) as pub:
        drop_stale_scratch(pub, col.id)
        with scratch(ws.engine, col.id, staged=True) as tmp:
            assert tmp.points is not None
            if tmp.n_points == 0:
                raise EmptyCollection(
                    f"collection '{col.name}' has no images: ingest some, then build its cells"
                )
            yield pub, tmp


def publish(
    pub: Any,
    col: Collection,
    tmp: Scratch,
    scheme: str,
    params: dict[str, Any],
    leaves: list[sets.Leaf],
    purpose: str,
) -> CellSet:
    """Write the new version in the publishing transaction: nothing shows before it commits."""
    with pub.transaction():
        return sets.publish(
            pub,
            col,
            scheme=scheme,
            params=params,
            leaves=leaves,
            results=tmp.results,
            n_images=tmp.n_points,
            purpose=purpose,
        )


def reused_report(conn: Any, col: Collection, cell_set: CellSet) -> BuildReport:
    """The report of a build that found its set already current."""
    min_r, max_r, depth = cellsets.shape(conn, cell_set.id)
    return BuildReport(
        collection=col.name,
        scheme=cell_set.scheme,
        set_id=cell_set.id,
        version=cell_set.version,
        n_cells=cell_set.n_cells,
        n_images=cell_set.n_images,
        min_radius_m=min_r,
        max_radius_m=max_r,
        max_depth=depth,
        reused=True,
    )


def report_of(
    name: str,
    published: CellSet,
    n_images: int,
    leaves: list[sets.Leaf],
    levels: list[LevelReport],
    seconds: dict[str, float],
) -> BuildReport:
    radii = [leaf.circle.radius for leaf in leaves] or [0.0]
    return BuildReport(
        collection=name,
        scheme=published.scheme,
        set_id=published.id,
        version=published.version,
        n_cells=len(leaves),
        n_images=n_images,
        min_radius_m=min(radii),
        max_radius_m=max(radii),
        max_depth=max((leaf.depth for leaf in leaves), default=0),
        over_limit=[leaf.circle.id for leaf in leaves if leaf.over_limit],
        seconds=seconds,
        levels=levels,
    )
