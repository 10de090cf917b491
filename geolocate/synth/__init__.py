"""A synthetic geotagged city: a test world with ground truth (issue 3).

`layout` draws the road network and the sample points (shared by `positions`, which streams
positions only, and `city`, which renders pixels); `world` puts box buildings along the roads;
`textures` paints their facades from scikit-image's photographs plus drawn signs; `render`
projects them through a pinhole camera; `queries` places and degrades query photos; `exif`
writes the JPEGs with GPS tags. Entry points: `city.make_city` and
`positions.write_positions` (not re-exported here, so that importing the package is cheap).
"""
