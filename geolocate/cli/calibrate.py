"""`geolocate calibrate`: a confidence that is a probability, learned from the collection."""

from typing import Annotated

import typer
from rich.console import Console

from geolocate import jsonio
from geolocate.cli.context import settings_of
from geolocate.cli.options import ID_MAX, AsJson, Collection, MemoryBudget, Quiet, Verbose, Workers
from geolocate.cli.progress import Reporter
from geolocate.parallel import workers_or_all
from geolocate.query.pipeline import DEFAULT_MEMORY_BUDGET, QueryOptions
from geolocate.words import plural
from geolocate.workspace import Workspace

out = Console(highlight=False, soft_wrap=True)


def calibrate(
    ctx: typer.Context,
    collection: Collection = None,
    sample: Annotated[
        int,
        typer.Option(
            "--sample", help="Database photos to query (a seeded pick).", min=1, max=ID_MAX
        ),
    ] = 100,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the pick.", min=0, max=ID_MAX)] = 0,
    within_m: Annotated[
        float,
        typer.Option("--within", help="An answer this close (m) to the truth is right.", min=0),
    ] = 80.0,
    target_precision: Annotated[
        float,
        typer.Option(
            "--precision",
            help="Share of 'known' answers that should be right: picks the threshold.",
            min=0.0,
            max=1.0,
        ),
    ] = 0.95,
    place_out: Annotated[
        float,
        typer.Option(
            "--place-out",
            help="Share of the sample queried again with every photo within --within left "
            "out (a place the collection lacks).",
            min=0.0,
            max=1.0,
        ),
    ] = 0.25,
    duplicate_deg: Annotated[
        float,
        typer.Option(
            "--duplicate-deg",
            help="Photos within 5 m facing within this many degrees are left out with the "
            "photo (180: every photo at its position).",
            min=0.0,
            max=180.0,
        ),
    ] = 20.0,
    workers: Workers = 1,
    memory_budget_mb: MemoryBudget = DEFAULT_MEMORY_BUDGET >> 20,
    as_json: AsJson = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Learn the collection's confidence from its own photos, and store it.

    Queries a sample of the database photos, each with itself and its near-duplicates
    (within 5 m, facing alike) left out, fits the probability that an answer is within
    --within m, and picks the threshold at which answers are right with --precision.
    Queries of the collection then report that probability as their confidence, and
    'known' above the threshold. Run it again after large ingests: each run is a new
    version, the latest serves.

    Example: geolocate calibrate -c lund --sample 300 -j 2
    """
    from geolocate.calibrate.stage import CalibrateOptions
    from geolocate.calibrate.stage import calibrate as run

    options = CalibrateOptions(
        sample=sample,
        seed=seed,
        within_m=within_m,
        target_precision=target_precision,
        place_out=place_out,
        duplicate_deg=duplicate_deg,
        workers=workers_or_all(workers),
        query=QueryOptions(memory_budget=memory_budget_mb << 20),
    )
    ws = Workspace.open(settings_of(ctx), collection)
    with Reporter(quiet=quiet, verbose=verbose) as progress:
        report = run(ws, options, progress)
    s, m = report.summary, report.model
    if as_json:
        typer.echo(jsonio.dumps({"collection": report.collection, "version": report.version,
                                 "model": m.as_dict(), "summary": s}, indent=1))  # fmt: skip
        return

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.0f}%"

    out.print(
        f"calibration {report.version} of {report.collection!r}: "
        f"{plural(s['queries'], 'query', 'queries')} ({s['place_out']} with their place left "
        f"out), {s['right']} right within {m.within_m:g} m, in {s['seconds']:.1f} s"
    )
    out.print(
        f"  known at confidence >= {m.threshold:.2f} (target precision {pct(m.target_precision)})"
        f": held-out answered {pct(s['answered'])}, precision {pct(s['answered_precision'])}, "
        f"ECE {s['held_out_ece']:.3f}"
    )
    out.print(
        f"  before (today's curve, >= 0.5): answered {pct(s['curve_answered'])}, "
        f"precision {pct(s['curve_precision'])}"
    )
