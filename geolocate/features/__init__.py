"""SIFT features: loading photos the same way for database and query, extraction, storage."""
