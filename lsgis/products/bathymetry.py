"""Seafloor elevation from the vehicle's own soundings (``lsgis bathymetry``).

Each navigation row is a *sounding*: the vehicle's depth below the sea surface
plus the altimeter's range to the seafloor puts the seafloor at elevation
``-(depth + altitude)`` (metres, positive up, the sea surface at 0). Without a
camera the sounding lies under the navigation's reference point; with one it
lies where the camera's optical axis meets that seafloor, so that the grid
lines up with the mosaic's principal points.

The soundings are triangulated once (Delaunay, scipy's Qhull) and the grid is
interpolated in row blocks: memory is O(soundings) plus a block of cells,
whatever the survey's area. Cells farther than ``max_distance`` from every
sounding are nodata (a k-d tree answers that), so nothing is invented far
from the track. ``smooth`` is a Gaussian that respects nodata (normalised
convolution), computed on blocks with a halo so that it equals the whole-grid
filter. The output is a Float32 COG, nodata NaN (docs/bathymetry.md says why).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import rasterio
import rasterio.errors
import scipy.ndimage
import scipy.spatial
from scipy.interpolate import CloughTocher2DInterpolator, LinearNDInterpolator

from lsgis._env import blas_threads, gdal_config
from lsgis.core.camera import Camera
from lsgis.core.geometry import MAX_RAY_ANGLE_DEG, camera_centres, rotation_body_to_ned
from lsgis.core.grid import MosaicGrid, plan_grid
from lsgis.core.navigation import Navigation
from lsgis.errors import LsgisError, NavigationError, OptionError
from lsgis.io.dem import dem_tags
from lsgis.io.output import temporary_name, write_error
from lsgis.mosaic.cog import cog_profile, write_cog
from lsgis.progress import Stages

#: Interpolation methods: piecewise linear on the triangulation, Clough-Tocher (C1 cubic) on it, or the
#: nearest sounding.
METHODS = ("linear", "cubic", "nearest")
#: The grid cell (m) when none is given: an imaging survey's soundings are a frame (~0.3-1 m) apart.
DEFAULT_CELL = 0.5
#: Default ``max_distance``: this many median steps between consecutive soundings ...
STEPS = 3.0
#: ... or, when the survey has neighbouring passes (a lawnmower's lines), this fraction of their spacing,
#: so that the seafloor between adjacent lines (D/2 from either) is gridded, with room for lines that wander ...
PASS_FRACTION = 0.75
#: ... provided the passes are near: this fraction of the spacing at most this many median altitudes. An
#: imaging survey's adjacent lines are about a footprint (~0.8 altitude) apart; passes farther apart than
#: that were not surveyed between, and are left as strips.
PASS_ALTITUDES = 2.0
#: Two soundings are on different passes when the track between them is this many times longer than the
#: straight line between them (1 on a straight line, pi/2 across a U-turn).
PASS_RATIO = 3.0
#: Cells gridded at once (a block of full-width rows): ~40 bytes a cell of working arrays, ~80 MB.
BLOCK_CELLS = 1 << 21
#: The Gaussian's radius in sigmas (scipy's ``truncate``): the halo a block needs to filter as the whole grid.
TRUNCATE = 4.0
#: The COG's nodata. NaN is "no value" to every reader and every arithmetic: QGIS takes NaN as nodata even
#: without the tag, and a resampler or a script that ignores the tag spreads NaN, never a -9999 m cliff.
NODATA = float("nan")
#: How many soundings the grid was made from (a dataset tag, beside :func:`lsgis.io.dem.dem_tags`' convention
#: and unit, which the DEM reader of ``lsgis cog --dem`` reads).
SOUNDINGS_TAG = "LSGIS_SOUNDINGS"


@dataclass(frozen=True)
class Soundings:
    """Seafloor points: map x, y (m) and elevation z (m, positive up), with the altitude each was measured from."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    altitude: np.ndarray

    def __len__(self):
        return len(self.z)


