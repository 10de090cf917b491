"""The README's main job: the whole flow on one world, with numbers and pictures at the end.

world (synthetic city, or a folder of real photos with a manifest) → ingest the database
images → dynamic cells → one index per cell → evaluate the queries without and with a
simulated GPS prior → summary table and plots.

The demo is a list of stage calls; every stage reuses what an earlier run left (the stage
contract): the rendered city (complete once its ``world.json`` exists), the ingested
images (and the photos that failed before), the cell set (same n_max over the same
images), the indexes (not stale), and the evaluation runs (same parameters, cells and
code version). A killed demo re-run goes on where it stopped.
"""

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geolocate.catalogue import collections
from geolocate.cells import DynamicOptions, build_dynamic
from geolocate.cells import plots as cell_plots
from geolocate.errors import ConfigError, InvalidOption
from geolocate.evaluate import plots as eval_plots
from geolocate.evaluate.job import run_evaluation
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.report import draw_top_match, write_report
from geolocate.evaluate.runner import EvalOptions
from geolocate.index.build import IndexOptions, build_indexes
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.parallel import workers_or_all
from geolocate.progress import Progress, note, silent
from geolocate.words import plural
from geolocate.workspace import Workspace


@dataclass(frozen=True)
class DemoOptions:
    images: int = 2000  # synthetic database images
    queries: int = 50
    seed: int = 1
    prior_m: float = 200.0  # radius of the simulated GPS prior
    n_max: int | None = None  # None: a tenth of the database, at least 6
    data: Path | None = None  # a folder of real photos with manifest.csv (role column)
    out: Path | None = None  # None: <data folder>/demo/results-<collection>
    workers: int = 0  # 0: all cores
    fresh: bool = False  # evaluate again even if the same runs are stored


@dataclass
class DemoResult:
    collection: str
    world: Path
    out: Path
    runs: dict[str, int]  # label -> run id
    summaries: dict[str, Any]  # label -> summary dict
    files: list[Path] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)  # per step

    def as_dict(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "world": str(self.world),
            "out": str(self.out),
            "runs": self.runs,
            "summaries": self.summaries,
            "files": [str(f) for f in self.files],
            "reused": self.reused,
            "seconds": self.seconds,
        }


def small() -> DemoOptions:
    """The reduced size CI runs end to end (about a minute)."""
    return DemoOptions(images=240, queries=16, seed=11)


