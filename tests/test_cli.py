"""The `geolocate` command line: help texts, the db commands, and one-line errors."""

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
import typer
from sqlalchemy import Engine, text
from sqlalchemy.engine import URL
from typer.testing import CliRunner

from geolocate.cli import app

runner = CliRunner()


def command_paths() -> Iterator[list[str]]:
    def walk(
        command: typer.core.TyperGroup | typer.core.TyperCommand, path: list[str]
    ) -> Iterator[list[str]]:
        yield path
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk(sub, [*path, name])

    yield from walk(typer.main.get_command(app), [])


def run(*args: str) -> "typer.testing.Result":
    return runner.invoke(app, list(args))


def url_arg(url: URL) -> str:
    return url.render_as_string(hide_password=False)


@pytest.mark.parametrize("path", list(command_paths()), ids=lambda p: " ".join(p) or "geolocate")
def test_every_command_has_help_with_an_example(path: list[str]) -> None:
    result = run(*path, "--help")
    assert result.exit_code == 0, result.output
    assert "Usage:" in result.output
    assert "example" in result.output.lower() or "geolocate db status" in result.output


def test_root_help_lists_each_group_with_an_example() -> None:
    result = run("--help")
    for group in typer.main.get_command(app).commands:  # type: ignore[attr-defined]
        assert f"geolocate {group} " in result.output


