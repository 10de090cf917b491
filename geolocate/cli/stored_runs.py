"""`geolocate evaluate --list` and `--compare`: stored runs, listed and side by side."""

import typer
from rich.console import Console
from rich.table import Column, Table

from geolocate import jsonio
from geolocate.cli.differences import print_differences
from geolocate.evaluate import paired, runs
from geolocate.evaluate.tables import INTERVAL_NOTE, pct, side_by_side

out = Console(highlight=False, soft_wrap=True)


def print_list(stored: list[runs.StoredRun], as_json: bool) -> None:
    if as_json:
        typer.echo(
            jsonio.dumps(
                [
                    {
                        "run": r.id,
                        "collection": r.collection,
                        "label": r.label,
                        "created_at": r.created_at.isoformat(),
                        "code_version": r.code_version,
                        "params": r.params,
                        **r.summary.as_dict(),
                    }
                    for r in stored
                ]
            )
        )
        return
    if not stored:
        out.print("no evaluation runs stored yet: run `geolocate evaluate --queries ...`")
        return
    table = Table("run", "when", "collection", "label", "prior", "queries", "@1", "@5", "error p50")
    for r in stored:
        s = r.summary
        table.add_row(
            str(r.id),
            r.created_at.strftime("%Y-%m-%d %H:%M"),
            r.collection,
            r.label or "",
            str(r.params.get("prior", "")),
            str(r.n_queries),
            pct(s.recall.get(1)),
            pct(s.recall.get(5)),
            "-" if s.error_median_m is None else f"{s.error_median_m:.1f} m",
        )
    out.print(table)


def print_compare(stored: list[runs.StoredRun], as_json: bool) -> None:
    sides = [paired.Side(f"run {r.id}", r.outcomes, r.summary) for r in stored]
    comparisons = paired.compare_all(sides)
    if as_json:
        against = {c.other: c.as_dict() for c in comparisons}
        typer.echo(
            jsonio.dumps(
                [
                    {
                        "run": r.id,
                        "params": r.params,
                        **r.summary.as_dict(),
                        **({"difference": against[s.name]} if s.name in against else {}),
                    }
                    for r, s in zip(stored, sides, strict=True)
                ]
            )
        )
        return
    table = Table(
        Column("measure", no_wrap=True),
        *[f"run {r.id}" + (f" ({r.label})" if r.label else "") for r in stored],
    )
    # The query set's source is a parameter; "queries" below is the summary's count.
    params = {"collection": None, "prior": "prior", "within_m": "within_m",
              "query set": "queries", "code": None}  # fmt: skip
    for name, key in params.items():
        values = []
        for r in stored:
            if name == "collection":
                values.append(r.collection)
            elif name == "code":
                values.append(r.code_version)
            else:
                values.append(str(r.params.get(key or name, "")))
        table.add_row(name, *values)
    rows = side_by_side([r.summary for r in stored])
    for measure, values in rows:
        table.add_row(measure, *values)
    out.print(table)
    out.print(INTERVAL_NOTE, markup=False)
    print_differences(out, comparisons, [m for m, _ in rows])