@dataclass(frozen=True)
class BathymetrySummary:
    """What :func:`write_bathymetry` gridded: the grid, the distance used and the values written."""

    grid: MosaicGrid
    soundings: int
    max_distance: float
    method: str
    smooth: float
    valid_cells: int
    minimum: float
    maximum: float
    mean: float
    stddev: float

    @property
    def nodata_fraction(self) -> float:
        """Fraction (0-1) of the grid's cells that are nodata."""
        return 1.0 - self.valid_cells / (self.grid.width * self.grid.height)


def check_bathymetry_options(cell, max_distance=None, smooth=0.0, method="linear") -> None:
    """Raise :class:`OptionError` for a ``cell``, ``max_distance``, ``smooth`` or ``method`` lsgis cannot use."""
    if not _positive(cell):
        raise OptionError("cell", f"must be a positive number of metres, got {cell!r}")
    if max_distance is not None and not _positive(max_distance):
        raise OptionError("max_distance", f"must be a positive number of metres, got {max_distance!r}")
    if not (_number(smooth) and smooth >= 0):
        raise OptionError("smooth", f"must be 0 (none) or a positive number of metres, got {smooth!r}")
    if method not in METHODS:
        raise OptionError("method", f"{method!r} is not one of {', '.join(METHODS)}")


def _number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
        and math.isfinite(value)


def _positive(value) -> bool:
    return _number(value) and value > 0