@pytest.mark.slow
def test_status_on_an_empty_data_dir_brings_up_the_embedded_postgis(data_dir: Path) -> None:
    result = run("--data-dir", str(data_dir), "db", "status", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["database"] == "embedded"
    assert report["schema_revision"] == report["schema_head"]
    assert report["schema_up_to_date"] is True
    assert report["postgis_version"].startswith("3.")
    assert report["socket_dir"] == str(data_dir / "pg" / "run")

    url = run("--data-dir", str(data_dir), "db", "url").stdout.strip()
    with psycopg.connect(url) as conn:  # the printed URL works as a libpq URL
        assert conn.execute("SELECT count(*) FROM collections").fetchone() == (0,)

    assert "stopped" in run("--data-dir", str(data_dir), "db", "stop").output
    assert "was not running" in run("--data-dir", str(data_dir), "db", "stop").output
    assert "started" in run("--data-dir", str(data_dir), "db", "start").output
    assert "already running" in run("--data-dir", str(data_dir), "db", "start").output


@pytest.mark.slow
def test_the_data_dir_comes_from_the_environment(
    data_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("GEOLOCATE_DATA_DIR", str(data_dir))
    result = run("db", "start")
    assert result.exit_code == 0, result.output
    assert str(data_dir / "pg" / "run") in result.output


@pytest.mark.slow
def test_migration_commands_on_an_external_database(empty_db_url: URL) -> None:
    db = ["--database-url", url_arg(empty_db_url), "db"]
    assert "empty" in run(*db, "current").output
    check = run(*db, "check")
    assert check.exit_code == 1 and "geolocate db upgrade" in check.output
    assert run(*db, "upgrade").exit_code == 0
    assert "(head)" in run(*db, "current").output
    ok = run(*db, "check")
    assert ok.exit_code == 0 and "schema OK" in ok.output
    assert run(*db, "downgrade", "base").exit_code == 0
    assert "empty" in run(*db, "current").output


def test_status_reports_an_external_database_that_is_behind(empty_db_url: URL) -> None:
    result = run("--database-url", url_arg(empty_db_url), "db", "status")
    assert result.exit_code == 0, result.output
    assert "external" in result.output
    assert "run `geolocate db upgrade`" in result.output


def test_unknown_schema_revision_suggests_upgrade(db_url: URL, engine: Engine) -> None:
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = 'f00dfeed'"))
    result = run("--database-url", url_arg(db_url), "db", "upgrade")
    assert result.exit_code == 1
    assert "f00dfeed" in result.output and "unknown to this geolocate" in result.output
    assert "geolocate db upgrade" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_embedded_commands_refuse_when_a_url_is_configured(db_url: URL) -> None:
    result = run("--database-url", url_arg(db_url), "db", "start")
    assert result.exit_code == 2
    assert "GEOLOCATE_DATABASE_URL" in result.output


# -- errors through the real console script: one line on stderr, non-zero exit, no traceback


def geolocate(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name("geolocate")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("GEOLOCATE_")}
    return subprocess.run(
        [str(script), *args],
        capture_output=True,
        text=True,
        env={**clean, **(env or {})},
        timeout=120,
    )


def assert_one_line_error(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment.lower() in lines[0].lower(), lines[0]


@pytest.mark.slow
def test_unreachable_database_url_names_host_and_port() -> None:
    result = geolocate(
        "--database-url", "postgresql://someone:s3cret@127.0.0.1:9/db", "db", "current"
    )
    assert_one_line_error(result, "127.0.0.1:9", "connection refused", "GEOLOCATE_DATABASE_URL")
    assert "s3cret" not in result.stderr


@pytest.mark.slow
def test_unresolvable_database_host_is_one_line() -> None:
    result = geolocate("--database-url", "postgresql://u@no-such-host.invalid/db", "db", "status")
    assert_one_line_error(result, "no-such-host.invalid:5432")


@pytest.mark.slow
def test_non_postgres_url_is_refused() -> None:
    result = geolocate("--database-url", "mysql://u@localhost/db", "db", "current")
    assert_one_line_error(result, "PostgreSQL URL")
    assert result.returncode == 2


@pytest.mark.slow
def test_missing_postgresql_names_the_install_command(tmp_path: Path) -> None:
    result = geolocate(
        "db",
        "status",
        env={"GEOLOCATE_PG_BINDIR": str(tmp_path), "GEOLOCATE_DATA_DIR": str(tmp_path / "d")},
    )
    assert_one_line_error(result, "apt-get install postgresql", str(tmp_path))


def test_unwritable_data_dir_is_named(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = geolocate("--data-dir", str(blocker / "sub"), "db", "status")
    assert_one_line_error(result, str(blocker / "sub"), "not writable")


@pytest.mark.parametrize(
    "args",
    [
        ["ingest", "--report"],
        ["features", "extract"],
        ["cells", "build"],
        ["cells", "update"],
        ["cells", "stats"],
        ["cells", "export"],
        ["index", "build"],
        ["query", "PHOTO"],
        ["evaluate", "--queries", "LUND"],
        ["calibrate"],
    ],
)
def test_a_missing_collection_is_one_error_from_every_command(
    engine: Engine, db_url: URL, data_dir: Path, args: list[str]
) -> None:
    from photos import photo, shared_data

    with engine.begin() as conn:
        for name in ("lund", "city"):
            conn.execute(
                text("INSERT INTO collections (name, srid) VALUES (:n, 32633)"), {"n": name}
            )
    known = {"PHOTO": str(photo("lund", "02.jpg")), "LUND": str(shared_data() / "lund")}
    argv = [known.get(a, a) for a in args]
    result = runner.invoke(
        app, ["--database-url", url_arg(db_url), "--data-dir", str(data_dir), *argv, "-c", "nope"]
    )
    assert result.exit_code == 1, result.output
    assert result.output == "error: collection 'nope' does not exist (known: city, lund)\n"


@pytest.mark.slow
def test_synth_positions_into_a_missing_folder_is_one_line() -> None:
    result = geolocate("synth", "positions", "/nonexistent/x.csv", "--count", "10")
    assert_one_line_error(result, "cannot write /nonexistent/x.csv", "no such file or directory")
    assert result.returncode == 2


@pytest.mark.slow
def test_db_url_over_tcp_says_how_psql_gets_the_password(data_dir: Path) -> None:
    import socket

    with socket.socket() as s:  # a free port for the embedded server's TCP listener
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {"GEOLOCATE_DATA_DIR": str(data_dir), "GEOLOCATE_EMBEDDED_TCP_PORT": str(port)}
    masked = geolocate("db", "url", env=env)
    assert masked.returncode == 0, masked.stderr
    assert ":***@127.0.0.1:" in masked.stdout
    assert "--show-password" in masked.stderr and ".pgpass" in masked.stderr
    with pytest.raises(psycopg.OperationalError):
        psycopg.connect(masked.stdout.strip(), connect_timeout=5)
    shown = geolocate("db", "url", "--show-password", env=env)
    assert shown.stderr == ""
    with psycopg.connect(shown.stdout.strip()) as conn:  # what the hint says works
        assert conn.execute("SELECT count(*) FROM collections").fetchone() == (0,)


@pytest.mark.slow
def test_ingest_names_the_option_that_raises_the_pixel_limit(db_url: URL, tmp_path: Path) -> None:
    from photos import bomb

    folder = tmp_path / "photos"
    folder.mkdir()
    bomb(folder / "bomb.png")
    result = geolocate(
        "--database-url", url_arg(db_url), "--data-dir", str(tmp_path / "d"), "ingest",
        str(folder), "-c", "c", "-q",
    )  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert "failed (too-large)" in result.stderr and "--max-pixels" in result.stderr


# -- one meaning per letter, help, ranges, choices, old spellings


def options_of(path: list[str]) -> list:  # type: ignore[type-arg]
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]  # type: ignore[attr-defined]
    return [p for p in command.params if p.param_type_name == "option"]


LONG_COMMANDS = [
    ["ingest"], ["features", "extract"], ["cells", "build"], ["cells", "update"],
    ["index", "build"], ["query"], ["evaluate"], ["calibrate"], ["demo"], ["synth", "city"],
    ["synth", "positions"],
]  # fmt: skip


def test_no_short_flag_means_two_things() -> None:
    meanings: dict[str, set[str]] = {}
    for path in command_paths():
        try:
            params = options_of(path)
        except AttributeError:  # a group
            continue
        for param in params:
            longs = sorted(o for o in param.opts if o.startswith("--"))
            for short in (o for o in param.opts if not o.startswith("--")):
                meanings.setdefault(short, set()).add(longs[0] if longs else param.name)
    assert {s: m for s, m in meanings.items() if len(m) > 1} == {}
    assert meanings["-o"] == {"--output"} and meanings["-q"] == {"--quiet"}
    assert meanings["-j"] == {"--workers"} and meanings["-c"] == {"--collection"}
    assert meanings["-k"] == {"--top-k"} and meanings["-v"] == {"--verbose"}


@pytest.mark.parametrize("path", LONG_COMMANDS, ids=" ".join)
def test_every_long_command_has_quiet_and_verbose(path: list[str]) -> None:
    flags = {o for p in options_of(path) for o in p.opts}
    assert {"-q", "--quiet", "-v", "--verbose"} <= flags


def test_the_collection_option_is_the_same_everywhere() -> None:
    for path in command_paths():
        try:
            params = options_of(path)
        except AttributeError:
            continue
        for param in params:
            if "--collection" in param.opts:
                assert param.opts == ["--collection", "-c"] and not param.required, path
                assert param.default is None, path  # the catalogue's only collection


@pytest.mark.parametrize(
    ("path", "listed"),
    [
        (["cells", "build"], ["dynamic", "fixed", "images", "features"]),
        (["cells", "export"], ["geojson", "json"]),
        (["ingest"], ["all", "db", "query"]),
    ],
)
def test_choices_are_listed_in_help(path: list[str], listed: list[str]) -> None:
    shown = run(*path, "--help").output
    for choice in listed:
        assert choice in shown


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["evaluate", "--within", "-5"], "'--within'"),
        (["evaluate", "--min-confidence", "7"], "'--min-confidence'"),
        (["query", "x.jpg", "--top-k", "0"], "'--top-k'"),
        (["index", "build", "-j", "-1"], "'--workers' / '-j'"),
        (["cells", "build", "--connections", "0"], "'--connections'"),
    ],
)
def test_numbers_are_range_checked_on_one_line(args: list[str], needle: str) -> None:
    result = run(*args)
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: Invalid value for " + needle)
    assert lines[0].endswith("-h` lists the options)")


