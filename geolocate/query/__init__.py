"""Localize a photo: match it in the cells of its prior, verify, pool, rank, estimate."""
