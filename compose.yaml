# `docker compose up` from the repository root: the services of docker/compose.yaml (needs
# Docker Compose 2.20 or later for `include`; older ones: docker compose -f docker/compose.yaml).
include:
  - docker/compose.yaml
