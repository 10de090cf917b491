"""The Python face of geolocate: the flow's operations as methods of one handle.

    import geolocate

    g = geolocate.open()                      # the embedded catalogue in the data folder
    g.ingest("lund/manifest.csv", collection="lund")
    g.build_cells("lund", n_max=6)
    g.build_indexes("lund")
    g.localize("lund/images/02.jpg", prior=(55.6982, 13.1952, 300))

Each method is a thin wrapper over a stage function (``ingest``, ``build_dynamic`` /
``build_fixed``, ``build_indexes``, :class:`~geolocate.query.pipeline.Localizer`,
``run_evaluation``): it takes the stage's options object, or its fields as keywords, and
returns the stage's report. ``collection`` may be left out when the catalogue holds one
collection (the rule of the command line). Progress goes to ``progress`` (a callable of
:class:`~geolocate.progress.Event`; silent by default). Nothing is printed.
"""

from collections.abc import Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, TypeVar

from sqlalchemy import Engine

from geolocate.config import Settings
from geolocate.progress import Progress, silent
from geolocate.workspace import Workspace

T = TypeVar("T")
PriorLike = Any  # a Prior, (lat, lon, radius_m), or the text "LAT,LON,RADIUS_M"


def _options(cls: type[T], given: T | None, overrides: dict[str, Any]) -> T:
    """``given`` (or the defaults of ``cls``) with ``overrides`` applied; unknown names fail
    like a wrong keyword argument."""
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"{cls.__name__} has no option {', '.join(unknown)}")
    return replace(given if given is not None else cls(), **overrides)  # type: ignore[type-var]


