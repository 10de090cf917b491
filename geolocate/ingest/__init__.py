"""Ingest: geotagged photos into the catalogue and the feature store."""
