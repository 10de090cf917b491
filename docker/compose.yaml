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
# The cluster speaks mutual TLS only (README: the cluster's security model): the `certs`
# service makes a CA and certificates once into the `tls` volume; whoever reaches port 8786
# without a certificate of that CA can neither join nor send a worker code to run.
x-geolocate: &geolocate
  image: geolocate:local
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &env
    GEOLOCATE_DATABASE_URL: postgresql://geolocate:geolocate@db:5432/geolocate
    GEOLOCATE_DATA_DIR: /data
    DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION: "True"
  volumes: &volumes
    - data:/data
    - tls:/tls:ro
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

  certs:  # once: the CA and the scheduler/worker/client certificates (keys 0600)
    <<: *geolocate
    entrypoint: ["sh", "-c", "test -f /tls/ca.pem || geolocate cluster certs /tls"]
    volumes:
      - tls:/tls

  scheduler:
    <<: *geolocate
    entrypoint: ["dask", "scheduler"]
    # 0.0.0.0 inside the compose network (no port is published); the HTTP server that
    # starts even with --no-dashboard stays on the container's loopback
    command: ["--host", "0.0.0.0", "--port", "8786", "--protocol", "tls",
              "--tls-ca-file", "/tls/ca.pem", "--tls-cert", "/tls/scheduler.pem",
              "--tls-key", "/tls/scheduler.key",
              "--no-dashboard", "--dashboard-address", "127.0.0.1:8787"]
    depends_on:
      certs:
        condition: service_completed_successfully

  worker-1: &worker
    <<: *geolocate
    entrypoint: ["dask", "worker"]
    command: ["tls://scheduler:8786", "--nthreads", "1", "--name", "worker-1",
              "--preload", "geolocate.distributed.worker", "--no-dashboard",
              "--tls-ca-file", "/tls/ca.pem", "--tls-cert", "/tls/worker.pem",
              "--tls-key", "/tls/worker.key"]
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

  worker-2:
    <<: *worker
    command: ["tls://scheduler:8786", "--nthreads", "1", "--name", "worker-2",
              "--preload", "geolocate.distributed.worker", "--no-dashboard",
              "--tls-ca-file", "/tls/ca.pem", "--tls-cert", "/tls/worker.pem",
              "--tls-key", "/tls/worker.key"]

  geolocate:
    <<: *geolocate
    environment:
      <<: *env
      GEOLOCATE_DASK_SCHEDULER: tls://scheduler:8786
      DASK_DISTRIBUTED__COMM__TLS__CA_FILE: /tls/ca.pem
      DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT: /tls/client.pem
      DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY: /tls/client.key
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
  tls:
