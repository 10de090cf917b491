"""One self-contained HTML page of a stored evaluation run, for looking rather than reading.

The page holds the run's parameters, its summary (and ablation) tables, the plots, a table
of every query, and the best and worst queries drawn beside their top result with the
stored inlier pairs. Every image is embedded as a ``data:`` URI (plots as PNG, the photo
drawings downscaled as JPEG, which keeps a 14-query page near 1 MB) and the only style is
one inline ``<style>``, so ``index.html`` can be mailed or archived on its own.

Everything comes from the catalogue (``evaluation_runs``, ``evaluation_queries``); the
photos are read from disk only for the drawings, and a photo that has gone is named on
the page instead.
"""

import base64
import html
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy import Engine

from geolocate.catalogue import collections
from geolocate.catalogue.sql import DB
from geolocate.errors import GeolocateError, InvalidOption
from geolocate.evaluate import plots, runs
from geolocate.evaluate.forecast_plots import write_forecast_plots
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.tables import INTERVAL_NOTE, ablation_rows, summary_rows
from geolocate.features.image import DEFAULT_MAX_SIDE
from geolocate.query.draw import draw_pairs, match_label

DEFAULT_EXAMPLES = 3
DRAWING_WIDTH = 900  # px; drawings are shrunk to this before embedding
JPEG_QUALITY = 82  # photos: ~80-120 kB a drawing (a PNG of the same was ~0.4 MB)

STYLE = """
body { font-family: sans-serif; color: #222;
       margin: 2em auto; padding: 0 1.5em; max-width: 1250px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.failed td { color: #a00; }
img { max-width: 100%; height: auto; border: 1px solid #ddd; }
@media (max-width: 700px) { body { margin: 1em 0.5em; } table { font-size: 0.8em; } }
.meta { color: #555; } .note { color: #a00; }
figure { margin: 1em 0; } figcaption { font-size: 0.9em; color: #444; }
"""


@dataclass
class Example:
    """One best or worst query as shown on the page."""

    kind: str  # "best" or "worst"
    photo: str
    error_m: float | None
    drawn: bool
    note: str | None = None  # why there is no drawing


@dataclass
class Report:
    run_id: int
    path: Path
    plots: list[str] = field(default_factory=list)
    examples: list[Example] = field(default_factory=list)


def write_report(
    engine: Engine, run_id: int, out_dir: Path, examples: int = DEFAULT_EXAMPLES
) -> Report:
    """Write ``out_dir/index.html`` for a stored run: its path, the plots and examples."""
    with engine.connect() as conn:
        run = runs.load(conn, run_id)
        max_side = max_side_of(conn, run.collection)
    report = Report(run_id, out_dir / "index.html")
    with tempfile.TemporaryDirectory(prefix="geolocate-report-") as tmp:
        work = Path(tmp)
        figures = _plots(run, work / "plots")
        report.plots = [name for name, _ in figures]
        shown = pick_examples(run.outcomes, examples)
        drawings = []
        for i, (kind, outcome) in enumerate(shown):
            uri, note = _drawing(outcome, max_side, work / f"example-{i}.png")
            report.examples.append(
                Example(kind, outcome.photo, outcome.error_m, uri is not None, note)
            )
            drawings.append((kind, outcome, uri, note))
        page = _page(run, figures, drawings)
    _write(report.path, page)
    return report


def max_side_of(conn: DB, collection: str) -> int:
    """The collection's feature ``max_side``: the frame its stored keypoints are in."""
    found = collections.find(conn, collection)
    return found.max_side if found and found.feature_params else DEFAULT_MAX_SIDE


def _plots(run: runs.StoredRun, folder: Path) -> list[tuple[str, str]]:
    """(file name, data URI) of each plot of the run's outcomes."""
    if not run.outcomes:
        return []
    s = run.summary
    label = run.label or f"run {run.id}"
    written = plots.write_plots({label: run.outcomes}, s.within_m, max(s.ks), folder)
    written += write_forecast_plots(s.extra, s.within_m, folder)
    return [(p.name, _data_uri(p.read_bytes())) for p in written]


