# geolocate against a PostGIS server instead of the embedded one.
#   docker compose -f docker/compose.yaml run --rm geolocate db upgrade
#   docker compose -f docker/compose.yaml run --rm geolocate db status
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

  geolocate:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    environment:
      GEOLOCATE_DATABASE_URL: postgresql://geolocate:geolocate@db:5432/geolocate
    volumes:
      - data:/data
    depends_on:
      db:
        condition: service_healthy

volumes:
  pgdata:
  data:
