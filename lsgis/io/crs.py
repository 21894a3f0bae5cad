"""Coordinate reference systems: what the user types -> what GDAL writes."""

from __future__ import annotations

import pyproj
import rasterio.crs

from lsgis.errors import OptionError


def resolve_crs(text) -> rasterio.crs.CRS:
    """A projected CRS in metres from anything pyproj understands.

    The result carries its EPSG code when it has one, so that QGIS and
    ArcGIS show ``EPSG:32625`` rather than a custom definition.

    Raises
    ------
    OptionError
        Naming ``--crs``: missing, unknown, geographic, or not in metres.
    """
    if text is None or str(text).strip() == "":
        raise OptionError("crs", "missing; give the projected CRS of the navigation's x, y (e.g. EPSG:32625)")
    try:
        crs = pyproj.CRS.from_user_input(text)
    except pyproj.exceptions.CRSError:
        raise OptionError("crs", f"{text!r} is not a CRS pyproj knows (try EPSG:32625)") from None
    if not crs.is_projected:
        raise OptionError("crs", f"{text!r} is not projected; navigation x, y are metres "
                          "(give a UTM zone such as EPSG:32625)")
    units = {axis.unit_name for axis in crs.axis_info}
    if not units <= {"metre", "meter"}:
        raise OptionError("crs", f"{text!r} has units {', '.join(sorted(units))}, lsgis needs metres")
    epsg = crs.to_epsg()
    return rasterio.crs.CRS.from_epsg(epsg) if epsg else rasterio.crs.CRS.from_wkt(crs.to_wkt())