def soundings_from_navigation(nav: Navigation, camera: Camera | None = None) -> Soundings:
    """The seafloor soundings of a navigation: one a row, elevation ``-(depth + altitude)``.

    Parameters
    ----------
    nav : Navigation
        With ``depth`` (m below the sea surface, positive down) and
        ``altitude`` (the altimeter's vertical range to the seafloor, m).
    camera : Camera, optional
        Without it a sounding lies at the navigation's (x, y). With it, where
        the camera's optical axis meets the seafloor: the camera centre (the
        lever arm applied) plus the axis ``R_nb @ R_BC @ [0, 0, 1]`` (NED)
        scaled to the camera's height above the floor. The intrinsics do not
        matter: the optical axis is the principal point's ray.

    Returns
    -------
    Soundings

    Raises
    ------
    NavigationError
        No depth (naming the file and ``depth_column``), a depth that is not a
        number, or (with a camera) a camera at or below the seafloor or
        looking at the horizon, naming the row.
    """
    if nav.depth is None:
        raise NavigationError(nav.source, "no vehicle depth: add a 'Depth' column (the header word, after the "
                              "7 columns or after Time) or give `depth_column`", field="depth")
    depth = np.asarray(nav.depth, dtype=float)
    bad = np.flatnonzero(~np.isfinite(depth))
    if bad.size:
        raise NavigationError(**nav.location(bad[0], "depth"), message="the depth is not a finite number")
    z = -(depth + nav.altitude)
    if camera is None:
        return Soundings(np.asarray(nav.x, float), np.asarray(nav.y, float), z, np.asarray(nav.altitude, float))
    xc, yc, hc = camera_centres(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    # The default mounting's optical axis is the body's down axis (R_BC @ [0, 0, 1] = [0, 0, 1]).
    axis = rotation_body_to_ned(nav.heading, nav.pitch, nav.roll)[:, :, 2]  # north, east, down
    below = np.flatnonzero(hc <= 0)
    if below.size:
        raise NavigationError(**nav.location(below[0], "altitude"),
                              message=f"the camera centre is {-hc[below[0]]:.3g} m below the seafloor (the "
                                      "altitude less the lever arm's down): is the lever arm's sign right?")
    slant = np.flatnonzero(axis[:, 2] <= math.cos(math.radians(MAX_RAY_ANGLE_DEG)))
    if slant.size:
        raise NavigationError(**nav.location(slant[0], "pitch"),
                              message=f"the optical axis is more than {MAX_RAY_ANGLE_DEG:g} deg from the vertical")
    reach = hc / axis[:, 2]
    return Soundings(xc + reach * axis[:, 1], yc + reach * axis[:, 0], z, hc)


def default_max_distance(soundings: Soundings) -> float:
    """How far from every sounding a cell may be and still be gridded, by default (m).

    :data:`STEPS` median steps between consecutive soundings; when the
    survey has neighbouring passes within :data:`PASS_ALTITUDES` median
    altitudes (:func:`pass_spacing` D, scaled by :data:`PASS_FRACTION`), at
    least ``PASS_FRACTION * D``, so that a lawnmower's lines are gridded
    between, not left as strips.
    """
    x, y = soundings.x, soundings.y
    steps = np.hypot(np.diff(x), np.diff(y))
    steps = steps[steps > 0]
    distance = STEPS * float(np.median(steps)) if steps.size else 0.0
    spacing = pass_spacing(x, y)
    if spacing is not None and PASS_FRACTION * spacing <= PASS_ALTITUDES * float(np.median(soundings.altitude)):
        distance = max(distance, PASS_FRACTION * spacing)
    return distance


def pass_spacing(x, y, sample: int = 4000, k: int = 64) -> float | None:
    """The median distance from a sounding to the nearest one on another pass of the track (m), or None.

    Another pass: the track between the two is :data:`PASS_RATIO` times
    longer than the straight line. Up to ``sample`` soundings ask their ``k``
    nearest neighbours; when most find none on another pass (the same pass
    is dense around them) the track is thinned by 8, then 64, and asked
    again. None when most soundings have no other pass in reach (one line).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    points = np.column_stack([x - x.mean(), y - y.mean()]) if n else np.empty((0, 2))
    for thin in (1, 8, 64):
        kept = np.arange(0, n, thin)
        if len(kept) < 3:
            return None
        tree = scipy.spatial.cKDTree(points[kept])
        ask = kept[np.unique(np.linspace(0, len(kept) - 1, min(sample, len(kept))).astype(int))]
        dist, near = tree.query(points[ask], k=min(k, len(kept)))
        other = (dist > 0) & (np.abs(along[kept[near]] - along[ask, None]) > PASS_RATIO * dist)
        found = other.any(axis=1)
        if found.mean() >= 0.5:
            first = np.argmax(other[found], axis=1)
            return float(np.median(dist[found][np.arange(found.sum()), first]))
    return None


class SurfaceModel:
    """The soundings triangulated once, evaluated at any cell centres.

    Coordinates are taken relative to the soundings' centre: Qhull on raw
    UTM coordinates (4e6 m) would lose millimetres to rounding.

    Raises
    ------
    NavigationError
        Fewer than 3 soundings, or all on one line, for ``linear``/``cubic``.
    """

    def __init__(self, soundings: Soundings, method: str, max_distance: float, source=None):
        self.origin = (float(np.mean(soundings.x)), float(np.mean(soundings.y)))
        self.points = np.column_stack([soundings.x - self.origin[0], soundings.y - self.origin[1]])
        self.z = np.asarray(soundings.z, dtype=float)
        self.method, self.max_distance = method, float(max_distance)
        self.tree = scipy.spatial.cKDTree(self.points)
        self.interpolate = None
        if method == "nearest":
            return
        if len(self.z) < 3:
            raise NavigationError(source, f"{len(self.z)} soundings: `method` {method} needs at least 3 "
                                  "(`method` nearest takes any)")
        try:
            tri = scipy.spatial.Delaunay(self.points)
        except scipy.spatial.QhullError:
            raise NavigationError(source, f"the soundings lie on one line: `method` {method} cannot triangulate "
                                  "them (`method` nearest can)", field="x") from None
        self.interpolate = (LinearNDInterpolator(tri, self.z) if method == "linear"
                            else CloughTocher2DInterpolator(tri, self.z))

    def __call__(self, x, y) -> np.ndarray:
        """Elevations at map points ``x, y`` (same shape), NaN beyond ``max_distance`` or outside the hull."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        query = np.column_stack([x.ravel() - self.origin[0], y.ravel() - self.origin[1]])
        dist, nearest = self.tree.query(query, k=1, distance_upper_bound=self.max_distance)
        near = np.isfinite(dist)
        out = np.full(len(query), np.nan)
        if self.interpolate is None:
            out[near] = self.z[nearest[near]]
        elif near.any():
            out[near] = self.interpolate(query[near])
        return out.reshape(x.shape)


def bathymetry_grid(soundings: Soundings, cell: float, max_distance: float, method: str) -> MosaicGrid:
    """The north-up grid of ``cell`` metres over the soundings, snapped as :func:`plan_grid` snaps.

    ``nearest`` reaches ``max_distance`` beyond the outermost soundings; the
    triangulation ends at their hull.
    """
    pad = max_distance if method == "nearest" else 0.0
    bounds = (soundings.x.min() - pad, soundings.y.min() - pad, soundings.x.max() + pad, soundings.y.max() + pad)
    try:
        return plan_grid(bounds, cell)
    except OptionError as exc:
        raise OptionError("cell", exc.reason) from None


def elevation_blocks(model: SurfaceModel, grid: MosaicGrid, smooth: float = 0.0, block_cells: int = BLOCK_CELLS):
    """The grid's elevations, float32, as ``(row_off, rows)`` blocks of full-width rows, top to bottom.

    ``smooth`` (m) is the sigma of a Gaussian over the valid cells only:
    ``G * (z w) / G * w`` with ``w`` the valid mask, so an edge is not pulled
    toward nodata, and nodata stays nodata. Each block is interpolated with a
    halo of the filter's radius, so blocks filter as the whole grid does.
    """
    sigma = smooth / grid.pixel_size
    halo = int(TRUNCATE * sigma + 0.5) if smooth > 0 else 0
    rows = max(1, block_cells // grid.width, halo)
    xs = grid.x0 + (np.arange(grid.width) + 0.5) * grid.pixel_size
    for r0 in range(0, grid.height, rows):
        r1 = min(grid.height, r0 + rows)
        h0, h1 = max(0, r0 - halo), min(grid.height, r1 + halo)
        ys = grid.y0 - (np.arange(h0, h1) + 0.5) * grid.pixel_size
        z = model(*np.meshgrid(xs, ys))
        if halo:
            valid = np.isfinite(z)
            weight = valid.astype(float)
            kw = dict(sigma=sigma, mode="constant", cval=0.0, truncate=TRUNCATE)
            total = scipy.ndimage.gaussian_filter(np.where(valid, z, 0.0), **kw)
            norm = scipy.ndimage.gaussian_filter(weight, **kw)
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.where(valid, total / norm, np.nan)
        yield r0, z[r0 - h0:r1 - h0].astype(np.float32)


# scipy's Delaunay computes each triangle's barycentric transform with a small LAPACK call: on a loaded
# 2-core machine the 40,000 triangles of 20,000 soundings took 8-16 s with 2 OpenBLAS threads, 0.1 s with 1.
@blas_threads()
def grid_elevation(soundings: Soundings, cell: float = DEFAULT_CELL, max_distance: float | None = None,
                   smooth: float = 0.0, method: str = "linear", block_cells: int = BLOCK_CELLS):
    """The elevation grid in memory: ``(grid, array)`` (float32, NaN nodata); for small areas and tests.

    Parameters as :func:`write_bathymetry`.
    """
    check_bathymetry_options(cell, max_distance, smooth, method)
    max_distance = max_distance or max(default_max_distance(soundings), cell)
    model = SurfaceModel(soundings, method, max_distance)
    grid = bathymetry_grid(soundings, cell, max_distance, method)
    out = np.empty((grid.height, grid.width), np.float32)
    for r0, block in elevation_blocks(model, grid, smooth, block_cells):
        out[r0:r0 + len(block)] = block
    return grid, out


@blas_threads()  # as grid_elevation
def write_bathymetry(path, crs, soundings: Soundings, cell: float = DEFAULT_CELL, max_distance: float | None = None,
                     smooth: float = 0.0, method: str = "linear", source=None, progress=None,
                     threads=None) -> BathymetrySummary:
    """Grid ``soundings`` into a Float32 elevation COG at ``path``.

    Parameters
    ----------
    path : path-like
        The COG to write, used as given (callers pass a temporary name and
        move it into place). A staging GeoTIFF beside it is removed.
    crs : rasterio CRS
        The projected CRS of the soundings' x, y.
    soundings : Soundings
        From :func:`soundings_from_navigation`.
    cell : float
        Grid cell, m.
    max_distance : float, optional
        Cells farther than this from every sounding (m) are nodata; default
        :func:`default_max_distance` (at least ``cell``).
    smooth : float
        Gaussian sigma (m) over the valid cells; 0 none.
    method : str
        One of :data:`METHODS`.
    source : path-like, optional
        The navigation file, named by the errors.
    progress : callable, optional
        ``progress(fraction, message)``.
    threads : int, optional
        GDAL threads for the COG copy.

    Returns
    -------
    BathymetrySummary

    Raises
    ------
    OptionError, NavigationError, OutputError
    """
    check_bathymetry_options(cell, max_distance, smooth, method)
    stages = Stages(progress, {"triangulate": 10, "grid": 75, "cog": 15})
    stages.report("triangulate", 0.0, "triangulating soundings")
    max_distance = float(max_distance or max(default_max_distance(soundings), cell))
    model = SurfaceModel(soundings, method, max_distance, source)
    grid = bathymetry_grid(soundings, cell, max_distance, method)
    stages.report("triangulate", 1.0, "triangulated")
    stage = temporary_name(path)
    try:
        stats = _write_stage(stage, crs, model, grid, smooth, len(soundings), stages.stage("grid"))
        if stats[0] == 0:
            raise OptionError("max_distance", f"{max_distance:g} m: no cell of the {cell:g} m grid (`cell`) "
                              "lies that close to a sounding")
        stages.report("cog", 0.0, "writing COG")
        write_cog(stage, path, cog_profile("DEFLATE"), threads=threads)
        stages.report("cog", 1.0, "COG written")
    except LsgisError:
        raise
    except (OSError, rasterio.errors.RasterioError) as exc:
        raise write_error(path, exc) from None
    finally:
        for leftover in (stage, stage.with_name(stage.name + ".aux.xml")):
            with contextlib.suppress(FileNotFoundError):
                leftover.unlink()
    count, low, high, mean, std = stats
    return BathymetrySummary(grid, len(soundings), max_distance, method, float(smooth), count, low, high, mean, std)


def _write_stage(stage, crs, model, grid, smooth, n_soundings, progress) -> tuple:
    """The grid into an uncompressed striped GeoTIFF (any row block is whole strips), with the DEM's tags.

    Returns (valid cells, min, max, mean, stddev) of what was written.
    """
    profile = dict(driver="GTiff", width=grid.width, height=grid.height, count=1, dtype="float32", crs=crs,
                   transform=grid.transform, nodata=NODATA, tiled=False, compress="NONE", bigtiff="IF_SAFER")
    count, low, high, total, squares, ref = 0, math.inf, -math.inf, 0.0, 0.0, None
    with gdal_config(), rasterio.open(stage, "w", **profile) as dst:
        for r0, block in elevation_blocks(model, grid, smooth):
            dst.write(block, 1, window=((r0, r0 + len(block)), (0, grid.width)))
            values = block[np.isfinite(block)].astype(float)
            if values.size:
                ref = float(values[0]) if ref is None else ref  # sums about a value near the mean: no cancellation
                count += values.size
                low, high = min(low, float(values.min())), max(high, float(values.max()))
                total += float(np.sum(values - ref))
                squares += float(np.sum((values - ref) ** 2))
            progress((r0 + len(block)) / grid.height, "gridding")
        mean = ref + total / count if count else math.nan
        std = math.sqrt(max(squares / count - (total / count) ** 2, 0.0)) if count else math.nan
        dst.update_tags(**dem_tags("elevation"), **{SOUNDINGS_TAG: str(n_soundings),
                           "LSGIS_METHOD": model.method, "LSGIS_MAX_DISTANCE": f"{model.max_distance:.6g}",
                           "LSGIS_SMOOTH": f"{smooth:.6g}"})
        dst.set_band_description(1, "elevation")
        dst.set_band_unit(1, "m")
        if count:
            # GDAL's statistics keys: QGIS and ArcGIS stretch the first view with them instead of a scan.
            dst.update_tags(1, STATISTICS_MINIMUM=repr(low), STATISTICS_MAXIMUM=repr(high),
                            STATISTICS_MEAN=repr(mean), STATISTICS_STDDEV=repr(std),
                            STATISTICS_VALID_PERCENT=repr(100.0 * count / (grid.width * grid.height)))
    return count, low, high, mean, std
