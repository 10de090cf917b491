"""Geographic cells: overlapping circles that split a collection's images (the paper's §4).

Plain functions, so a notebook can drive them as the CLI does:

- :func:`build_dynamic` — the dynamic-radius divisive splitter;
- :func:`build_fixed` — evenly sized cells on a grid, the fixed-radius baseline;
- :func:`update` — add new images to the current cells, splitting only what overflows;
- :func:`cell_stats`, :func:`write_plots`, :func:`export` — inspect a cell set.
"""

from geolocate.cells.build import BuildReport
from geolocate.cells.export import export
from geolocate.cells.fixed import FixedOptions, build_fixed
from geolocate.cells.plots import write_plots
from geolocate.cells.splitter import DynamicOptions, build_dynamic
from geolocate.cells.stats import cell_stats, histogram_lines, union_area
from geolocate.cells.update import update

__all__ = [
    "BuildReport",
    "DynamicOptions",
    "FixedOptions",
    "build_dynamic",
    "build_fixed",
    "cell_stats",
    "export",
    "histogram_lines",
    "union_area",
    "update",
    "write_plots",
]
