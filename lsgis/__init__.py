"""lsgis: seafloor imaging surveys to GIS products.

A navigation file and frames in; a georeferenced Cloud-Optimized GeoTIFF and
a GeoPackage of footprints, track and coverage out.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lsgis")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"
