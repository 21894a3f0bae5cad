"""Terrain models from raster files: any GDAL raster, any CRS, elevations or depths.

:func:`read_dem` reads the part of a DEM under a survey, in the survey's CRS, as a
:class:`lsgis.core.relief.TerrainModel` (elevations, m, positive up). A DEM
already in the survey's CRS on a north-up grid is read as it is; any other is
reprojected (bilinear) onto a north-up grid of about its own cell size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
import rasterio.errors
import rasterio.warp
import rasterio.windows
from affine import Affine
from scipy import ndimage

from lsgis.core.altimeter import ALTIMETERS
from lsgis.core.camera import Camera
from lsgis.core.geometry import frame_footprints, frame_homography
from lsgis.core.navigation import Navigation
from lsgis.core.relief import TerrainModel
from lsgis.core.survey import Relief
from lsgis.errors import DemError, OptionError

#: The dataset tag saying whether a raster holds elevations (positive up) or depths (positive down);
#: ``lsgis bathymetry`` and ``lsgis synth`` write it.
CONVENTION_TAG = "LSGIS_DEM_CONVENTION"
CONVENTIONS = ("elevation", "depth")
#: The dataset tag naming the vertical unit (always metres for what lsgis writes).
UNITS_TAG = "LSGIS_VERTICAL_UNITS"


def dem_tags(convention: str = "elevation") -> dict:
    """The dataset tags a DEM lsgis writes carries, so that :func:`read_dem` needs no flag for it."""
    if convention not in CONVENTIONS:
        raise OptionError("convention", f"{convention!r} is not one of {', '.join(CONVENTIONS)}")
    return {CONVENTION_TAG: convention, UNITS_TAG: "metre"}
#: A terrain model is held in memory over the survey: past this many cells it is read coarser.
MAX_DEM_CELLS = 16_000_000
#: Elevations beyond this (m) are not of the Earth's seafloor (the deepest ocean is under 11 km).
MAX_ELEVATION = 12_000.0


@dataclass(frozen=True)
class DemSource:
    """A terrain model file and how to read it (``lsgis cog --dem`` and its flags).

    Attributes
    ----------
    path : str or Path
        Any raster GDAL reads, in any CRS.
    band : int
        1-based band holding the elevations (or depths).
    depth_positive : bool, optional
        The values are depths, positive down (True) or elevations, positive up
        (False); default: the file's :data:`CONVENTION_TAG` tag, else an error.
    altimeter, smoothing, tolerance
        As :class:`lsgis.core.survey.Relief`.
    """

    path: object
    band: int = 1
    depth_positive: bool | None = None
    altimeter: str = "dvl"
    smoothing: float = 0.0
    tolerance: float = 0.5

    def check(self):
        """Raise an :class:`OptionError` on an option no file can satisfy (before any file is read)."""
        if isinstance(self.band, bool) or not isinstance(self.band, int) or self.band < 1:
            raise OptionError("dem_band", f"a band number from 1, got {self.band!r}")
        if self.altimeter not in ALTIMETERS:
            raise OptionError("altimeter", f"{self.altimeter!r} is not one of {', '.join(ALTIMETERS)}")
        for name in ("smoothing", "tolerance"):  # named as lsgis cog's parameters: altitude_smoothing, ...
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise OptionError(f"altitude_{name}", f"a number >= 0, got {v!r}")
        return self


def dem_source(dem) -> DemSource | None:
    """``dem`` as a :class:`DemSource` (a path is one with the defaults), checked; None stays None."""
    if dem is None:
        return None
    return (dem if isinstance(dem, DemSource) else DemSource(dem)).check()


def load_relief(dem, crs, nav: Navigation, camera: Camera) -> Relief:
    """The :class:`~lsgis.core.survey.Relief` of a survey: ``dem`` read under its frames.

    The DEM is read over the flat footprints' extent with a margin of half the
    largest altitude (relief moves footprints, not by more than that).
    """
    source = dem_source(dem)
    H = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    fp = frame_footprints(camera, H)
    ok = np.isfinite(fp).all(axis=(1, 2))
    fp = fp[ok] if ok.any() else np.column_stack([nav.x, nav.y])[:, None, :]
    margin = 0.5 * float(np.max(nav.altitude)) + 1.0
    bounds = (fp[..., 0].min() - margin, fp[..., 1].min() - margin, fp[..., 0].max() + margin,
              fp[..., 1].max() + margin)
    terrain = read_dem(Path(source.path), crs, bounds, source.band, source.depth_positive)
    return Relief(terrain, source.altimeter, float(source.smoothing), float(source.tolerance))


def dem_convention(src, path, depth_positive=None) -> bool:
    """Whether the open raster ``src`` holds depths (True) or elevations (False).

    ``depth_positive`` given wins; else the :data:`CONVENTION_TAG` tag says.

    Raises
    ------
    DemError
        Neither says (naming the file and the parameter to pass).
    """
    if depth_positive is not None:
        return bool(depth_positive)
    tag = src.tags().get(CONVENTION_TAG, "").strip().lower()
    if tag in CONVENTIONS:
        return tag == "depth"
    raise DemError(path, "does not say whether its values are elevations (positive up) or depths (positive "
                   f"down): pass `dem_depth_positive` (its {CONVENTION_TAG} tag is "
                   f"{tag or 'missing'})")


def read_dem(path, crs, bounds, band: int = 1, depth_positive: bool | None = None,
             max_cells: int = MAX_DEM_CELLS) -> TerrainModel:
    """The terrain under ``bounds`` (xmin, ymin, xmax, ymax in ``crs``) from a DEM file.

    Parameters
    ----------
    path : str or Path
        Any raster GDAL reads (GeoTIFF, VRT, NetCDF, ...) with a CRS.
    crs : rasterio CRS
        The survey's projected CRS.
    band : int
        1-based band of elevations (or depths).
    depth_positive : bool, optional
        The values are depths (positive down); default: the file's
        :data:`CONVENTION_TAG` tag, else an error.

    Returns
    -------
    TerrainModel
        Elevations; cells with no data (nodata, NaN, beyond the DEM) filled
        with a local mean and flagged in ``filled``.

    Raises
    ------
    DemError
        Not a raster, no CRS, no data under the survey, values that are not
        seafloor elevations in metres, an unknown vertical convention.
    OptionError
        ``band`` not in the file.
    """
    try:
        src = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise DemError(path, f"not a raster GDAL can read ({str(exc).splitlines()[0]})") from None
    with src:
        if not 1 <= int(band) <= src.count:
            raise OptionError("dem_band", f"{band} is not a band of {path} (it has {src.count})")
        if src.crs is None:
            raise DemError(path, "has no CRS: a terrain model must say where it is")
        depth = dem_convention(src, path, depth_positive)
        nodata = src.nodatavals[int(band) - 1]
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        t = src.transform
        if src.crs == crs and t.b == 0 and t.d == 0 and t.e < 0 < t.a and math.isclose(t.a, -t.e):
            z, x0, y0, cell = _read_window(src, band, (xmin, ymin, xmax, ymax), max_cells)
        else:
            z, x0, y0, cell = _reproject(src, band, crs, (xmin, ymin, xmax, ymax), max_cells, nodata)
    z = z.astype(float)
    if nodata is not None and not math.isnan(nodata):
        z[z == nodata] = np.nan
    if depth:
        z = -z
    valid = np.isfinite(z)
    if not valid.any():
        sb = ", ".join(f"{v:.1f}" for v in bounds)
        raise DemError(path, f"has no data under the survey (survey bounds {sb} in the survey's CRS)")
    worst = float(np.abs(z[valid]).max())
    if worst > MAX_ELEVATION:
        raise DemError(path, f"holds {worst:g}, not a seafloor elevation in metres: a unit error, or another "
                       f"band (`dem_band`)?")
    filled = ~valid
    if filled.any():
        z = _fill(z, valid)
    return TerrainModel(z, x0, y0, cell, filled if filled.any() else None, str(path))


def _read_window(src, band, bounds, max_cells):
    """The DEM's own cells over ``bounds`` (plus one each side), beyond its edge NaN; every ``step``-th
    cell (block averages) when that would be more than ``max_cells``.
    """
    cell = src.transform.a
    win = rasterio.windows.from_bounds(*bounds, transform=src.transform)
    c0, r0 = math.floor(win.col_off) - 1, math.floor(win.row_off) - 1
    c1, r1 = math.ceil(win.col_off + win.width) + 1, math.ceil(win.row_off + win.height) + 1
    step = max(1, math.ceil(math.sqrt((c1 - c0) * (r1 - r0) / max_cells)))
    # Block-aligned, so that the part inside the file lands on whole output cells.
    c0, r0 = c0 // step * step, r0 // step * step
    cols, rows = -(-(c1 - c0) // step), -(-(r1 - r0) // step)
    out = np.full((rows, cols), np.nan)
    a0, b0 = max(c0, 0), max(r0, 0)
    a1, b1 = min(c0 + cols * step, src.width), min(r0 + rows * step, src.height)
    if a1 > a0 and b1 > b0:
        # Read only what is inside the file (a boundless read goes through a warped VRT for nothing).
        shape = (-(-(b1 - b0) // step), -(-(a1 - a0) // step))
        z = src.read(int(band), window=rasterio.windows.Window(a0, b0, a1 - a0, b1 - b0), masked=True,
                     out_shape=shape, resampling=rasterio.enums.Resampling.average)
        i, j = (b0 - r0) // step, (a0 - c0) // step
        out[i:i + shape[0], j:j + shape[1]] = np.ma.filled(z.astype(float), np.nan)
    x0, y0 = src.transform.c + c0 * cell, src.transform.f - r0 * cell
    return out, x0, y0, cell * step


def _reproject(src, band, crs, bounds, max_cells, nodata):
    """The DEM reprojected (bilinear) onto a north-up grid in ``crs`` over ``bounds``, about its own cell size."""
    # The DEM's cell size in the survey's CRS: two steps from its centre cell, transformed.
    t = src.transform
    col, row = src.width / 2, src.height / 2
    cols, rows = np.array([col, col + 1, col]), np.array([row, row, row + 1])
    try:
        X, Y = rasterio.warp.transform(src.crs, crs, t.c + cols * t.a + rows * t.b, t.f + cols * t.d + rows * t.e)
    except (rasterio.errors.RasterioError, ValueError) as exc:
        raise DemError(src.name, f"cannot be reprojected to the survey's CRS ({exc})") from None
    X, Y = np.asarray(X), np.asarray(Y)
    cell = float(min(np.hypot(X[1] - X[0], Y[1] - Y[0]), np.hypot(X[2] - X[0], Y[2] - Y[0])))
    if not (math.isfinite(cell) and cell > 0):
        raise DemError(src.name, "cannot be reprojected to the survey's CRS (its cells do not map to it)")
    xmin, ymin, xmax, ymax = bounds
    cell = max(cell, math.sqrt((xmax - xmin) * (ymax - ymin) / max_cells))
    x0 = math.floor(xmin / cell - 1) * cell
    y0 = math.ceil(ymax / cell + 1) * cell
    cols = math.ceil((xmax - x0) / cell) + 1
    rows = math.ceil((y0 - ymin) / cell) + 1
    out = np.full((rows, cols), np.nan)
    rasterio.warp.reproject(rasterio.band(src, int(band)), out, src_nodata=nodata, dst_nodata=np.nan,
                            dst_transform=Affine(cell, 0.0, x0, 0.0, -cell, y0), dst_crs=crs,
                            resampling=rasterio.warp.Resampling.bilinear)
    return out, x0, y0, cell


def _fill(z, valid):
    """Holes filled with the mean of the valid cells around them, widening until none is left."""
    z = z.copy()
    known = valid.astype(float)
    values = np.where(valid, z, 0.0)
    todo = ~valid
    sigma = 2.0
    while todo.any():
        weight = ndimage.gaussian_filter(known, sigma, mode="nearest")
        total = ndimage.gaussian_filter(values, sigma, mode="nearest")
        ok = todo & (weight > 1e-6)
        z[ok] = total[ok] / weight[ok]
        todo &= ~ok
        sigma *= 2.0
        if sigma > 4 * max(z.shape):
            z[todo] = values.sum() / known.sum()
            break
    return z
