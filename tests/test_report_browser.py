"""The report page in a real browser: headless Chromium renders it to a screenshot.

Chromium is an optional test dependency (`apt-get install chromium`; scripts/bootstrap.sh
installs it with GEOLOCATE_BROWSER_TESTS=1): without it this test is skipped.
"""

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import pytest
from flow import cli, prepared
from photos import shared_data
from sqlalchemy import Engine
from sqlalchemy.engine import URL

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WIDTH, HEIGHT = 1200, 2000


def screenshot(page: Path, out: Path) -> None:
    """Headless Chromium's screenshot of ``page``: nothing fetched, a throwaway profile."""
    assert CHROMIUM is not None
    with tempfile.TemporaryDirectory(prefix="glt-chromium-") as profile:
        done = subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                f"--user-data-dir={profile}",
                f"--screenshot={out}",
                f"--window-size={WIDTH},{HEIGHT}",
                page.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert done.returncode == 0 and out.is_file(), done.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (optional)")
def test_the_report_renders_in_chromium(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    data = tmp_path / "data"
    prepared(engine, db_url, data, "lund", n_max=6)
    evaluated = cli(
        db_url, data, "evaluate", "-c", "lund", "--queries", str(shared_data() / "lund"), "--json"
    )
    assert evaluated.exit_code == 0, evaluated.output
    run_id = json.loads(evaluated.stdout)["run"]
    made = cli(db_url, data, "report", str(run_id), "-o", str(tmp_path / "report"))
    assert made.exit_code == 0, made.output

    shot = tmp_path / "report.png"
    screenshot(tmp_path / "report" / "index.html", shot)
    if keep := os.environ.get("TEST_ARTIFACTS_DIR"):  # for a person to look at
        shutil.copytree(tmp_path / "report", Path(keep) / "report", dirs_exist_ok=True)
        shutil.copyfile(shot, Path(keep) / "report.png")
    image = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert image is not None and image.shape == (HEIGHT, WIDTH)
    # The page drew text and pictures, not a blank or an error page: the first screen has
    # dark ink (text) and mid-tones (the plots' bands and lines).
    top = image[: HEIGHT // 2]
    assert (top < 80).mean() > 0.005
    assert ((top > 100) & (top < 230)).mean() > 0.01
    # Nothing touches the window's left edge: the body keeps a margin at this width.
    assert (image[:, :15] > 240).mean() > 0.99