class Geolocate:
    """A catalogue (PostGIS) and a data folder; open it with :func:`geolocate.open`."""

    def __init__(self, settings: Settings) -> None:
        from geolocate.database import open_catalogue

        self.settings = settings
        self.engine: Engine = open_catalogue(settings)
        self._localizers: dict[tuple[str, Any], Any] = {}

    def _forget_localizers(self) -> None:
        """Close the Localizers kept for queries (a stage may change what they hold); each
        also releases its collection for `collections delete`."""
        for localizer in self._localizers.values():
            localizer.close()
        self._localizers.clear()

    def __repr__(self) -> str:
        where = "embedded" if self.settings.embedded else "external"
        return f"<Geolocate {where} catalogue, data in {self.settings.data_dir}>"

    def __enter__(self) -> "Geolocate":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def workspace(self, collection: str | None = None) -> Workspace:
        """The stage contract's workspace for ``collection`` (None: the only one)."""
        from geolocate.catalogue import collections

        if collection is None:
            with self.engine.connect() as conn:
                collection = collections.default_name(conn)
        return Workspace(self.engine, self.settings.data_dir, collection)

    def collections(self) -> list[dict[str, Any]]:
        """One summary per collection: images, features, failures, cells, indexes, runs."""
        from geolocate.catalogue import collections

        with self.engine.connect() as conn:
            return collections.overview(conn)

    def plan_roads(self, roads: str | Path, out_dir: str | Path, **options: Any) -> dict[str, Any]:
        """A capture plan along roads (GeoJSON or .osm.pbf): ``name=``, ``spacing_m=``,
        ``views=Views(...)``, ``highway=``, ``max_points=``. Returns the plan's report."""
        from geolocate.plan.build import plan_roads

        return plan_roads(self.engine, Path(roads), Path(out_dir), **options)

    def plan_grid(self, region: str | Path, out_dir: str | Path, **options: Any) -> dict[str, Any]:
        """A grid over a GeoJSON region away from the plan's road points: ``name=`` (the
        plan to extend), ``spacing_m=``, ``away_m=``, ``max_points=``."""
        from geolocate.plan.build import plan_grid

        return plan_grid(self.engine, Path(region), Path(out_dir), **options)

    def coverage(self, collection: str | None = None, **options: Any) -> dict[str, Any]:
        """Where ``collection`` has no photo within ``within_m``: ``queries=``, ``region=``
        or ``plan=``, ``resolution_m=``, ``top=``, ``out_dir=``. Returns the numbers."""
        from geolocate.plan.coverage_run import measure

        for key in ("queries", "region", "out_dir"):
            if options.get(key) is not None:
                options[key] = Path(options[key])
        return measure(self.engine, collection, **options)

    def ingest(
        self,
        sources: str | Path | Sequence[str | Path],
        collection: str | None = None,
        options: Any = None,
        progress: Progress = silent,
        **fields: Any,
    ) -> Any:
        """Ingest photos (folders, photos, manifest CSVs) into ``collection``, created on
        first use; ``IngestOptions`` fields as keywords (``role="all"``, ``workers=2``...).
        Returns the :class:`~geolocate.ingest.pipeline.IngestSummary`."""
        from geolocate.errors import InvalidOption, NotReady
        from geolocate.ingest.pipeline import IngestOptions, ingest

        paths = [Path(sources)] if isinstance(sources, (str, Path)) else [Path(s) for s in sources]
        try:
            ws = self.workspace(collection)
        except NotReady:  # no collection yet: the first ingest names one
            raise InvalidOption("collection", None, "must be given: it names the new one") from None
        self._forget_localizers()
        return ingest(ws, paths, _options(IngestOptions, options, fields), progress)

    def build_cells(
        self,
        collection: str | None = None,
        options: Any = None,
        progress: Progress = silent,
        *,
        scheme: str = "dynamic",
        **fields: Any,
    ) -> Any:
        """A new cell set (reused when the current one already is this build): the dynamic
        splitter (``DynamicOptions``: ``n_max=``...) or, with ``scheme="fixed"``, a grid
        (``FixedOptions``: ``radius=``...). Returns the ``BuildReport``."""
        from geolocate import cells

        ws = self.workspace(collection)
        self._forget_localizers()
        if scheme == "fixed":
            return cells.build_fixed(ws, _options(cells.FixedOptions, options, fields), progress)
        if scheme != "dynamic":
            from geolocate.errors import InvalidOption

            raise InvalidOption("scheme", scheme, "must be dynamic or fixed")
        return cells.build_dynamic(ws, _options(cells.DynamicOptions, options, fields), progress)

    def build_indexes(
        self,
        collection: str | None = None,
        options: Any = None,
        progress: Progress = silent,
        **fields: Any,
    ) -> Any:
        """Build the missing, stale or damaged cell indexes (``IndexOptions``: ``workers=``,
        ``which="all"``...). Returns one ``BuildResult`` per cell built."""
        from geolocate.index.build import IndexOptions, build_indexes

        self._forget_localizers()
        ws = self.workspace(collection)
        return build_indexes(ws, _options(IndexOptions, options, fields), progress)

    def localize(
        self,
        photo: str | Path,
        collection: str | None = None,
        *,
        prior: PriorLike = None,
        options: Any = None,
        **fields: Any,
    ) -> Any:
        """Where was ``photo`` taken? ``prior``: a ``Prior``, ``(lat, lon, radius_m)`` or
        ``"LAT,LON,RADIUS_M"``. Returns the ``QueryResult`` (``.estimate``, ``.ranked``,
        ``.notes``). The loaded cell indexes are kept for the next call."""
        from geolocate.query.pipeline import Localizer, QueryOptions

        ws = self.workspace(collection)
        query_options = _options(QueryOptions, options, fields)
        key = (ws.collection, query_options)
        if key not in self._localizers:
            self._localizers[key] = Localizer(ws, query_options)
        return self._localizers[key].localize(Path(photo), _prior(prior))

    def evaluate(
        self,
        queries: str | Path,
        collection: str | None = None,
        options: Any = None,
        progress: Progress = silent,
        *,
        label: str | None = None,
        output: str | Path | None = None,
        plots: bool = False,
        **fields: Any,
    ) -> Any:
        """Localize a query set with known positions (a folder of photos with EXIF GPS, or
        a CSV path,lat,lon[,role,matches]) and measure it (``EvalOptions``: ``within_m=``,
        ``ks=``, ``prior_radius_m=``...). The run is stored; returns the ``EvaluationJob``
        (``.run_id``, ``.evaluation.summary``, ``.out_dir``)."""
        from geolocate.evaluate.job import run_evaluation
        from geolocate.evaluate.runner import EvalOptions

        return run_evaluation(
            self.workspace(collection),
            Path(queries),
            _options(EvalOptions, options, fields),
            progress,
            label=label,
            out_dir=None if output is None else Path(output),
            with_plots=plots,
        )

    def close(self) -> None:
        """Release the loaded indexes and the database connections."""
        self._forget_localizers()
        self.engine.dispose()


def _prior(prior: PriorLike) -> Any:
    from geolocate.query import prior as priors

    if prior is None or isinstance(prior, priors.Prior):
        return prior
    if isinstance(prior, str):
        return priors.circle(prior)
    lat, lon, radius_m = prior
    return priors.circle_at(float(lat), float(lon), float(radius_m))


def open_handle(data_dir: str | Path | None = None, database_url: str | None = None) -> Geolocate:
    """The handle on a catalogue: ``database_url`` (else GEOLOCATE_DATABASE_URL, else the
    embedded PostGIS in the data folder, started and migrated on the spot) and ``data_dir``
    (else GEOLOCATE_DATA_DIR, else a per-user folder)."""
    given: dict[str, Any] = {"data_dir": data_dir, "database_url": database_url}
    return Geolocate(Settings(**{k: v for k, v in given.items() if v is not None}))
