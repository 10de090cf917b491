"""`geolocate report`: the HTML page of a stored evaluation run, on real Lund photos."""

import base64
import csv
import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from flow import cli
from photos import manifest, shared_data, truncated
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL

from geolocate.evaluate import runs
from geolocate.evaluate.intervals import wilson
from geolocate.evaluate.metrics import Outcome
from geolocate.evaluate.report import pick_examples
from geolocate.ingest.pipeline import IngestOptions, ingest
from geolocate.workspace import Workspace

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"


class Page(HTMLParser):
    """The rows of every table, and each <img> src under the <h2> it follows."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[list[str]] = []
        self.images: list[tuple[str, str]] = []  # (section, src)
        self.section = ""
        self.captions: list[tuple[str, str]] = []
        self.notes: list[tuple[str, str]] = []
        self.tags: set[str] = set()
        self._text: list[str] | None = None
        self._row: list[str] | None = None
        self._in: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        if tag == "tr":
            self._row = []
        elif tag in ("td", "th", "h2", "figcaption") or (tag == "p" and ("class", "note") in attrs):
            self._text, self._in = [], tag
        elif tag == "img":
            self.images.append((self.section, dict(attrs).get("src") or ""))

    def handle_data(self, data: str) -> None:
        if self._text is not None:
            self._text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if self._text is None or tag != self._in:
            if tag == "tr" and self._row is not None:
                self.rows.append(self._row)
                self._row = None
            return
        value = "".join(self._text)
        self._text = None
        if tag in ("td", "th") and self._row is not None:
            self._row.append(value)
        elif tag == "h2":
            self.section = value
        elif tag == "figcaption":
            self.captions.append((self.section, value))
        elif tag == "p":
            self.notes.append((self.section, value))


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    return page


def decoded_png(src: str, mime: str = "image/png") -> np.ndarray:
    prefix = f"data:{mime};base64,"
    assert src.startswith(prefix), src[:40]
    data = base64.b64decode(src[len(prefix) :], validate=True)
    assert data.startswith(PNG_SIGNATURE if mime == "image/png" else JPEG_SIGNATURE)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 50 and image.shape[1] > 50
    assert image.std() > 1  # not a blank canvas
    return image


def query_set(engine: Engine, dest: Path) -> Path:
    """Copies of the Lund queries in a CSV, true matches = the db photos on either side,
    and 28.jpg truncated so that one query fails."""
    with engine.connect() as conn:
        db_paths = {
            Path(p).name: p for p in conn.execute(text("SELECT source_path FROM images")).scalars()
        }
    dest.mkdir()
    rows = []
    for name, row in sorted(manifest("lund").items()):
        if row["role"] != "query":
            continue
        source = shared_data() / "lund" / row["path"]
        if name == "28.jpg":
            truncated(source, dest / name)
        else:
            shutil.copyfile(source, dest / name)
        n = int(Path(name).stem)
        matches = [db_paths[f"{m:02d}.jpg"] for m in (n - 1, n + 1) if f"{m:02d}.jpg" in db_paths]
        rows.append([name, row["lat"], row["lon"], "query", ";".join(matches)])
    with open(dest / "queries.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["path", "lat", "lon", "role", "matches"])
        writer.writerows(rows)
    return dest / "queries.csv"


@pytest.mark.slow
def test_report_of_a_lund_run(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    data = tmp_path / "data"
    summary = ingest(
        Workspace(engine, data, "lund"),
        [shared_data() / "lund" / "manifest.csv"],
        IngestOptions(role="db", workers=2),
    )
    assert summary.failures == []
    for args in (
        ["cells", "build", "-c", "lund", "--n-max", "6"],
        ["index", "build", "-c", "lund"],
    ):
        done = cli(db_url, data, *args)
        assert done.exit_code == 0, done.output
    queries = query_set(engine, tmp_path / "queries")
    args = ["evaluate", "-c", "lund", "--queries", str(queries), "--label", "a <b>", "--json"]
    evaluated = cli(db_url, data, *args)
    assert evaluated.exit_code == 0, evaluated.output
    run_id = json.loads(evaluated.stdout)["run"]
    with engine.connect() as conn:
        stored = runs.load(conn, run_id)

    out = tmp_path / "report"
    made = cli(db_url, data, "report", str(run_id), "-o", str(out))
    assert made.exit_code == 0, made.output
    index = out / "index.html"
    assert str(index) in made.output
    assert sorted(p.name for p in out.iterdir()) == ["index.html"]
    page = parse(index)
    source = index.read_text(encoding="utf-8")
    # Nothing is fetched: no scripts, links or URLs outside the embedded images (whose
    # base64 text can spell "http" by chance).
    text_only = re.sub(r"data:image/(png|jpeg);base64,[A-Za-z0-9+/=]+", "", source)
    assert "<script" not in text_only and "<link" not in text_only and "http" not in text_only
    assert "a &lt;b&gt;" in source and "<b>" not in source  # the label is escaped

    # The summary table shows the stored summary.
    values = {r[0]: r[1] for r in page.rows if len(r) == 2}
    # Each share with its 95% Wilson interval over its queries (14 here).
    at1 = stored.summary.recall[1]
    low, high = (100 * v for v in wilson(round(14 * at1), 14).as_list())  # type: ignore[union-attr]
    assert values["within 80 m @1"] == f"{100 * at1:.1f}% [{low:.1f}, {high:.1f}]"
    assert values["queries"] == "14 (1 failed)"
    assert stored.summary.precision is not None
    assert values["queries with known matches"] == "14"
    p1 = stored.summary.precision[1]
    assert values["precision@1"].startswith(f"{100 * p1:.1f}% [")
    assert "95% Wilson interval" in source

    # Every image is embedded, valid and not blank: five PNG plots (with the reliability
    # diagram and the coverage of the database), six JPEG drawings.
    sections = [s for s, _ in page.images]
    assert sections.count("Plots") == 5
    assert sections.count("Best queries") == 3
    for section, src in page.images:
        decoded_png(src, "image/png" if section == "Plots" else "image/jpeg")
    drawing = decoded_png(next(src for s, src in page.images if s == "Best queries"), "image/jpeg")
    assert drawing.shape[1] > drawing.shape[0]  # query beside its match
    # A phone shows it at its own width; 14 queries with six drawings weigh well under 1.5 MB
    # (3.2 MB when the drawings were PNGs).
    assert '<meta name="viewport" content="width=device-width, initial-scale=1">' in source
    assert index.stat().st_size < 1_500_000, index.stat().st_size
    # Plot captions say what the plot shows, not its file name.
    plot_captions = [c for s, c in page.captions if s == "Plots"]
    assert len(plot_captions) == 5 and not any(".png" in c for c in plot_captions)
    assert plot_captions[0].startswith("Recall within 80 m against k")
    # Parameters are rows of a table, nested settings flattened, no raw JSON.
    params = {r[0]: r[1] for r in page.rows if len(r) == 2}
    assert params["match.k"] == "4" and params["ks"] == "1, 5, 10, 20, 50"
    assert not any(v.startswith(("{", "[")) for v in params.values())

    # The per-query table has every query; the failed one is among the worst, with its reason.
    query_rows = [r for r in page.rows if len(r) == 9 and r[0].endswith(".jpg")]
    assert [r[0] for r in query_rows] == sorted(p.name for p in queries.parent.glob("*.jpg"))
    best = [c for s, c in page.captions if s == "Best queries"]
    assert len(best) == 3
    errors = sorted(o.error_m for o in stored.outcomes if o.error_m is not None)
    assert f"error {errors[0]:.1f} m" in best[0]
    worst_notes = [n for s, n in page.notes if s == "Worst queries"]
    assert any("the query failed" in n and "28.jpg" in n for n in worst_notes)

    # A query photo gone from disk: the page says so instead of failing.
    gone = Path(min(stored.outcomes, key=lambda o: o.error_m or 1e9).photo)
    gone.unlink()
    again = cli(db_url, data, "report", str(run_id), "-o", str(out), "--json")
    assert again.exit_code == 0, again.output
    answer = json.loads(again.stdout)
    assert answer["path"] == str(index)
    assert answer["plots"] == [
        "recall_at_k.png",
        "precision_at_k.png",
        "coverage.png",
        "reliability.png",
        "nearest_db.png",
    ]
    missing = next(e for e in answer["examples"] if e["photo"] == str(gone))
    assert not missing["drawn"] and "not on disk" in missing["note"]
    page = parse(index)
    assert any(s == "Best queries" and str(gone) in n for s, n in page.notes)
    assert [s for s, _ in page.images].count("Best queries") == 2


def test_unknown_run_is_one_line(db_url: URL, tmp_path: Path) -> None:
    result = cli(db_url, tmp_path, "report", "99", "-o", str(tmp_path / "r"))
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "no evaluation run 99" in lines[0], result.output
    assert not (tmp_path / "r").exists()


def _outcome(name: str, error_m: float | None, failed: bool = False) -> Outcome:
    return Outcome(
        photo=name,
        truth_lat=55.7,
        truth_lon=13.2,
        prior=None,
        results=[],
        est_lat=None if error_m is None else 55.7,
        est_lon=None if error_m is None else 13.2,
        error_m=error_m,
        confidence=0.9,
        known=error_m is not None,
        seconds=0.1,
        n_cells=1,
        matches_known=False,
        error="bad photo" if failed else None,
    )


def test_examples_pick_best_and_worst() -> None:
    outcomes = [
        _outcome("a", 5.0),
        _outcome("b", None),
        _outcome("c", 1.0),
        _outcome("d", 300.0),
        _outcome("e", None, failed=True),
        _outcome("f", 40.0),
    ]
    chosen = [(kind, o.photo) for kind, o in pick_examples(outcomes, 2)]
    assert chosen == [("best", "c"), ("best", "a"), ("worst", "e"), ("worst", "b")]
    # Few queries: none is shown twice.
    few = pick_examples(outcomes[:2], 3)
    assert [(k, o.photo) for k, o in few] == [("best", "a"), ("worst", "b")]
