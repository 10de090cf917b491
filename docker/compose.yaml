# geolocate against a PostGIS server instead of the embedded one. From the repository root
# (compose.yaml there includes this file; or name it with -f docker/compose.yaml):
#   docker compose up                                   # PostGIS, then `geolocate db upgrade`
#   docker compose run --rm geolocate ingest /photos -c mine
#   docker compose run --rm geolocate evaluate -c mine --queries /photos -o /output/run
# /photos is ./photos of the repository root (read-only), /output is ./output; set
# GEOLOCATE_PHOTOS and GEOLOCATE_OUTPUT to mount other folders.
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

  geolocate:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    environment:
      GEOLOCATE_DATABASE_URL: postgresql://geolocate:geolocate@db:5432/geolocate
    volumes:
      - data:/data
      - ${GEOLOCATE_PHOTOS:-../photos}:/photos:ro
      - ${GEOLOCATE_OUTPUT:-../output}:/output
    command: ["db", "upgrade"]  # what `up` runs; other commands: `run --rm geolocate ...`
    depends_on:
      db:
        condition: service_healthy

volumes:
  pgdata:
  data:
