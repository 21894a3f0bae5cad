"""The versions of lsgis and of the libraries it runs on, for bug reports.

Under QGIS three GDALs can be loaded in one process (QGIS's own, rasterio's
and pyogrio's wheels each bring one), and a PROJ or GEOS apart: each is
listed with the package that loaded it.
"""

from __future__ import annotations

import platform
import sys

import cv2
import numpy
import pyogrio
import pyproj
import rasterio
import shapely

from lsgis import __version__


def show_versions() -> dict:
    """``{name: version}`` of lsgis, Python, numpy, rasterio and its GDAL, pyogrio and its GDAL,
    shapely and its GEOS, pyproj and its PROJ, and OpenCV, in that order.
    """
    return {
        "lsgis": __version__,
        "python": f"{platform.python_version()} ({sys.executable})",
        "platform": platform.platform(),
        "numpy": numpy.__version__,
        "rasterio": rasterio.__version__,
        "rasterio GDAL": rasterio.__gdal_version__,
        "pyogrio": pyogrio.__version__,
        "pyogrio GDAL": pyogrio.__gdal_version_string__,
        "shapely": shapely.__version__,
        "shapely GEOS": shapely.geos_version_string,
        "pyproj": pyproj.__version__,
        "pyproj PROJ": pyproj.proj_version_str,
        "opencv": cv2.__version__,
    }