def pick_examples(outcomes: list[Outcome], n: int) -> list[tuple[str, Outcome]]:
    """The n best (smallest error) and n worst (failed, no estimate, then largest error)."""
    estimated = [o for o in outcomes if o.error is None and o.error_m is not None]
    best = sorted(estimated, key=lambda o: (o.error_m, -o.confidence))[:n]
    chosen = {id(o) for o in best}
    rest = [o for o in outcomes if id(o) not in chosen]
    worst = sorted(
        rest,
        key=lambda o: (
            o.error is None,  # failed queries first
            o.error_m is not None,  # then those with no estimate
            -(o.error_m or 0.0),
            o.confidence,
        ),
    )[:n]
    return [("best", o) for o in best] + [("worst", o) for o in worst]


def _drawing(outcome: Outcome, max_side: int, target: Path) -> tuple[str | None, str | None]:
    """(data URI of the match drawing, None) or (None, why there is none)."""
    if outcome.error is not None:
        return None, f"the query failed: {outcome.error}"
    if not outcome.results:
        return None, "no result"
    top = outcome.results[0]
    for what, path in (("query photo", outcome.photo), ("database photo", top.path)):
        if not Path(path).is_file():
            return None, f"no drawing: the {what} {path} is not on disk"
    try:
        draw_top_match(outcome, max_side, target)
    except (GeolocateError, OSError) as exc:
        return None, f"no drawing: {exc}"
    image = cv2.imread(str(target), cv2.IMREAD_COLOR)
    if image is None:
        return None, f"no drawing: cannot read back {target}"
    if image.shape[1] > DRAWING_WIDTH:
        f = DRAWING_WIDTH / image.shape[1]
        size = (DRAWING_WIDTH, max(1, round(image.shape[0] * f)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        return None, "no drawing: JPEG encoding failed"
    return _data_uri(jpeg.tobytes(), "image/jpeg"), None


def draw_top_match(outcome: Outcome, max_side: int, target: Path) -> Path:
    """The query beside its top result, with the stored inlier pairs, as a PNG."""
    top = outcome.results[0]
    pairs = np.asarray(outcome.top_match or [], dtype=float).reshape(-1, 4)
    title = f"top result: {top.score} RANSAC inliers of {top.votes} votes"
    return draw_pairs(Path(outcome.photo), Path(top.path), pairs, title, target, max_side,
                      match_label=match_label(Path(top.path), 1, top.distance_m))  # fmt: skip


def _data_uri(data: bytes, mime: str = "image/png") -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _table(header: list[str], rows: list[list[str]], numeric_from: int = 1) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = "".join(
            f'<td class="num">{_e(c)}</td>' if i >= numeric_from else f"<td>{_e(c)}</td>"
            for i, c in enumerate(row)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def param_rows(params: dict[str, Any], prefix: str = "") -> list[list[str]]:
    """The run's parameters as (name, value) rows: nested settings flattened to
    ``match.checks``, lists joined, nothing shown as raw JSON."""
    rows: list[list[str]] = []
    for key in sorted(params):
        value, name = params[key], f"{prefix}{key}"
        if isinstance(value, dict) and value:
            rows += param_rows(value, f"{name}.")
        elif isinstance(value, (list, tuple)):
            rows.append([name, ", ".join(map(str, value)) if value else "none"])
        else:
            rows.append([name, "-" if value is None else str(value)])
    return rows


def plot_caption(name: str, within_m: float) -> str:
    """What a plot shows, in words (not its file name)."""
    captions = {
        "recall_at_k.png": f"Recall within {within_m:g} m against k: the share of all queries "
        f"with a result within {within_m:g} m of the truth among their top k results.",
        "precision_at_k.png": "Precision@k: the share of the queries with known true matches "
        "that have one among their top k results.",
        "coverage.png": f"Precision against coverage: as the confidence threshold falls, more "
        f"queries are answered (x) and fewer of the answers lie within {within_m:g} m (y).",
        "reliability.png": f"Reliability: in each confidence bin, the share of answers within "
        f"{within_m:g} m (a calibrated confidence lies on the diagonal; ECE is the mean gap), "
        "and precision against coverage for the calibrated score and the inlier-lead curve "
        "(stars: where each says 'known').",
        "nearest_db.png": "Coverage of the database: the distance from each query to the "
        "nearest database photo; queries beyond the dotted line are hardly answerable.",
    }
    return captions.get(name, name) + " Shaded: the 95% interval."


def _opt(value: float | int | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def _query_rows(run: runs.StoredRun) -> str:
    within = run.summary.within_m
    header = [
        "photo",
        "error",
        "confidence",
        "known",
        f"first within {within:g} m",
        "first match",
        "seconds",
        "top result",
        "note",
    ]
    rows = []
    for o in run.outcomes:
        cells = [
            Path(o.photo).name,
            "-" if o.error_m is None else f"{o.error_m:.1f} m",
            f"{o.confidence:.2f}",
            "yes" if o.known else "no",
            _opt(o.first_within(within), "d"),
            _opt(o.first_match(), "d") if o.matches_known else "n/a",
            f"{o.seconds:.2f}",
            Path(o.results[0].path).name if o.results else "-",
            o.error or "",
        ]
        klass = ' class="failed"' if o.error else ""
        tds = "".join(
            f'<td class="num">{_e(c)}</td>' if i in (1, 2, 4, 5, 6) else f"<td>{_e(c)}</td>"
            for i, c in enumerate(cells)
        )
        rows.append(f"<tr{klass}>{tds}</tr>")
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def _example_html(kind: str, o: Outcome, uri: str | None, note: str | None) -> str:
    error = "no estimate" if o.error_m is None else f"error {o.error_m:.1f} m"
    top = f", top result {Path(o.results[0].path).name}" if o.results else ""
    caption = (
        f"{kind}: {Path(o.photo).name}: {error}, confidence {o.confidence:.2f}"
        f"{', known' if o.known else ', unknown'}{top}"
    )
    body = (
        f'<img src="{uri}" alt="{_e(Path(o.photo).name)} beside its top result">'
        if uri
        else f'<p class="note">{_e(note or "no drawing")}</p>'
    )
    return f"<figure>{body}<figcaption>{_e(caption)}</figcaption></figure>"


def _page(
    run: runs.StoredRun,
    figures: list[tuple[str, str]],
    drawings: list[tuple[str, Outcome, str | None, str | None]],
) -> str:
    s = run.summary
    title = f"Evaluation run {run.id}" + (f": {run.label}" if run.label else "")
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        '<p class="meta">'
        + _e(
            f"collection {run.collection} · "
            + run.created_at.strftime("%Y-%m-%d %H:%M %Z").strip()
            + f" · code {run.code_version} · {run.n_queries} queries"
        )
        + "</p>",
        "<h2>Parameters</h2>",
        _table(["parameter", "value"], param_rows(run.params), 2),
        "<h2>Summary</h2>",
        _table(["measure", "value"], [list(r) for r in summary_rows(s)]),
        f'<p class="meta">{_e(INTERVAL_NOTE)}; the plots shade the same intervals.</p>',
    ]
    ablation = s.extra.get("ablation")
    if ablation:  # in stage order (runs.load restores it)
        parts += [
            "<h2>Ablation</h2>",
            _table(
                ["stage", *[f"@{k}" for k in s.ks], "precision@1"],
                ablation_rows(ablation, s.ks, s),
            ),
        ]
    if figures:
        parts.append("<h2>Plots</h2>")
        parts += [
            f'<figure><img src="{uri}" alt="{_e(plot_caption(name, s.within_m))}">'
            f"<figcaption>{_e(plot_caption(name, s.within_m))}</figcaption></figure>"
            for name, uri in figures
        ]
    parts += ["<h2>Queries</h2>", _query_rows(run)]
    for kind, heading in (("best", "Best queries"), ("worst", "Worst queries")):
        chosen = [d for d in drawings if d[0] == kind]
        if chosen:
            parts.append(f"<h2>{heading}</h2>")
            parts += [_example_html(*d) for d in chosen]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _write(path: Path, page: str) -> None:
    """Write the page whole or not at all (a temporary file renamed over it)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".index-", suffix=".html", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(page)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise InvalidOption(
            "out_dir", str(path.parent), f"cannot be written ({exc.strerror or exc})"
        ) from None
