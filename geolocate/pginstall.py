"""Which PostgreSQL server binaries the embedded cluster runs, and whether PostGIS is there.

``GEOLOCATE_PG_BINDIR``, else ``pg_config --bindir``, else the newest
``/usr/lib/postgresql/*/bin``; a missing server or PostGIS is one error naming the package
to install.
"""

import re
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from geolocate.errors import PostgisNotInstalled, PostgresNotInstalled

SERVER_BINARIES = ("postgres", "initdb", "pg_ctl")


def install_hint(major: int | None = None) -> str:
    """The Debian command that installs the server and PostGIS."""
    postgis = f"postgresql-{major}-postgis-3" if major else "postgresql-<version>-postgis-3"
    return f"sudo apt-get install postgresql {postgis}"


@dataclass(frozen=True)
class PostgresInstall:
    """The PostgreSQL server binaries the embedded cluster runs."""

    bindir: Path
    major: int
    sharedir: Path

    def binary(self, name: str) -> str:
        return str(self.bindir / name)


def _major_of(bindir: Path) -> int:
    out = subprocess.run(
        [str(bindir / "postgres"), "--version"], capture_output=True, text=True, check=False
    ).stdout
    match = re.search(r"(\d+)(?:\.\d+)?", out)
    if not match:
        raise PostgresNotInstalled(
            f"cannot tell the PostgreSQL version of {bindir / 'postgres'}: reinstall it "
            f"with `{install_hint()}`"
        )
    return int(match.group(1))


def _candidate_bindirs() -> Iterator[Path]:
    pg_config = shutil.which("pg_config")
    if pg_config:
        out = subprocess.run([pg_config, "--bindir"], capture_output=True, text=True, check=False)
        if out.returncode == 0 and out.stdout.strip():
            yield Path(out.stdout.strip())

    def version_key(path: Path) -> tuple[int, str]:
        name = path.parent.name
        return (int(name) if name.isdigit() else -1, name)

    yield from sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=version_key, reverse=True)


def find_postgres(bindir: Path | None = None) -> PostgresInstall:
    """Locate the server binaries: ``bindir`` if given, else pg_config, else /usr/lib/postgresql.

    Raises PostgresNotInstalled with the install command when none is usable.
    """
    candidates = [bindir] if bindir is not None else list(_candidate_bindirs())
    for candidate in candidates:
        if all((candidate / name).is_file() for name in SERVER_BINARIES):
            major = _major_of(candidate)
            return PostgresInstall(candidate, major, _sharedir_of(candidate, major))
    where = (
        f"in {bindir}" if bindir is not None else "(looked at pg_config and /usr/lib/postgresql)"
    )
    raise PostgresNotInstalled(
        f"PostgreSQL server binaries (postgres, initdb, pg_ctl) not found {where}: "
        f"install them with `{install_hint()}`, or point GEOLOCATE_PG_BINDIR at them"
    )


def _sharedir_of(bindir: Path, major: int) -> Path:
    pg_config = bindir / "pg_config"
    if pg_config.is_file():
        out = subprocess.run([str(pg_config), "--sharedir"], capture_output=True, text=True)
        if out.returncode == 0 and out.stdout.strip():
            return Path(out.stdout.strip())
    return Path(f"/usr/share/postgresql/{major}")


def check_postgis(install: PostgresInstall) -> None:
    """Raise PostgisNotInstalled unless this server can ``CREATE EXTENSION postgis``."""
    if not (install.sharedir / "extension" / "postgis.control").is_file():
        raise PostgisNotInstalled(
            f"PostGIS is not installed for PostgreSQL {install.major} "
            f"(no {install.sharedir / 'extension' / 'postgis.control'}): "
            f"install it with `{install_hint(install.major)}`"
        )
