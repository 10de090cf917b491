"""`geolocate serve`: localization as an HTTP service, a thin shell beside the CLI."""
