# geolocate against a PostGIS server, with a small Dask cluster (a scheduler, two workers)
# that shares the data volume at the same path (/data) and reaches PostGIS over TCP.
#   docker compose -f docker/compose.yaml up -d db scheduler worker-1 worker-2
#   docker compose -f docker/compose.yaml run --rm geolocate db upgrade
#   docker compose -f docker/compose.yaml run --rm geolocate index build -c lund --placement dkdt -m 4
x-geolocate: &geolocate
  image: geolocate:local
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &env
    GEOLOCATE_DATABASE_URL: postgresql://geolocate:geolocate@db:5432/geolocate
    GEOLOCATE_DATA_DIR: /data
  volumes:
    - data:/data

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
      test: ["CMD-SHELL", "pg_isready -U geolocate -d geolocate"]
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
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

volumes:
  pgdata:
  data:
