"""The catalogue for GIS clients: the ``gis`` schema's layers (db/950_gis.sql) served as
OGC API - Features (:mod:`geolocate.gis.ogc`)."""