def test_old_spellings_are_rewritten_with_one_warning(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from geolocate.cli.deprecated import rewrite

    assert rewrite("evaluate", ["-q", "photos/", "--k=1,5", "--out", "o", "--", "--k"]) == [
        "--queries", "photos/", "--top-k=1,5", "--output", "o", "--", "--k"
    ]  # fmt: skip
    assert rewrite("evaluate", ["-q", "--compare", "3", "4"]) == ["-q", "--compare", "3", "4"]
    assert rewrite("cells build", ["--workers", "3"]) == ["--connections", "3"]
    assert rewrite("ingest", ["-q", "photos/"]) == ["-q", "photos/"]  # -q was always --quiet
    warned = capsys.readouterr().err
    assert "warning: --k is deprecated and goes in the next release: use --top-k" in warned
    assert "warning: --workers is deprecated" in warned and "use --connections" in warned


def test_json_floats_are_rounded_and_never_nan() -> None:
    from geolocate import jsonio

    assert jsonio.dumps({"a": 8.222000000000001, "b": [0.1 + 0.2, float("nan")]}) == (
        '{"a": 8.222, "b": [0.3, null]}'
    )
    assert json.loads(jsonio.dumps(55.6981667)) == 55.6981667  # coordinates keep every digit


def test_counts_read_as_words() -> None:
    from geolocate.words import plural

    assert [plural(n, "cell") for n in (0, 1, 2, 1500)] == [
        "0 cells", "1 cell", "2 cells", "1,500 cells"
    ]  # fmt: skip
    assert plural(1, "query", "queries") == "1 query" and plural(3, "query", "queries").endswith(
        "queries"
    )


def test_import_geolocate_stays_cheap() -> None:
    probe = (
        "import sys, geolocate; assert callable(geolocate.open); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'sqlalchemy', 'numpy', 'cv2', 'typer', 'pydantic', 'psycopg', 'matplotlib'}))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_status_shows_the_libpq_url(db_url: URL) -> None:
    result = run("--database-url", url_arg(db_url), "db", "status", "--json")
    assert result.exit_code == 0, result.output
    shown = json.loads(result.stdout)["url"]
    assert shown.startswith("postgresql://") and "+psycopg" not in shown
    with psycopg.connect(shown) as conn:  # what psql would be given
        assert conn.execute("SELECT 1").fetchone() == (1,)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["calibrate", "--sample", "99999999999999999999999"], "'--sample'"),
        (["report", "99999999999999999999"], "'RUN'"),
        (["evaluate", "--compare", "99999999999999999999", "3"], "'run_ids'"),
    ],
)
def test_numbers_past_the_catalogues_integers_are_usage_errors(args: list[str], name: str) -> None:
    """They were NumericValueOutOfRange tracebacks from PostgreSQL; now click refuses them
    before any database is touched, naming the option and the range."""
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert f"Invalid value for {name}" in result.output
    assert "2147483647" in result.output and "Traceback" not in result.output


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("", "is empty"),
        ("   ", "is blank"),
        ("a\nb", "holds control or bidirectional characters"),
        ("a\tb", "holds control or bidirectional characters"),
        ("abc\u202edef", "holds control or bidirectional characters"),
        (" lund", "starts or ends with white space"),
    ],
)
def test_collection_names_a_person_cannot_read_back_are_refused(
    db_url: URL, data_dir: Path, name: str, why: str, engine: Engine
) -> None:
    from photos import shared_data

    args = ["ingest", str(shared_data() / "lund" / "images" / "01.jpg"), "-c", name]
    result = runner.invoke(
        app, ["--database-url", url_arg(db_url), "--data-dir", str(data_dir), *args]
    )
    assert result.exit_code == 2, result.output
    assert result.output == (
        f"error: collection name {name!a} {why}: give a name of visible characters, "
        "e.g. lund-2024\n"
    )
    with engine.connect() as conn:  # nothing stored under it, not even a failure
        assert conn.execute(text("SELECT count(*) FROM collections")).scalar_one() == 0
        assert conn.execute(text("SELECT count(*) FROM ingest_failures")).scalar_one() == 0


def test_deleting_an_unknown_collection_says_so_before_asking(db_url: URL, data_dir: Path) -> None:
    result = runner.invoke(
        app,
        ["--database-url", url_arg(db_url), "--data-dir", str(data_dir), "collections",
         "delete", "nosuch"],
        input="",
    )  # fmt: skip
    assert result.exit_code == 1, result.output
    assert result.output.startswith("error: collection 'nosuch' does not exist (there are no")
    assert "delete collection" not in result.output  # never asked


def test_a_prior_with_digit_grouping_is_not_read_as_another_number() -> None:
    from geolocate.errors import ConfigError
    from geolocate.query import prior

    with pytest.raises(ConfigError, match=r"prior '1_0,13.2,100' is not of the form LAT,LON"):
        prior.circle("1_0,13.2,100")


def test_json_writes_a_non_utf8_file_name_as_its_bytes_not_a_lone_surrogate() -> None:
    from geolocate import jsonio

    name = os.fsdecode(b"zz\xe9.jpg")  # how the OS layer hands a Latin-1 name over
    text_ = jsonio.dumps({"photo": name})
    text_.encode("utf-8")  # strict: no lone surrogate left
    assert json.loads(text_) == {"photo": "zz\\xe9.jpg"}
