"""Area export: part of a mosaic as a file other GIS software opens (the seed viewer's export).

``export_area`` cuts a box, a polygon or a pixel window out of a mosaic COG
and writes it as

- GeoTIFF (``.tif``/``.tiff``) with an internal mask, plus a ``.tfw`` world
  file and an ESRI ``.prj``, for software that reads only those;
- PNG (``.png``) or JPEG (``.jpg``/``.jpeg``) with a world file (``.pgw`` /
  ``.jgw``) and GDAL's ``.aux.xml`` holding the CRS. A PNG carries the mask as
  an alpha band; a JPEG has no mask (pixels outside are 0).

Only the window is read, in strips, from the COG; the outputs appear together
only when all are complete.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyogrio
import pyogrio.errors
import pyogrio.raw
import pyproj
import rasterio
import rasterio.errors
import shapely
from rasterio._err import CPLE_BaseError
from rasterio.enums import ColorInterp
from rasterio.features import geometry_mask
from rasterio.windows import Window

from lsgis.core.grid import window_transform
from lsgis.errors import InputError, LsgisError, OptionError, OutputError
from lsgis.io.output import OutputSet, check_writable, write_error
from lsgis.io.vector import resolve_layer
from lsgis.results import plain

#: Rows read and written at a time: memory stays a strip whatever the area.
STRIP_ROWS = 1024

#: Per output extension: GDAL driver, the world file's extension, and whether
#: GDAL's own world file option names it ``.wld`` (PNG, JPEG) — those are
#: renamed to the ESRI names ArcGIS looks for.
EXPORT_FORMATS = {
    ".tif": {"driver": "GTiff", "world": ".tfw", "options": {"TFW": "YES"}},
    ".tiff": {"driver": "GTiff", "world": ".tfw", "options": {"TFW": "YES"}},
    ".png": {"driver": "PNG", "world": ".pgw", "gdal_world": ".wld", "options": {"WORLDFILE": "YES"}},
    ".jpg": {"driver": "JPEG", "world": ".jgw", "gdal_world": ".wld", "options": {"WORLDFILE": "YES"}},
    ".jpeg": {"driver": "JPEG", "world": ".jgw", "gdal_world": ".wld", "options": {"WORLDFILE": "YES"}},
}
#: JPEG's own limit on a side (libjpeg).
JPEG_MAX_SIDE = 65500


@dataclass
class ExportResult:
    """What :func:`export_area` wrote."""

    path: Path
    sidecars: list
    window: tuple  # (col_off, row_off, width, height) in the mosaic's pixels
    transform: object
    valid_pixels: int = 0
    files: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """``lsgis export --json``: the files written, the mosaic window (px), the geotransform (docs/json.md)."""
        return plain({"path": self.path, "files": self.files, "sidecars": self.sidecars, "window": self.window,
                      "width": self.window[2], "height": self.window[3], "valid_pixels": self.valid_pixels,
                      "transform": tuple(self.transform)[:6]})


def snap_bbox(transform, width, height, bbox) -> tuple:
    """The mosaic pixels a map box touches, as a window clipped to the mosaic.

    The box is snapped outward to the pixel grid: every pixel whose area
    meets the box's interior is included, so a box drawn on pixel edges is
    exact and any other box grows to the next pixel edges.

    Parameters
    ----------
    transform : affine.Affine
        North-up.
    width, height : int
        The mosaic's size in pixels.
    bbox : (xmin, ymin, xmax, ymax)

    Returns
    -------
    (col_off, row_off, width, height), or None if the box misses the mosaic.

    Examples
    --------
    >>> from affine import Affine
    >>> snap_bbox(Affine(0.5, 0, 100, 0, -0.5, 200), 40, 40, (101.2, 190.0, 102.0, 199.9))
    (2, 0, 2, 20)
    """
    xmin, ymin, xmax, ymax = (float(v) for v in bbox)
    sx, sy = transform.a, -transform.e
    # Rounding before floor/ceil keeps a box already on the grid from growing
    # a pixel through float noise (as lsgis.core.grid.plan_grid does).
    c0 = math.floor(round((xmin - transform.c) / sx, 6))
    c1 = math.ceil(round((xmax - transform.c) / sx, 6))
    r0 = math.floor(round((transform.f - ymax) / sy, 6))
    r1 = math.ceil(round((transform.f - ymin) / sy, 6))
    c0, c1 = max(c0, 0), min(c1, width)
    r0, r1 = max(r0, 0), min(r1, height)
    if c1 <= c0 or r1 <= r0:
        return None
    return (c0, r0, c1 - c0, r1 - r0)


def _parse_polygon_spec(spec) -> tuple:
    """``FILE[:LAYER]`` -> (path, layer or None); a file name containing ':' wins."""
    spec = str(spec)
    if Path(spec).exists() or ":" not in spec:
        return Path(spec), None
    path, layer = spec.rsplit(":", 1)
    return Path(path), (layer or None)


def read_polygons(spec, dst_crs):
    """The polygons of a vector file, in ``dst_crs``, as one shapely geometry.

    Parameters
    ----------
    spec : str
        ``FILE`` or ``FILE:LAYER`` (any vector format pyogrio reads).
    dst_crs : rasterio.crs.CRS
        The mosaic's CRS; the polygons are reprojected into it when their
        own CRS differs (a file without a CRS is taken to be in it).

    Raises
    ------
    InputError
        Missing file or layer, several layers and none named, no polygon, or
        a geometry other than (multi)polygons.
    """
    path, layer = _parse_polygon_spec(spec)
    layer = resolve_layer(path, layer)
    try:
        meta, _, wkb, _ = pyogrio.raw.read(path, layer=layer, columns=[])
    except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError) as exc:
        raise InputError(path, f"cannot read layer '{layer}': {exc}") from None
    geoms = shapely.from_wkb(wkb) if wkb is not None else np.empty(0, object)
    geoms = geoms[~(shapely.is_missing(geoms) | shapely.is_empty(geoms))]
    if not len(geoms):
        raise InputError(path, f"layer '{layer}' holds no geometry")
    types = shapely.get_type_id(geoms)
    bad = ~np.isin(types, [shapely.GeometryType.POLYGON, shapely.GeometryType.MULTIPOLYGON])
    if bad.any():
        raise InputError(path, f"layer '{layer}': a {geoms[bad][0].geom_type} "
                         "geometry; `polygon` takes polygons")
    src_crs = meta.get("crs")
    if src_crs:
        src = pyproj.CRS.from_user_input(src_crs)
        dst = pyproj.CRS.from_user_input(dst_crs.to_wkt())
        if not src.equals(dst, ignore_axis_order=True):
            tr = pyproj.Transformer.from_crs(src, dst, always_xy=True)
            geoms = shapely.transform(geoms, lambda xy: np.column_stack(tr.transform(xy[:, 0], xy[:, 1])))
    return shapely.union_all(shapely.make_valid(geoms))


def _check_window(window, width, height) -> tuple:
    try:
        col, row, w, h = (int(v) for v in window)
    except (TypeError, ValueError):
        raise OptionError("window", "give COL ROW WIDTH HEIGHT, whole pixels") from None
    if any(int(v) != v for v in window):
        raise OptionError("window", "give COL ROW WIDTH HEIGHT, whole pixels")
    if w <= 0 or h <= 0:
        raise OptionError("window", f"width and height must be positive, got {w} x {h}")
    if col < 0 or row < 0 or col + w > width or row + h > height:
        raise OptionError("window", f"{col} {row} {w} {h} is not inside the mosaic's {width} x {height} pixels")
    return (col, row, w, h)


def _esri_wkt(crs) -> str:
    return pyproj.CRS.from_user_input(crs.to_wkt()).to_wkt("WKT1_ESRI")


def export_area(mosaic_path, output_path, bbox=None, polygon=None, window=None, quality=90,
                progress=None, overwrite=True) -> ExportResult:
    """Write part of a mosaic, georeferenced, for other GIS software.

    Give exactly one of ``bbox``, ``polygon`` and ``window``.

    Parameters
    ----------
    mosaic_path : path-like
        A north-up raster (normally the mosaic COG); only the area is read.
    output_path : path-like
        ``.tif``/``.tiff`` (GeoTIFF + ``.tfw`` + ``.prj``), ``.png`` (+
        ``.pgw`` + ``.png.aux.xml``) or ``.jpg``/``.jpeg`` (+ ``.jgw`` +
        ``.jpg.aux.xml``).
    bbox : (xmin, ymin, xmax, ymax), optional
        Map units of the mosaic's CRS; snapped outward to the pixel grid
        (:func:`snap_bbox`) and clipped to the mosaic.
    polygon : str, optional
        ``FILE[:LAYER]``: the polygons' bounding box as for ``bbox``, and
        pixels whose centre is outside every polygon masked out.
    window : (col_off, row_off, width, height), optional
        Mosaic pixels; must lie inside the mosaic.
    quality : int
        JPEG quality, 1-100.
    progress : callable, optional
        ``progress(fraction, message)``.

    Returns
    -------
    ExportResult

    Raises
    ------
    OptionError
        No or several areas, an unknown extension, a box or polygon missing
        the mosaic, a bad window, an area with no valid pixel, or data the
        format cannot hold (16-bit JPEG).
    InputError
        The mosaic or the polygon file cannot be read.
    OutputError
        An output cannot be written. On any error nothing is left at the
        output path or its sidecars.
    """
    # Long: checks, the window (from a box, a polygon or pixels) and the strip-wise
    # writing with its sidecars run under one OutputSet, which must cover them all.
    given = [f"`{name}`" for name, v in (("bbox", bbox), ("polygon", polygon), ("window", window)) if v]
    if len(given) != 1:
        raise OptionError("give one of `bbox` XMIN YMIN XMAX YMAX, `polygon` FILE[:LAYER] or "
                          "`window` COL ROW WIDTH HEIGHT" + (f" (got {' and '.join(given)})" if given else ""))
    output_path = Path(output_path)
    ext = output_path.suffix.lower()
    if ext not in EXPORT_FORMATS:
        raise OptionError("output_path", f"{output_path.name}: unknown extension {output_path.suffix or '(none)'!r} "
                          f"(use {', '.join(EXPORT_FORMATS)})")
    fmt = EXPORT_FORMATS[ext]
    if not (isinstance(quality, int) and 1 <= quality <= 100):
        raise OptionError("quality", f"must be a whole number in 1-100, got {quality!r}")
    mosaic_path = Path(mosaic_path)
    if not mosaic_path.is_file():
        raise InputError(mosaic_path, "not found")
    check_writable(output_path, inputs=[mosaic_path, polygon and _parse_polygon_spec(polygon)[0]],
                   overwrite=overwrite)
    try:
        src = rasterio.open(mosaic_path)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(mosaic_path, f"not a raster GDAL reads: {exc}") from None
    with src:
        T = src.transform
        if T.b != 0 or T.d != 0 or T.a <= 0 or T.e >= 0:
            raise InputError(mosaic_path, "not a north-up raster; export needs the mosaic's own grid")
        if src.crs is None:
            raise InputError(mosaic_path, "has no CRS")
        shape = None
        if window is not None:
            win = _check_window(window, src.width, src.height)
        else:
            if bbox is not None:
                xmin, ymin, xmax, ymax = (float(v) for v in bbox)
                if not all(math.isfinite(v) for v in bbox) or not (xmax > xmin and ymax > ymin):
                    raise OptionError("bbox", "give XMIN YMIN XMAX YMAX with XMAX > XMIN and YMAX > YMIN")
                what = ("bbox", f"{xmin:g} {ymin:g} {xmax:g} {ymax:g}")
            else:
                shape = read_polygons(polygon, src.crs)
                xmin, ymin, xmax, ymax = shape.bounds
                what = ("polygon", str(polygon))
            win = snap_bbox(T, src.width, src.height, (xmin, ymin, xmax, ymax))
            if win is None:
                b = src.bounds
                raise OptionError(what[0], f"{what[1]} is outside the mosaic (its bounds are "
                                  f"{b.left:.3f} {b.bottom:.3f} "
                                  f"{b.right:.3f} {b.top:.3f})")
        col, row, w, h = win
        bands = [i + 1 for i, ci in enumerate(src.colorinterp) if ci != ColorInterp.alpha] or [1]
        dtype = src.dtypes[bands[0] - 1]
        if fmt["driver"] == "JPEG":
            if dtype != "uint8" or len(bands) not in (1, 3):
                raise OptionError("output_path", f"{output_path.name}: JPEG takes 8-bit grey or RGB, the mosaic has "
                                  f"{len(bands)} band(s) of {dtype}; export to .tif or .png")
            if max(w, h) > JPEG_MAX_SIDE:
                raise OptionError("output_path", f"{output_path.name}: {w} x {h} px is larger than JPEG allows "
                                  f"({JPEG_MAX_SIDE}); export to .tif")
        if fmt["driver"] == "PNG" and dtype not in ("uint8", "uint16"):
            raise OptionError("output_path", f"{output_path.name}: PNG takes 8- or 16-bit data, the mosaic is {dtype}")
        transform = window_transform(T, col, row)

        alpha = fmt["driver"] == "PNG"
        profile = {"driver": fmt["driver"], "width": w, "height": h, "count": len(bands) + (1 if alpha else 0),
                   "dtype": dtype, "crs": src.crs, "transform": transform, **fmt["options"]}
        if fmt["driver"] == "GTiff":
            profile.update(compress="DEFLATE", predictor=2, bigtiff="IF_SAFER")
            if w >= 256 and h >= 256:
                profile.update(tiled=True, blockxsize=256, blockysize=256)
        elif fmt["driver"] == "JPEG":
            profile["quality"] = quality

        base = output_path.with_suffix("")
        world = base.with_name(base.name + fmt["world"])
        meta = (base.with_name(base.name + ".prj") if fmt["driver"] == "GTiff"
                else output_path.with_name(output_path.name + ".aux.xml"))
        valid_total = 0
        with OutputSet() as out:
            tmp = out.add(output_path)
            tmp_world, tmp_meta = out.add(world), out.add(meta)
            gdal_world = tmp.with_suffix(fmt.get("gdal_world", fmt["world"]))
            try:
                with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), rasterio.open(tmp, "w", **profile) as dst:
                    if alpha:
                        dst.colorinterp = ([ColorInterp.gray] if len(bands) == 1 else
                                           [ColorInterp.red, ColorInterp.green, ColorInterp.blue]) + [ColorInterp.alpha]
                    for r in range(0, h, STRIP_ROWS):
                        n = min(STRIP_ROWS, h - r)
                        read_win = Window(col, row + r, w, n)
                        data = src.read(bands, window=read_win)
                        mask = src.dataset_mask(window=read_win) > 0
                        if shape is not None:
                            mask &= geometry_mask([shape], out_shape=(n, w), invert=True,
                                                  transform=window_transform(T, col, row + r))
                        data[:, ~mask] = 0
                        valid_total += int(mask.sum())
                        out_win = Window(0, r, w, n)
                        mask8 = mask.astype(np.uint8) * 255
                        if alpha:
                            # Alpha spans the data type: 255 for 8-bit, 65535 for 16-bit.
                            opaque = mask8.astype(dtype)[None] * (1 if dtype == "uint8" else 257)
                            dst.write(np.concatenate([data, opaque]), window=out_win)
                        else:
                            dst.write(data, indexes=list(range(1, len(bands) + 1)), window=out_win)
                            if fmt["driver"] == "GTiff":
                                dst.write_mask(mask8, window=out_win)
                        if progress is not None:
                            progress(min(1.0, (r + n) / h), f"exported {r + n}/{h} rows")
                if valid_total == 0:
                    raise OptionError(f"{', '.join(given)}: the area holds no mosaic pixel (all outside the "
                                      "frames' coverage)")
                if not gdal_world.exists():
                    raise OutputError(f"{output_path}: GDAL wrote no world file")
                os.replace(gdal_world, tmp_world)
                if fmt["driver"] == "GTiff":
                    tmp_meta.write_text(_esri_wkt(src.crs) + "\n")
                else:
                    aux = tmp.with_name(tmp.name + ".aux.xml")
                    if not aux.exists():
                        raise OutputError(f"{output_path}: GDAL wrote no .aux.xml")
                    os.replace(aux, tmp_meta)
            except BaseException as exc:
                # GDAL's world file is named after the temporary, not covered by OutputSet's clean-up.
                for stray in (gdal_world, tmp.with_name(tmp.name + ".aux.xml"), tmp.with_name(tmp.name + ".msk")):
                    if stray.exists():
                        stray.unlink()
                if isinstance(exc, (OSError, rasterio.errors.RasterioError, CPLE_BaseError)) and \
                        not isinstance(exc, LsgisError):
                    raise write_error(output_path, exc) from None  # a full disk, say
                raise
    return ExportResult(output_path, [world, meta], (col, row, w, h), transform, valid_total,
                        [output_path, world, meta])


def read_world_file(path) -> tuple:
    """The six numbers of a world file: A, D, B, E, C, F (C, F the centre of the top-left pixel)."""
    lines = [line.strip() for line in Path(path).read_text().splitlines() if line.strip()]
    if len(lines) != 6:
        raise InputError(path, f"{len(lines)} lines, a world file has 6")
    return tuple(float(v) for v in lines)
