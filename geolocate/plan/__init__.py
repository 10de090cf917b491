"""Capture planning and coverage: where to photograph, and where the database is blind.

The cell paper's Fig. 3 (points every 80 m along roads, then a grid over the region away
from them) and Fig. 2 (how far each query is from its nearest database photo). Geometry
is computed in PostGIS in the plan's or the collection's metric SRID; Python only reads
inputs, passes parameters and writes files.
"""
