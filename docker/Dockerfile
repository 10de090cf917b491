# geolocate with its own PostgreSQL + PostGIS binaries, so the embedded database works in the
# container too; set GEOLOCATE_DATABASE_URL to use an external PostGIS (see compose.yaml).
#   docker build -f docker/Dockerfile -t geolocate .
#   docker run --rm -v geolocate-data:/data geolocate db status
FROM python:3.11-slim-bookworm

# libjs-leaflet: the map page of `geolocate serve` (Leaflet is never copied into the repo).
RUN apt-get update \
 && apt-get install -y --no-install-recommends postgresql-15 postgresql-15-postgis-3 \
    libjs-leaflet \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /src
COPY pyproject.toml README.md ./
COPY geolocate ./geolocate
COPY db ./db
COPY migrations ./migrations
RUN pip install --no-cache-dir . && rm -rf /src

# The server refuses to run as root; as root the tool hands it to the 'postgres' account,
# which owns /data/pg.
ENV GEOLOCATE_DATA_DIR=/data
VOLUME /data
WORKDIR /data
ENTRYPOINT ["geolocate"]
CMD ["--help"]