def run_demo(ws: Workspace, options: DemoOptions, progress: Progress = silent) -> DemoResult:
    """The whole flow on one world, as a list of stage calls; each reuses what is done."""
    reused: list[str] = []
    seconds: dict[str, float] = {}
    lap = _stopwatch(seconds)
    world, collection = _world(ws.data_dir, options, progress, reused)
    ws = ws.on(collection)
    lap("world")
    manifest = world / "manifest.csv"
    workers = workers_or_all(options.workers)

    note(progress, f"[2/6] ingest: the database images into collection {collection!r}")
    summary = ingest(
        ws, [manifest], IngestOptions(role="db", workers=workers, retry_failed=False), progress
    )
    if summary.failures:
        reasons = ", ".join(f"{n} {r}" for r, n in summary.failed_by_reason.items())
        note(progress, f"  skipped {plural(len(summary.failures), 'photo')} ({reasons})")
    if summary.ingested == 0 and not summary.failures:
        reused.append("ingest")
    lap("ingest")

    with ws.engine.connect() as conn:
        n_ready = collections.image_counts(conn, ws.require())["n_ready"]
    n_max = options.n_max or max(6, n_ready // 10)
    note(progress, f"[3/6] cells: {plural(n_ready, 'image')}, n_max {n_max}")
    cells = build_dynamic(ws, DynamicOptions(n_max=n_max, connections=workers), progress)
    if cells.reused:
        reused.append("cells")
    else:
        note(
            progress,
            f"  {plural(cells.n_cells, 'cell')}, radius {cells.min_radius_m:.0f}"
            f" to {cells.max_radius_m:.0f} m",
        )
    lap("cells")

    note(progress, "[4/6] indexes: one per cell")
    if not build_indexes(ws, IndexOptions(workers=workers), progress):
        reused.append("indexes")
    lap("indexes")

    out = options.out or ws.data_dir / "demo" / f"results-{collection}"
    variants = {"no prior": None, f"prior {options.prior_m:g} m": options.prior_m}
    run_ids: dict[str, int] = {}
    outcomes: dict[str, list[Outcome]] = {}
    summaries: dict[str, Any] = {}
    for i, (label, radius) in enumerate(variants.items()):
        note(progress, f"[5/6] evaluate ({label})")
        job = run_evaluation(
            ws,
            manifest,
            EvalOptions(prior_radius_m=radius, seed=options.seed, workers=workers),
            progress,
            label=f"demo: {label}",
            out_dir=out / f"run-{'prior' if i else 'no-prior'}",
            overwrite=options.fresh,
        )
        if job.reused:
            reused.append(f"run {job.run_id}")
        run_ids[label] = job.run_id
        outcomes[label] = job.evaluation.outcomes
        summaries[label] = job.evaluation.summary.as_dict()
        lap(f"evaluate ({label})")

    note(progress, f"[6/6] plots into {out}")
    files = cell_plots.write_plots(ws.engine, out, collection)
    files += eval_plots.write_plots(outcomes, 80.0, 50, out)
    files += _example_matches(ws, outcomes["no prior"], out)
    files.append(write_report(ws.engine, run_ids["no prior"], out / "report").path)
    lap("plots")
    return DemoResult(collection, world, out, run_ids, summaries, files, reused, seconds)


def _stopwatch(seconds: dict[str, float]) -> Callable[[str], None]:
    """``lap(step)`` records the seconds since the previous lap (or the start) under step."""
    last = [time.perf_counter()]

    def lap(step: str) -> None:
        now = time.perf_counter()
        seconds[step] = round(now - last[0], 2)
        last[0] = now

    return lap


def _world(
    data_dir: Path, options: DemoOptions, progress: Progress, reused: list[str]
) -> tuple[Path, str]:
    if options.data is not None:
        manifest = options.data / "manifest.csv"
        if not manifest.is_file():
            raise InvalidOption(
                "data",
                str(options.data),
                "needs a manifest.csv with path,lat,lon,role (role db or query), as "
                "`geolocate synth city` writes one",
            )
        with open(manifest, newline="") as handle:
            header = next(csv.reader(handle), [])
        if "role" not in [h.strip() for h in header]:
            raise ConfigError(
                f"{manifest}: no role column: mark each row db or query to split the photos"
            )
        note(progress, f"[1/6] world: real photos in {options.data}")
        return options.data.resolve(), f"demo-{options.data.resolve().name}"
    name = f"city-{options.images}-{options.queries}-s{options.seed}"
    world = data_dir / "demo" / name
    if (world / "world.json").is_file() and (world / "manifest.csv").is_file():
        note(progress, f"[1/6] world: reusing the synthetic city in {world}")
        reused.append("world")
    else:
        from geolocate.synth.city import CityParams, make_city  # cv2, scipy: only when used

        note(progress, f"[1/6] world: rendering a synthetic city of {options.images} images")
        params = CityParams(
            options.images, options.queries, options.seed, (55.7047, 13.1910), None,
            options.workers or None,
        )  # fmt: skip
        make_city(world, params, overwrite=True, progress=progress)
    return world, f"demo-{name}"


def _example_matches(
    ws: Workspace, outcomes: list[Outcome], out: Path, count: int = 2
) -> list[Path]:
    """The query beside its top result for the ``count`` best-scoring right answers."""
    max_side = ws.require().max_side
    right = [o for o in outcomes if o.results and o.top_match and o.results[0].distance_m <= 80]
    right.sort(key=lambda o: -o.results[0].score)
    return [
        draw_top_match(o, max_side, out / f"match_{i}.png") for i, o in enumerate(right[:count], 1)
    ]
