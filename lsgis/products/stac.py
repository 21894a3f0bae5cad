"""A STAC Item describing a survey's outputs (``lsgis cog --stac``).

One JSON file beside the mosaic: the mosaic COG, the GeoPackage and the
coverage COG as assets, the union of the frame footprints as the geometry
(WGS84, as GeoJSON requires), and the projection extension's view of the
mosaic grid, so a STAC catalogue (or a STAC browser) indexes the survey
without opening a raster. Plain JSON is written: pystac is only a test
dependency, used there to read the item back.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path

import numpy as np
import pyproj
import shapely
import shapely.geometry

from lsgis.products.gpkg import footprint_polygons

STAC_VERSION = "1.0.0"
PROJECTION_EXTENSION = "https://stac-extensions.github.io/projection/v2.0.0/schema.json"

#: Media types of the assets (STAC best practices' list).
MEDIA_TYPES = {
    "cog": "image/tiff; application=geotiff; profile=cloud-optimized",
    "gpkg": "application/geopackage+sqlite3",
}

#: Coordinates of the WGS84 geometry are rounded to this many decimals of a degree (~1 cm).
DECIMALS = 7


def stac_path(mosaic_path) -> Path:
    """Where the item goes beside a mosaic: ``m.tif`` -> ``m.stac.json``."""
    mosaic_path = Path(mosaic_path)
    return mosaic_path.with_name(mosaic_path.stem + ".stac.json")


def _iso(seconds: float) -> str:
    return dt.datetime.fromtimestamp(float(seconds), dt.timezone.utc).isoformat().replace("+00:00", "Z")


def survey_times(times, now=None) -> dict:
    """The item's time properties from the navigation's times (float seconds since the epoch, UTC).

    A survey with times gets ``start_datetime``/``end_datetime`` (first and
    last finite time) and ``datetime`` null, as STAC allows for a range. A
    navigation without times (or only NaN) gives STAC no date to have, yet
    STAC requires one: ``datetime`` is then when the item was written
    (``now``), and ``lsgis:datetime`` says ``"written"`` so no one takes it
    for the survey's date.
    """
    t = np.asarray(times if times is not None else [], dtype=float)
    t = t[np.isfinite(t)]
    if t.size:
        return {"datetime": None, "start_datetime": _iso(t.min()), "end_datetime": _iso(t.max()),
                "lsgis:datetime": "navigation"}
    now = dt.datetime.now(dt.timezone.utc) if now is None else now
    return {"datetime": now.isoformat().replace("+00:00", "Z"), "lsgis:datetime": "written"}


def footprint_geometry(polygons, crs) -> shapely.Geometry:
    """The union of the footprints, in WGS84 longitude/latitude, rounded to :data:`DECIMALS`."""
    union = shapely.union_all(polygons)
    to_wgs84 = pyproj.Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    lonlat = shapely.transform(union, lambda xy: np.column_stack(to_wgs84.transform(xy[:, 0], xy[:, 1])))
    return shapely.set_precision(lonlat, 10.0 ** -DECIMALS)


def stac_item(item_path, polygons, crs, grid, times, assets: dict, now=None) -> dict:
    """A STAC Item (dict) for the outputs ``assets``.

    Parameters
    ----------
    item_path : path-like
        Where the item will be: asset hrefs are relative to its folder.
    polygons : ndarray of shapely Polygons
        Frame footprints in ``crs``.
    crs : pyproj.CRS
        The mosaic's projected CRS.
    grid : lsgis.core.grid.MosaicGrid
        The mosaic's grid (``proj:shape``, ``proj:transform``, ``proj:bbox``).
    times : array-like or None
        Navigation times, float seconds since the Unix epoch (:func:`survey_times`).
    assets : dict
        Key -> ``(path, media type key of MEDIA_TYPES, roles, title)``; a None
        path is left out.
    """
    folder = Path(item_path).resolve().parent
    geometry = footprint_geometry(polygons, crs)
    epsg = crs.to_epsg()
    s = grid.pixel_size
    properties = {**survey_times(times, now),
                  "proj:code": f"EPSG:{epsg}" if epsg else None,
                  "proj:shape": [int(grid.height), int(grid.width)],
                  "proj:transform": [s, 0.0, grid.x0, 0.0, -s, grid.y0],
                  "proj:bbox": [float(v) for v in grid.bounds]}
    if epsg is None:
        properties["proj:wkt2"] = crs.to_wkt()
    return {
        "type": "Feature",
        "stac_version": STAC_VERSION,
        "stac_extensions": [PROJECTION_EXTENSION],
        "id": Path(item_path).name.removesuffix(".stac.json"),
        "geometry": shapely.geometry.mapping(geometry),
        "bbox": [round(float(v), DECIMALS) for v in geometry.bounds],
        "properties": properties,
        "links": [],
        "assets": {key: {"href": Path(os.path.relpath(Path(path).resolve(), folder)).as_posix(),
                         "type": MEDIA_TYPES[kind], "roles": list(roles), "title": title}
                   for key, (path, kind, roles, title) in assets.items() if path is not None},
    }


def write_stac_item(path, item: dict) -> None:
    """Write ``item`` as JSON to ``path`` (callers pass a temporary name)."""
    Path(path).write_text(json.dumps(item, indent=2) + "\n")


def write_survey_item(tmp_path, item_path, survey, crs, grid, mosaic_path, gpkg_path, coverage_path=None) -> None:
    """The STAC Item of a mosaic's outputs, written to ``tmp_path`` (``lsgis cog --stac``).

    ``survey`` (:class:`lsgis.core.survey.Survey`) gives the footprints and the
    navigation's times; ``coverage_path`` None leaves that asset out.
    """
    assets = {"mosaic": (mosaic_path, "cog", ("data", "visual"), "Seafloor mosaic"),
              "gpkg": (gpkg_path, "gpkg", ("metadata",), "Footprints, track, seamlines and coverage"),
              "coverage": (coverage_path, "cog", ("metadata", "coverage"), "Frames seeing each cell")}
    write_stac_item(tmp_path, stac_item(item_path, footprint_polygons(survey.footprints), crs, grid,
                                        survey.nav.time, assets))
