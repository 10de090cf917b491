"""A synthetic geotagged city: a test world with ground truth (issue 3).

`layout` draws the road network and the sample points (shared by `positions`, which streams
positions only, and `city`, which renders pixels); `world` puts box buildings along the roads;
`textures` paints their facades from scikit-image's photographs plus drawn signs; `render`
projects them through a pinhole camera; `exif` writes the JPEGs with GPS tags.
"""

from geolocate.synth.city import CityParams, make_city
from geolocate.synth.positions import write_positions

__all__ = ["CityParams", "make_city", "write_positions"]
