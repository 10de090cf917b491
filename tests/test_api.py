"""The Python API: the README's worked example, run as written on the Lund photos."""

import os
import re
import subprocess
import sys
from pathlib import Path

from photos import REPO, shared_data
from sqlalchemy.engine import URL


def readme_example() -> str:
    """The first ```python block of the README's "Python API" section."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    section = readme.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    found = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert found is not None, "the README's Python API section has no python block"
    return found.group(1)


def test_the_readme_example_runs_as_written(db_url: URL, data_dir: Path, tmp_path: Path) -> None:
    (tmp_path / "lund").symlink_to(shared_data() / "lund")  # the example's relative paths
    script = tmp_path / "example.py"
    script.write_text(readme_example())
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    env["GEOLOCATE_DATABASE_URL"] = db_url.render_as_string(hide_password=False)
    env["GEOLOCATE_DATA_DIR"] = str(data_dir)
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr == ""  # the library prints nothing; progress is the caller's choice
    lines = done.stdout.splitlines()
    assert lines[0].startswith("<IngestSummary 'lund': 15 ingested")
    assert "14 rows of other roles skipped" in lines[0]
    assert lines[1].startswith("<BuildReport 'lund': dynamic set version 1")
    assert lines[3].startswith("<QueryResult 02.jpg: 55.69") and "best " in lines[3]
    lat, lon, path = lines[4].split()
    assert path.endswith(".jpg") and "lund" in path
    assert abs(float(lat) - 55.6982417) < 3e-4 and abs(float(lon) - 13.1952) < 5e-4
    assert lines[5].startswith("<EvaluationJob run 1: 14 queries, within 80 m @1 100%")
    assert lines[6].startswith("{1: 1.0") and lines[7] == "15"
    # Every result prints in one short line, not thousands of array values.
    assert all(len(line) < 300 for line in lines if not line.startswith("[<BuildResult"))
    assert lines[2].startswith("[<BuildResult cell ") and "..." not in lines[2]
