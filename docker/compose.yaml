# geolocate against a PostGIS server, with a small Dask cluster (a scheduler, two workers)
# that shares the data volume at the same path (/data) and reaches PostGIS over TCP.
# From the repository root (compose.yaml there includes this file; or -f docker/compose.yaml):
#   docker compose up                          # PostGIS, the cluster, then `geolocate db upgrade`
#   docker compose run --rm geolocate ingest /photos -c mine
#   docker compose run --rm geolocate index build -c mine --placement dkdt -m 4
#   docker compose run --rm geolocate evaluate -c mine --queries /photos -o /output/run
#   GEOLOCATE_API_TOKEN=... docker compose up serve  # the HTTP API on 127.0.0.1:8000
# /photos is ./photos of the repository root (read-only), /output is ./output; set
# GEOLOCATE_PHOTOS and GEOLOCATE_OUTPUT to mount other folders.
x-geolocate: &geolocate
  image: geolocate:local
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &env
    GEOLOCATE_DATABASE_URL: postgresql://geolocate:geolocate@db:5432/geolocate
    GEOLOCATE_DATA_DIR: /data
  volumes: &volumes
    - data:/data
    - ${GEOLOCATE_PHOTOS:-../photos}:/photos:ro
    - ${GEOLOCATE_OUTPUT:-../output}:/output

services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: geolocate
      POSTGRES_PASSWORD: geolocate
      POSTGRES_DB: geolocate
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      # Over TCP: during the image's init phase the Unix socket answers while TCP is still
      # closed (docker-library/postgres#146), and geolocate connects over TCP.
      test: ["CMD-SHELL", "pg_isready -h 127.0.0.1 -U geolocate -d geolocate"]
      interval: 2s
      timeout: 3s
      retries: 30

  scheduler:
    <<: *geolocate
    entrypoint: ["dask", "scheduler"]
    command: ["--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]

  worker-1: &worker
    <<: *geolocate
    entrypoint: ["dask", "worker"]
    command: ["tcp://scheduler:8786", "--nthreads", "1", "--name", "worker-1",
              "--preload", "geolocate.distributed.worker", "--no-dashboard"]
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

  worker-2:
    <<: *worker
    command: ["tcp://scheduler:8786", "--nthreads", "1", "--name", "worker-2",
              "--preload", "geolocate.distributed.worker", "--no-dashboard"]

  geolocate:
    <<: *geolocate
    environment:
      <<: *env
      GEOLOCATE_DASK_SCHEDULER: tcp://scheduler:8786
    command: ["db", "upgrade"]  # what `up` runs; other commands: `run --rm geolocate ...`
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

  serve:
    <<: *geolocate
    profiles: ["serve"]  # started by `docker compose --profile serve up` or `up serve`
    environment:
      <<: *env
      GEOLOCATE_DASK_SCHEDULER: tcp://scheduler:8786
      # It listens on the container's network, so it needs a token (Authorization: Bearer);
      # without one it stops at once, saying so.
      GEOLOCATE_API_TOKEN: ${GEOLOCATE_API_TOKEN:-}
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--warm"]
    ports:
      - "127.0.0.1:8000:8000"  # this machine only; put a TLS proxy in front for others
    healthcheck:
      # /readyz: the catalogue answers, the indexes are verified, the workers have joined.
      test: ["CMD", "python", "-c", "import os, urllib.request as u; u.urlopen(u.Request(
        'http://127.0.0.1:8000/readyz', headers={'Authorization': 'Bearer '
        + os.environ['GEOLOCATE_API_TOKEN']}), timeout=5)"]
      interval: 5s
      timeout: 6s
      retries: 60
    depends_on:
      geolocate:
        condition: service_completed_successfully
      worker-1:
        condition: service_started
      worker-2:
        condition: service_started

volumes:
  pgdata:
  data:
