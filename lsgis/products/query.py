"""Which frames see a place: queries on the survey GeoPackage's ``footprints``.

What the QGIS plugin's "Identify source frames" tool and ``lsgis:findframes``
ask, answered from the GeoPackage alone (pyogrio + shapely, no mosaic, no
images decoded), and the one step that does need the survey again: a frame
as its own georeferenced GeoTIFF, built on demand. When the GeoPackage has
the mosaic's ``seamlines`` (:mod:`lsgis.mosaic.seamlines`), each answer also says
which frame the mosaic took the place from (``taken_from``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyogrio
import pyogrio.errors
import pyogrio.raw
import shapely

from lsgis.errors import InputError, OptionError
from lsgis.io.vector import resolve_layer
from lsgis.mosaic.seamlines import METADATA_KEY, SeamlineRule, pixel_source

#: The mosaic's seamlines layer (``lsgis cog`` writes it; ``lsgis footprints`` does not).
SEAMLINES_LAYER = "seamlines"

#: Footprint fields a query needs (``lsgis.products.gpkg.write_footprints`` writes them).
QUERY_FIELDS = ("image", "index", "x", "y", "altitude", "heading")


def _open_footprints(gpkg_path, layer):
    """Check the layer exists and has the fields; returns its pyogrio info."""
    path = Path(gpkg_path)
    resolve_layer(path, layer, "a GeoPackage")
    info = pyogrio.read_info(path, layer=layer)
    missing = [f for f in QUERY_FIELDS if f not in list(info["fields"])]
    if missing:
        raise InputError(path, f"layer '{layer}' lacks field(s) {', '.join(missing)}: "
                               "not an lsgis footprints layer")
    return info


def footprints_crs(gpkg_path, layer="footprints") -> str | None:
    """The CRS of the footprints layer as GDAL reports it ("EPSG:32625" or WKT)."""
    return _open_footprints(gpkg_path, layer)["crs"]


def _read(gpkg_path, layer, **filters):
    _, _, geometry, values = pyogrio.raw.read(gpkg_path, layer=layer, columns=list(QUERY_FIELDS), **filters)
    columns = dict(zip(QUERY_FIELDS, values))
    polygons = shapely.from_wkb(geometry) if geometry is not None else np.empty(0, dtype=object)
    return polygons, columns


def _resolve(image, base_dir):
    path = Path(image) if os.path.isabs(image) else Path(base_dir) / image
    return str(path.resolve()) if path.is_file() else None


def _records(columns, rows, distances, base_dir, taken=None):
    out = []
    for r, d in zip(rows, distances):
        image = str(columns["image"][r])
        index = int(columns["index"][r])
        out.append({"index": index, "image": image, "path": _resolve(image, base_dir),
                    "distance_m": float(d), "x": float(columns["x"][r]), "y": float(columns["y"][r]),
                    "altitude": float(columns["altitude"][r]), "heading": float(columns["heading"][r]),
                    "taken_from": None if taken is None else index in taken})
    return out


def has_seamlines(gpkg_path) -> bool:
    """Whether the GeoPackage holds the mosaic's ``seamlines`` layer."""
    return SEAMLINES_LAYER in [name for name, _ in pyogrio.list_layers(gpkg_path)]


def _seamline_rule(gpkg_path):
    """The layer's :class:`~lsgis.mosaic.seamlines.SeamlineRule` (its metadata), or None."""
    info = pyogrio.read_info(gpkg_path, layer=SEAMLINES_LAYER)
    meta = (info.get("layer_metadata") or {}).get(METADATA_KEY)
    return SeamlineRule.from_json(meta) if meta else None


def source_frames(gpkg_path, geometry, layer="footprints") -> set | None:
    """Navigation indices of the frames the mosaic took ``geometry``'s pixels from.

    A point gets one frame (or none where the mosaic has no pixel): from the
    seamline holding it, or, within the seamlines' tolerance of an edge, by the
    blend rule applied to the pixel (:func:`lsgis.mosaic.seamlines.pixel_source`).
    Any other geometry gets every frame whose seamline meets it (edges as
    the seamlines draw them, within their tolerance). None when the
    GeoPackage has no ``seamlines`` layer (``lsgis footprints``, older runs).
    """
    if not has_seamlines(gpkg_path):
        return None
    rule = _seamline_rule(gpkg_path)
    tol = rule.tolerance_m if rule is not None else 0.0
    x0, y0, x1, y1 = geometry.bounds
    _, _, wkb, values = pyogrio.raw.read(gpkg_path, layer=SEAMLINES_LAYER, columns=["index"],
                                         bbox=(x0 - tol, y0 - tol, x1 + tol, y1 + tol))
    seams = shapely.from_wkb(wkb) if wkb is not None else np.empty(0, dtype=object)
    index = np.asarray(values[0], dtype=np.int64)
    if shapely.get_type_id(geometry) != shapely.GeometryType.POINT:
        return {int(i) for i in index[shapely.intersects(seams, geometry)]}
    inside = np.flatnonzero(shapely.covers(seams, geometry))
    near = shapely.distance(shapely.boundary(seams), geometry) <= tol if len(seams) else np.zeros(0, bool)
    if len(inside) == 1 and not near[inside[0]]:
        return {int(index[inside[0]])}  # well inside one seamline: the decimation cannot matter
    if rule is not None and rule.exact and near.any():
        # Near an edge: the blend rule on this very pixel, over the frames whose footprint holds its centre.
        s = rule.pixel_size
        polygons, columns = _read(gpkg_path, layer, bbox=(x0 - s, y0 - s, x1 + s, y1 + s))
        if len(polygons):
            # Footprints are written counter-clockwise from TL: TL, BL, BR, TR (see lsgis.products.gpkg).
            corners = shapely.get_coordinates(shapely.get_exterior_ring(polygons)).reshape(len(polygons), 5, 2)
            found = pixel_source(rule, corners[:, [0, 3, 2, 1]], columns["index"], geometry.x, geometry.y)
            return set() if found is None else {found}
    return {int(index[inside[0]])} if len(inside) else set()


def find_frames(gpkg_path, geometry, layer="footprints", base_dir=None, limit=None) -> list:
    """The frames whose footprint sees ``geometry``, nearest nadir first.

    Parameters
    ----------
    gpkg_path : path-like
        A survey GeoPackage (``lsgis cog`` or ``lsgis footprints``).
    geometry : shapely.Geometry
        In the layer's CRS. A point selects the footprints that contain it
        (its boundary included: a click on an edge counts); any other
        geometry, the footprints it intersects. The frame the mosaic took a
        point's pixel from is listed even when its footprint's edge, crossing
        that pixel, misses the point itself.
    layer : str
        The footprints layer.
    base_dir : path-like, optional
        Folder the ``image`` paths are relative to (the navigation file's);
        default the GeoPackage's folder.
    limit : int, optional
        At most this many frames.

    Returns
    -------
    list of dict
        ``index`` (navigation row, 0-based), ``image`` (as in the navigation
        file), ``path`` (resolved absolute path, or None when the file is not
        found), ``distance_m`` (from the point, or the geometry's centroid, to
        the camera centre ``x, y``: the nadir), ``x``, ``y``, ``altitude``,
        ``heading``, and ``taken_from``: whether the mosaic took the point
        (for an area: some of its pixels) from this frame
        (:func:`source_frames`), None when the GeoPackage has no
        ``seamlines`` layer; sorted by distance, then index.

    Raises
    ------
    InputError
        The file is missing, or has no footprints layer with lsgis's fields.
    OptionError
        ``geometry`` is empty or invalid.

    Examples
    --------
    >>> import shapely
    >>> find_frames("survey.gpkg", shapely.Point(564301.0, 4127098.5))[0]["index"]  # doctest: +SKIP
    12
    """
    if geometry is None or shapely.is_empty(geometry):
        raise OptionError("the query geometry is empty")
    if not shapely.is_valid(geometry):
        raise OptionError(f"the query geometry is invalid: {shapely.is_valid_reason(geometry)}")
    _open_footprints(gpkg_path, layer)
    is_point = shapely.get_type_id(geometry) == shapely.GeometryType.POINT
    taken = source_frames(gpkg_path, geometry, layer)
    x0, y0, x1, y1 = geometry.bounds
    # The frame the mosaic took a point's pixel from may miss the point itself by
    # part of a pixel (its edge crosses the pixel): read a pixel further.
    rule = _seamline_rule(gpkg_path) if is_point and taken else None
    pad = rule.pixel_size if rule is not None else 0.0
    # The bbox filter uses the layer's R-tree, so a 20k-frame survey reads only nearby rows.
    polygons, columns = _read(gpkg_path, layer, bbox=(x0 - pad, y0 - pad, x1 + pad, y1 + pad))
    hit = shapely.covers(polygons, geometry) if is_point else shapely.intersects(polygons, geometry)
    if taken:
        hit |= np.isin(columns["index"], list(taken))
    rows = np.flatnonzero(hit)
    ref = geometry if is_point else geometry.centroid
    distances = np.hypot(columns["x"][rows] - ref.x, columns["y"][rows] - ref.y)
    order = np.lexsort((columns["index"][rows], distances))
    if limit is not None:
        order = order[:limit]
    base = Path(base_dir) if base_dir is not None else Path(gpkg_path).resolve().parent
    return _records(columns, rows[order], distances[order], base, taken)


def frames_by_index(gpkg_path, indices, layer="footprints", base_dir=None) -> list:
    """The footprint records of the frames with these navigation indices, in that order.

    Same dicts as :func:`find_frames`, ``distance_m`` 0, ``taken_from`` None (no place asked about).

    Raises
    ------
    InputError
        An index has no footprint (out of range, or the frame was skipped).
    """
    _open_footprints(gpkg_path, layer)
    _, columns = _read(gpkg_path, layer, read_geometry=False)
    where = {int(k): r for r, k in enumerate(columns["index"])}
    missing = [int(i) for i in indices if int(i) not in where]
    if missing:
        raise InputError(gpkg_path, f"no footprint for frame index {', '.join(map(str, missing))}")
    rows = [where[int(i)] for i in indices]
    base = Path(base_dir) if base_dir is not None else Path(gpkg_path).resolve().parent
    return _records(columns, rows, np.zeros(len(rows)), base)


def geometry_from_wkt(wkt):
    """A shapely geometry from WKT text.

    Raises
    ------
    OptionError
        Not WKT (GEOS's reason given).
    """
    try:
        return shapely.from_wkt(wkt)
    except shapely.errors.GEOSException as exc:
        raise OptionError("wkt", f"not a geometry: {exc}") from None
