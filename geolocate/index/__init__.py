"""Per-cell nearest-neighbour indexes over SIFT descriptors (FLANN by default)."""
