"""Self-calibration of the confidence from a collection's own photos (`geolocate calibrate`)."""
