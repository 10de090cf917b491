"""geolocate: where was this photo taken? Cell-based image localization over PostGIS and FLANN."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("geolocate")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
