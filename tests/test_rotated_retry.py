"""The rotated-query retry: a photo turned against an upright collection (no EXIF
orientation) is searched once more with the rotation filter relative to each pair."""

import json
from pathlib import Path

from flow import cli, metres, prepared
from photos import manifest, shared_data
from PIL import Image
from sqlalchemy import Engine
from sqlalchemy.engine import URL

RETRY_NOTE = "found with the rotation filter relative to each image pair"


def test_turned_queries_are_found_on_retry(engine: Engine, db_url: URL, tmp_path: Path) -> None:
    prepared(engine, db_url, tmp_path, "lund", n_max=6)
    rows = [r for r in manifest("lund").values() if r["role"] == "query"][1::4]  # 4 of 14

    def ask(photo: Path, *args: str) -> dict:  # type: ignore[type-arg]
        got = cli(db_url, tmp_path, "query", str(photo), "-c", "lund", "--json", *args)
        assert got.exit_code == 0, got.output
        answer: dict = json.loads(got.stdout)  # type: ignore[type-arg]
        return answer

    def right(answer: dict, row: dict[str, str]) -> bool:  # type: ignore[type-arg]
        est = answer["estimate"]
        return bool(est["known"]) and (
            metres(est["lat"], est["lon"], float(row["lat"]), float(row["lon"])) <= 80
        )

    plain = retried = 0
    for row in rows:
        source = shared_data() / "lund" / row["path"]
        turned = tmp_path / f"turned-{source.name}"
        with Image.open(source) as img:  # written anew: no EXIF orientation undoes it
            img.transpose(Image.Transpose.ROTATE_90).save(turned, quality=92)
        plain += right(ask(turned), row)
        again = ask(turned, "--rotated-retry")
        if right(again, row):
            retried += 1
            assert RETRY_NOTE in " ".join(again["notes"])
        upright = ask(source, "--rotated-retry")  # known at once: no retry, no note
        assert right(upright, row) and RETRY_NOTE not in " ".join(upright["notes"])
    assert plain <= 1 and retried >= len(rows) - 1, (plain, retried)
