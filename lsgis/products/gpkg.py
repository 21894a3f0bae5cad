"""The survey GeoPackage: frame footprints, the camera track, a coverage count.

One file, three tables, and a fourth beside a mosaic:

- ``footprints``: one polygon a frame, with the navigation attributes;
- ``track``: the camera path, one line a continuous run of frames;
- ``coverage``: UInt16 raster, how many footprints contain each cell centre;
- ``seamlines`` (only with a mosaic, :mod:`lsgis.mosaic.seamlines`): per frame, the
  (Multi)Polygon of mosaic pixels taken from it.

Vectors go through pyogrio (numpy arrays and shapely WKB, no geopandas), the
raster through rasterio's GPKG driver, appended to the same file.  Everything
is vectorised over frames; only the coverage windows are looped over, so the
memory used does not grow with the survey area.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pyogrio.errors
import pyogrio.raw
import rasterio
import rasterio.crs
import shapely
from affine import Affine
from lxml import etree
from rasterio._err import CPLE_BaseError
from rasterio.enums import MergeAlg
from rasterio.errors import RasterioError
from rasterio.features import rasterize
from rasterio.windows import Window

from lsgis._env import gdal_config
from lsgis.core.coverage import coverage_grid
from lsgis.errors import LsgisError, OutputError
from lsgis.io.output import temporary_name
from lsgis.mosaic.cog import cog_profile, write_cog
from lsgis.mosaic.stats import statistics_tags, tile_histogram

#: Coverage is computed and written in full-width strips this many cells
#: tall: a multiple of the 256-cell GPKG tile (LUSTRE'96 at 0.1 m: 24 MB of
#: uint32 counts a strip).
COVERAGE_WINDOW = 512

#: Counts saturate here rather than wrap (a camera hovering for hours).
MAX_COUNT = np.iinfo(np.uint16).max

#: Track breaks where consecutive centres are further apart than
#: ``max(GAP_STEPS * median step, MIN_GAP_M)``.
GAP_STEPS = 10.0
MIN_GAP_M = 5.0

#: Fields written first, in this order; any other attribute keys follow.
FIELD_ORDER = ("image", "index", "time", "x", "y", "altitude", "heading", "pitch", "roll", "area_m2")

# What GDAL (through either binding) raises when it cannot write.
_GDAL_ERRORS = (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError,
                RasterioError, CPLE_BaseError, OSError)

# SQLite leaves these beside a GeoPackage while it is open or after a crash.
_SIDECARS = ("-journal", "-wal", "-shm")


def write_gpkg(path, crs, footprints, attributes, centres, coverage_cell=0.1, progress=None,
               seamlines=None) -> np.ndarray:
    """Write the survey GeoPackage: ``footprints``, ``track``, ``coverage`` and maybe ``seamlines``.

    Parameters
    ----------
    path : str or Path
        The .gpkg to write, used as given (callers pass a temporary name and
        move it into place).  A file already there is replaced; on any failure
        whatever was written is removed.
    crs : pyproj.CRS
        Projected CRS of all coordinates, metres.  Written by its EPSG code
        when it has one, so GIS software shows "EPSG:xxxxx".
    footprints : ndarray, shape (N, P, 2)
        Corners TL, TR, BR, BL (P = 4), or border points from TL (over relief).
        Frame corners TL, TR, BR, BL, (easting, northing).
    attributes : dict
        Length-N columns, one field each: ``image`` (str), ``index`` (int),
        ``x``, ``y``, ``altitude``, ``heading``, ``pitch``, ``roll`` (degrees),
        ``area_m2``, and optionally ``time`` (float seconds since the Unix
        epoch, UTC; written as a DateTime field, NaN as null; absent or None
        means no ``time`` field).  Further keys become further fields.
    centres : ndarray, shape (N, 2)
        Camera centres (easting, northing), survey order.
    coverage_cell : float
        Coverage cell size, metres.
    progress : callable, optional
        ``progress(fraction, message)``, called with fractions rising from 0
        to 1.0.  Whatever it raises propagates, after the file is removed.
    seamlines : dict, optional
        The mosaic's seamlines (:func:`lsgis.mosaic.seamlines.seamline_layer`):
        ``geometry`` (MultiPolygons), ``fields`` (``image``, ``index``,
        ``area_m2``) and ``metadata`` (layer metadata, str to str).  None:
        no ``seamlines`` layer (no mosaic).

    Returns
    -------
    ndarray, (1, 65536)
        The exact histogram of the coverage counts (:mod:`lsgis.mosaic.stats`), for
        :func:`write_coverage_tif`.

    Raises
    ------
    OutputError
        GDAL could not write ``path``.
    ValueError
        The inputs are inconsistent (lengths, shapes, invalid polygons).
    """
    path = Path(path)
    footprints = np.asarray(footprints, dtype=float)
    centres = np.asarray(centres, dtype=float)
    fields = field_columns(attributes, len(footprints))
    check_inputs(footprints, centres, fields, coverage_cell)
    polygons = footprint_polygons(footprints)
    report = progress if progress is not None else (lambda fraction, message: None)
    srs = crs_for_gdal(crs)

    try:
        remove_gpkg(path)
        report(0.0, "writing footprints")
        write_footprints(path, srs, polygons, fields)
        report(0.1, "writing track")
        write_track(path, srs, centres, fields["index"])
        if seamlines is not None:
            report(0.15, "writing seamlines")
            write_seamlines(path, srs, seamlines)
        report(0.2, "writing coverage")
        histogram = write_coverage(path, srs, polygons, footprints, coverage_cell,
                                   lambda f: report(0.2 + 0.75 * f, "writing coverage"))
        report(1.0, "GeoPackage written")
        return histogram
    except BaseException:
        # Keep the original error: a failed cleanup must not replace it.
        with contextlib.suppress(OutputError):
            remove_gpkg(path)
        raise


def field_columns(attributes, n) -> dict:
    """Attribute columns as arrays pyogrio writes, standard fields first.

    Strings become object arrays (pyogrio writes those as String); ``time``
    becomes ``datetime64[ms]``, or is dropped when absent or None.
    """
    names = [k for k in FIELD_ORDER if k in attributes]
    names += [k for k in attributes if k not in FIELD_ORDER]
    columns = {}
    for name in names:
        values = attributes[name]
        if values is None:
            continue
        array = epoch_to_datetime(values) if name == "time" else np.asarray(values)
        if array.dtype.kind in "USO":
            array = np.array([None if v is None else str(v) for v in values], dtype=object)
        if array.shape != (n,):
            raise ValueError(f"attribute '{name}' has shape {array.shape}, expected ({n},)")
        columns[name] = array
    return columns


def epoch_to_datetime(seconds) -> np.ndarray:
    """Float seconds since the Unix epoch -> ``datetime64[ms]`` (NaT for NaN).

    Milliseconds because that is what GDAL stores.
    """
    seconds = np.asarray(seconds, dtype=float)
    ms = np.rint(np.where(np.isfinite(seconds), seconds, 0.0) * 1e3).astype(np.int64)
    out = ms.astype("datetime64[ms]")
    out[~np.isfinite(seconds)] = np.datetime64("NaT", "ms")  # a unit: numpy 2.5 deprecates the generic one
    return out


def check_inputs(footprints, centres, fields, coverage_cell):
    """Raise ValueError on inputs no GeoPackage could be written from."""
    n = len(footprints)
    if footprints.ndim != 3 or footprints.shape[1] < 4 or footprints.shape[2] != 2:
        raise ValueError(f"footprints have shape {footprints.shape}, expected (N, P >= 4, 2)")
    if n == 0:
        raise ValueError("no frames: a GeoPackage needs at least one footprint")
    if centres.shape != (n, 2):
        raise ValueError(f"centres have shape {centres.shape}, expected ({n}, 2)")
    for required in ("image", "index"):
        if required not in fields:
            raise ValueError(f"attributes lack '{required}'")
    if not (np.isfinite(coverage_cell) and coverage_cell > 0):
        raise ValueError(f"coverage cell must be a positive number of metres, got {coverage_cell}")


def crs_for_gdal(crs) -> str:
    """"EPSG:code" when the CRS has one (QGIS then shows it), else its WKT."""
    code = crs.to_epsg()
    return f"EPSG:{code}" if code is not None else crs.to_wkt()


@contextlib.contextmanager
def gdal_errors(path, what):
    """Turn what GDAL raises while writing into :class:`OutputError`."""
    try:
        yield
    except LsgisError:
        raise
    except _GDAL_ERRORS as exc:
        raise OutputError(f"{path}: cannot write the GeoPackage {what}: {exc}") from exc


def remove_gpkg(path: Path):
    """Delete a GeoPackage and any SQLite sidecars beside it."""
    for name in (path, *(path.with_name(path.name + s) for s in _SIDECARS)):
        try:
            name.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputError(f"{name}: cannot remove: {exc}") from exc


def footprint_polygons(footprints) -> np.ndarray:
    """Shapely polygons, exterior counter-clockwise, first vertex TL.

    TL, TR, BR, BL runs clockwise on a north-up map, so usually every ring is
    reversed (its first vertex kept); done in numpy so it works on any shapely 2.
    Rings of any number of vertices (footprints over relief have more; one
    that folds over itself there is replaced by its convex hull).

    Raises
    ------
    ValueError
        Some footprint is not a valid polygon (self-crossing, degenerate).
    """
    x, y = footprints[..., 0], footprints[..., 1]
    signed = np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    reverse = np.r_[0, np.arange(footprints.shape[1] - 1, 0, -1)]
    ring = np.where((signed < 0)[:, None, None], footprints[:, reverse], footprints)
    polygons = shapely.polygons(ring)  # closes the rings
    bad = np.flatnonzero(~shapely.is_valid(polygons))
    if bad.size and footprints.shape[1] > 4:
        # Over relief a border ray can fall behind a ridge its neighbour clears, folding the ring: its
        # convex hull is the area the frame spans.
        polygons[bad] = shapely.convex_hull(polygons[bad])
        bad = np.flatnonzero(~shapely.is_valid(polygons))
    if bad.size:
        raise ValueError(f"{bad.size} footprint(s) are not valid polygons, e.g. frame {bad[:5].tolist()}")
    return polygons


def write_footprints(path, srs, polygons, fields):
    """Write layer ``footprints``, one polygon a frame with its attributes."""
    geometry = shapely.to_wkb(polygons)
    masks = [np.isnat(v) if v.dtype.kind == "M" else None for v in fields.values()]
    # 100 is GDAL's code for UTC: times are stored as ...Z, not as local time.
    offsets = {k: np.full(len(v), 100, dtype=np.int16) for k, v in fields.items() if v.dtype.kind == "M"}
    with gdal_errors(path, "layer 'footprints'"):
        pyogrio.raw.write(
            str(path), geometry, list(fields.values()), list(fields), field_mask=masks,
            layer="footprints", driver="GPKG", geometry_type="Polygon", crs=srs,
            gdal_tz_offsets=offsets,
            # GeoPackage 1.2: GDAL 3.6 (Debian 12's QGIS) warns on every open of 1.4.
            dataset_options={"VERSION": "1.2"},
            layer_options={"SPATIAL_INDEX": "YES",
                           "DESCRIPTION": "Seafloor footprint of each frame"})


def write_seamlines(path, srs, seamlines):
    """Write layer ``seamlines``, one MultiPolygon a frame the mosaic took pixels from."""
    fields = seamlines["fields"]
    with gdal_errors(path, "layer 'seamlines'"):
        pyogrio.raw.write(
            str(path), shapely.to_wkb(seamlines["geometry"]), list(fields.values()), list(fields),
            layer="seamlines", driver="GPKG", geometry_type="MultiPolygon", crs=srs,
            layer_metadata=seamlines.get("metadata"),
            layer_options={"SPATIAL_INDEX": "YES",
                           "DESCRIPTION": "Mosaic pixels taken from each frame"})


def track_segments(centres, gap=None):
    """Split the camera path where consecutive centres jump further than ``gap``.

    Parameters
    ----------
    centres : ndarray, shape (N, 2)
    gap : float, optional
        Defaults to ``max(10 * median step, 5 m)``.

    Returns
    -------
    starts, stops : ndarray of int
        Row ranges ``[start, stop)`` of each segment with a length; one-frame
        and zero-length runs are dropped, since they are not lines.
    lengths : ndarray of float
        Path length of each segment, metres.
    """
    steps = np.hypot(*np.diff(centres, axis=0).T) if len(centres) > 1 else np.empty(0)
    if steps.size == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, np.empty(0)
    if gap is None:
        gap = max(GAP_STEPS * float(np.median(steps)), MIN_GAP_M)
    breaks = np.flatnonzero(steps > gap) + 1
    starts = np.concatenate([[0], breaks])
    stops = np.concatenate([breaks, [len(centres)]])
    walked = np.concatenate([[0.0], np.cumsum(steps)])
    lengths = walked[stops - 1] - walked[starts]
    keep = lengths > 0
    return starts[keep], stops[keep], lengths[keep]


def write_track(path, srs, centres, index):
    """Write layer ``track``, one LineString a continuous run of frames."""
    starts, stops, lengths = track_segments(centres)
    counts = stops - starts
    # Rows of every kept segment, concatenated: start + position within segment.
    segment = np.repeat(np.arange(counts.size), counts)
    rows = starts[segment] + np.arange(segment.size) - (np.cumsum(counts) - counts)[segment]
    lines = shapely.linestrings(centres[rows], indices=segment) if counts.size \
        else np.empty(0, dtype=object)
    index = np.asarray(index, dtype=np.int64)
    columns = {"first_index": index[starts], "last_index": index[stops - 1],
               "frames": counts.astype(np.int64), "length_m": lengths}
    with gdal_errors(path, "layer 'track'"):
        pyogrio.raw.write(
            str(path), shapely.to_wkb(lines),
            list(columns.values()), list(columns), layer="track", driver="GPKG",
            geometry_type="LineString", crs=srs,
            layer_options={"DESCRIPTION": "Camera path, split at navigation gaps"})


def count_window(polygons, bounds, transform, window) -> np.ndarray:
    """Footprints whose polygon contains each cell centre of ``window``, uint16.

    ``bounds`` (N, 4) pre-selects the frames that can reach the window, so
    rasterize only ever sees the few polygons near it.
    """
    # By hand rather than ``transform * (col, row)``: affine 3 deprecates ``*``.
    cell = transform.a
    x0 = transform.c + window.col_off * cell
    y1 = transform.f - window.row_off * cell
    x1, y0 = x0 + window.width * cell, y1 - window.height * cell
    near = np.flatnonzero((bounds[:, 0] < x1) & (bounds[:, 2] > x0) &
                          (bounds[:, 1] < y1) & (bounds[:, 3] > y0))
    shape = (int(window.height), int(window.width))
    if near.size == 0:
        return np.zeros(shape, dtype=np.uint16)
    # uint32 so that more than 65535 frames on a cell saturate instead of wrapping.
    counts = rasterize(((polygons[i], 1) for i in near), out_shape=shape,
                       transform=Affine(cell, 0.0, x0, 0.0, -cell, y1),
                       fill=0, merge_alg=MergeAlg.add, all_touched=False, dtype="uint32")
    return np.minimum(counts, MAX_COUNT).astype(np.uint16)


def write_coverage(path, srs, polygons, footprints, cell, progress) -> np.ndarray:
    """Append raster table ``coverage`` (UInt16 frame counts) to the GeoPackage.

    ``progress(fraction)`` is called outside the GDAL error handling, so what
    it raises reaches the caller unchanged. The band gets GDAL's
    ``STATISTICS_*`` over all its cells (0 is a count here, not nodata), from
    the exact histogram of the counts as they are written, which is returned.
    """
    bounds = np.column_stack([footprints[..., 0].min(1), footprints[..., 1].min(1),
                              footprints[..., 0].max(1), footprints[..., 1].max(1)])
    transform, width, height = coverage_grid(footprints, cell)
    # Full-width strips: each completes its tiles, so GDAL writes them once,
    # instead of keeping half-written tiles (measured 2x slower, or 0.3 GB more).
    step = COVERAGE_WINDOW
    windows = [Window(0, r, width, min(step, height - r)) for r in range(0, height, step)]
    crs = rasterio.crs.CRS.from_user_input(srs)
    # UInt16 goes in the GPKG tiled gridded coverage extension; GDAL allows only
    # PNG tiles for 16-bit integers (TIFF is refused with a warning, then ignored).
    # No nodata: 0 means "no frame saw this cell", a real value.
    options = dict(APPEND_SUBDATASET="YES", RASTER_TABLE="coverage", TILE_FORMAT="PNG",
                   BLOCKSIZE=256, GRID_CELL_ENCODING="grid-value-is-area",
                   FIELD_NAME="frames", RASTER_IDENTIFIER="coverage",
                   RASTER_DESCRIPTION="Number of frames whose footprint contains the cell centre",
                   QUANTITY_DEFINITION="Number of frames whose footprint contains the cell centre")
    what = "raster 'coverage'"
    # A bounded block cache (bytes): GDAL's default (5% of RAM) holds every written tile.
    with gdal_config():
        return _write_coverage_windows(path, what, crs, transform, width, height, options, windows, polygons,
                                       bounds, progress)


def _write_coverage_windows(path, what, crs, transform, width, height, options, windows, polygons, bounds,
                            progress):
    with gdal_errors(path, what):
        dst = rasterio.open(path, "w", driver="GPKG", width=width, height=height, count=1,
                            dtype="uint16", crs=crs, transform=transform, **options)
    histogram = np.zeros((1, MAX_COUNT + 1), np.int64)
    try:
        done = 0.0
        for i, window in enumerate(windows, 1):
            counts = count_window(polygons, bounds, transform, window)
            histogram += tile_histogram(counts)
            with gdal_errors(path, what):
                dst.write(counts, 1, window=window)
            # A handful of reports, not one per window of a large survey.
            if i == len(windows) or i / len(windows) >= done + 0.1:
                done = i / len(windows)
                progress(done)
        with gdal_errors(path, what):
            dst.update_tags(1, **statistics_tags(histogram, width * height)[0])
    finally:
        with gdal_errors(path, what):
            dst.close()  # flushes the last tiles: may fail too (disk full)
    return histogram


def coverage_tif_path(gpkg_path) -> Path:
    """Where the coverage COG goes beside a GeoPackage: ``survey.gpkg`` -> ``survey.coverage.tif``."""
    gpkg_path = Path(gpkg_path)
    return gpkg_path.with_name(gpkg_path.stem + ".coverage.tif")


#: The coverage COG's nodata: cells no footprint contains. ArcGIS and QGIS then draw only the
#: surveyed area, and the statistics (a count's mean, minimum) are over the covered cells.
COVERAGE_NODATA = 0


def write_coverage_tif(gpkg_path, tif_path, histogram, threads=None) -> None:
    """Copy the GeoPackage's ``coverage`` raster to a UInt16 COG, nodata 0, with statistics.

    Parameters
    ----------
    gpkg_path : path-like
        A GeoPackage :func:`write_gpkg` wrote (possibly under a temporary name).
    tif_path : path-like
        The COG to write, used as given (callers pass a temporary name).
    histogram : ndarray, (1, 65536)
        What :func:`write_gpkg` returned: the counts' exact histogram, so the
        statistics (over covered cells) cost no second read.

    The copy is DEFLATE with the horizontal predictor (2, integers) in
    512-cell tiles, overviews averaging the covered cells; same grid, CRS and
    counts as the GeoPackage's table.

    Raises
    ------
    OutputError
    """
    gpkg_path, tif_path = Path(gpkg_path), Path(tif_path)
    source = f"GPKG:{gpkg_path.resolve()}:coverage"
    with gdal_errors(gpkg_path, "raster 'coverage'"), rasterio.open(source) as src:
        width, height, crs, transform = src.width, src.height, src.crs, src.transform
    covered = histogram.copy()
    covered[:, COVERAGE_NODATA] = 0
    tags = statistics_tags(covered, width * height)[0]
    # A VRT naming the nodata and the statistics: the COG driver copies both into the COG.
    root = etree.Element("VRTDataset", rasterXSize=str(width), rasterYSize=str(height))
    etree.SubElement(root, "SRS").text = crs.to_wkt()
    etree.SubElement(root, "GeoTransform").text = ", ".join(repr(v) for v in transform.to_gdal())
    band = etree.SubElement(root, "VRTRasterBand", dataType="UInt16", band="1")
    etree.SubElement(band, "NoDataValue").text = str(COVERAGE_NODATA)
    etree.SubElement(band, "Description").text = "frames"
    md = etree.SubElement(band, "Metadata")
    for key, value in tags.items():
        etree.SubElement(md, "MDI", key=key).text = value
    src_el = etree.SubElement(band, "SimpleSource")
    etree.SubElement(src_el, "SourceFilename", relativeToVRT="0").text = source
    etree.SubElement(src_el, "SourceBand").text = "1"
    vrt = temporary_name(tif_path.with_suffix(".vrt"))
    try:
        vrt.write_bytes(etree.tostring(root))
        write_cog(vrt, tif_path, cog_profile("DEFLATE", predictor=2), threads=threads)
    finally:
        with contextlib.suppress(FileNotFoundError):
            vrt.unlink()
