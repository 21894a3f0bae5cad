"""The ``lsgis optimize --report`` GeoPackage: what the optimisation did, on a map.

Layers:

- ``links``: one line a matched frame pair, between the two frames'
  principal points on the seafloor (optimised poses), with the inlier count
  and the pair's residual before and after, in metres, and how it was
  registered (``method``: the detector, or ``ecc``);
- ``fixes``: one point a fix, with its error before and after;
- ``fiducials``: one point a landmark sighting, likewise;
- ``footprints``: the optimised footprints, with how far each frame moved,
  how many links it has and how they were made (``links``, ``link_methods``),
  and ``nav_only`` where no registration reaches it.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pyogrio.raw
import shapely

from lsgis.core.geometry import principal_points_on_seafloor
from lsgis.errors import OutputError
from lsgis.products.gpkg import (
    crs_for_gdal,
    field_columns,
    footprint_polygons,
    gdal_errors,
    remove_gpkg,
    write_footprints,
)


def _write_layer(path, srs, geometry, columns, layer, geometry_type, description):
    with gdal_errors(path, f"layer '{layer}'"):
        pyogrio.raw.write(str(path), shapely.to_wkb(geometry), list(columns.values()), list(columns),
                          layer=layer, driver="GPKG", geometry_type=geometry_type, crs=srs,
                          dataset_options={"VERSION": "1.2"},
                          layer_options={"SPATIAL_INDEX": "YES", "DESCRIPTION": description})


def write_report(path, crs, result) -> None:
    """Write the report GeoPackage of an :class:`~lsgis.align.optimize.OptimizeResult`.

    ``path`` is written as given (callers pass a temporary name); on any
    failure whatever was written is removed.

    Raises
    ------
    OutputError
    """
    path = Path(path)
    srs = crs_for_gdal(crs)
    survey, optimised = result.survey, result.optimised
    images = np.array(survey.nav.images, dtype=object)
    try:
        remove_gpkg(path)
        attrs = result.footprint_attributes()
        write_footprints(path, srs, footprint_polygons(optimised.footprints),
                         field_columns(attrs, len(optimised)))

        links = result.links
        ends = principal_points_on_seafloor(survey.camera, optimised.H)
        a, b = links["pairs"][:, 0], links["pairs"][:, 1]
        lines = shapely.linestrings(np.stack([ends[a], ends[b]], axis=1))
        columns = {"index_a": survey.index[a].astype(np.int64), "index_b": survey.index[b].astype(np.int64),
                   "image_a": images[a], "image_b": images[b], "kind": np.asarray(links["kind"], dtype=object),
                   "inliers": links["inliers"].astype(np.int64), "points": links["points"].astype(np.int64),
                   "residual_before_m": links["residual_before"], "residual_after_m": links["residual_after"],
                   "weight": links["weight"],
                   "method": np.asarray(links.get("method", np.full(len(a), "", object)), dtype=object)}
        _write_layer(path, srs, lines, columns, "links", "LineString",
                     "Matched frame pairs: residuals before and after optimisation, m")

        for name, table in (("fixes", result.fixes), ("fiducials", result.fiducials)):
            if table is None:
                continue
            points = shapely.points(table["x"], table["y"])
            columns = {"index": survey.index[table["frame"]].astype(np.int64),
                       "image": images[table["frame"]], "sigma_m": table["sigma"],
                       "error_before_m": table["error_before"], "error_after_m": table["error_after"]}
            if "name" in table:
                columns = {"name": np.asarray(table["name"], dtype=object), **columns}
            _write_layer(path, srs, points, columns, name, "Point",
                         f"{name.capitalize()}: distance to the navigation before and after optimisation, m")
    except BaseException:
        with contextlib.suppress(OutputError):
            remove_gpkg(path)
        raise
