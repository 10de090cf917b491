#!/usr/bin/env bash
# Install what geolocate needs on Debian/Ubuntu, then the Python environment.
# Safe to re-run: each step is skipped when already done.
#   scripts/bootstrap.sh [VENV_DIR]
set -euo pipefail
venv=${1:-.venv}
here=$(cd "$(dirname "$0")/.." && pwd)

sudo_() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

have_postgis() {
    ls /usr/share/postgresql/*/extension/postgis.control >/dev/null 2>&1 &&
        ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1
}

need=()
have_postgis || need+=(postgresql)
python3 -c 'import venv, ensurepip' 2>/dev/null || need+=(python3-venv)
command -v runuser >/dev/null || need+=(util-linux)
if [ ${#need[@]} -gt 0 ] || ! have_postgis; then
    if ! command -v apt-get >/dev/null; then
        echo "error: install PostgreSQL with PostGIS 3 and python3-venv with your package manager" >&2
        exit 1
    fi
    echo "installing system packages (PostgreSQL, PostGIS, python3-venv)..."
    sudo_ apt-get update -q
    sudo_ env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        postgresql python3-venv python3-dev
    # The PostGIS package is named after the server's major version.
    major=$(ls /usr/lib/postgresql | sort -n | tail -n 1)
    sudo_ env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        "postgresql-${major}-postgis-3"
fi
# Debian's package starts a system cluster on port 5432; geolocate never uses it.

# GDAL's ogrinfo/ogr2ogr: the GIS layer tests (skipped without them) and the README's commands.
if ! command -v ogrinfo >/dev/null && command -v apt-get >/dev/null; then
    echo "installing gdal-bin (ogrinfo, ogr2ogr)..."
    sudo_ env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        gdal-bin || echo "gdal-bin not installed: the GIS layer tests will be skipped" >&2
fi

# The map page of `geolocate serve` uses Leaflet, installed as a system package (never
# copied into this repository); without it the page says what to install.
if [ ! -f /usr/share/javascript/leaflet/leaflet.js ] && command -v apt-get >/dev/null; then
    echo "installing libjs-leaflet (the map page of geolocate serve)..."
    { sudo_ apt-get update -q &&
        sudo_ env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
            libjs-leaflet; } || echo "libjs-leaflet not installed: the map page will say so" >&2
fi

# Optional, for the browser tests only (the report page, the map page): GEOLOCATE_BROWSER_TESTS=1.
if [ "${GEOLOCATE_BROWSER_TESTS:-0}" = 1 ] && ! command -v chromium >/dev/null; then
    echo "installing chromium (GEOLOCATE_BROWSER_TESTS=1)..."
    sudo_ env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        chromium || echo "chromium not installed: the browser test will be skipped" >&2
fi

stamp="$venv/.geolocate-installed"
if [ ! -f "$stamp" ] || [ "$here/pyproject.toml" -nt "$stamp" ]; then
    echo "creating the Python environment in $venv..."
    [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade "pip>=25.1"
    "$venv/bin/python" -m pip install -q -e "$here" --group "$here/pyproject.toml:dev"
    touch "$stamp"
fi
