"""Where frames fall: the survey's grid, the frames of each tile, the coverage raster's grid, footprint fields."""

from __future__ import annotations

import math

import numpy as np
import shapely
from affine import Affine

from lsgis.core.geometry import ground_sampling_distance
from lsgis.core.grid import MAX_GRID_PIXELS, MosaicGrid, plan_grid
from lsgis.core.survey import Survey
from lsgis.errors import OptionError


def default_pixel_size(survey: Survey) -> float:
    """Median nadir ground sampling distance of the frames, metres, to 3 significant digits.

    Rounded so that the grid's origin and size are readable numbers.
    """
    gsd = float(np.median(ground_sampling_distance(survey.camera, survey.centres[:, 2])))
    return float(f"{gsd:.3g}")


def survey_grid(survey: Survey, pixel_size: float | None = None) -> MosaicGrid:
    """The mosaic grid covering every footprint (default pixel size: :func:`default_pixel_size`).

    Raises
    ------
    OptionError
        A grid too large to be meant (:data:`lsgis.core.grid.MAX_GRID_PIXELS`); the
        message names the frame that reaches furthest, often a typo.
    """
    fp = survey.footprints
    pixel_size = default_pixel_size(survey) if pixel_size is None else pixel_size
    try:
        return plan_grid((fp[..., 0].min(), fp[..., 1].min(), fp[..., 0].max(), fp[..., 1].max()), pixel_size)
    except OptionError as exc:
        if not (isinstance(pixel_size, (int, float)) and pixel_size > 0):
            raise
        raise OptionError(f"{exc}{farthest_frame(survey)}") from None


def farthest_frame(survey: Survey) -> str:
    """`` -- the frame reaching furthest: <file>, line N, ...``, or ``""`` when no frame stands out.

    Appended to errors about a survey's extent: one row with a typo in x, y or
    altitude is the usual reason for a mosaic or raster of absurd size. A
    frame stands out when it reaches ten times further from the survey's
    median position than the median frame does.
    """
    nav = survey.nav
    centre = np.median(survey.centres[:, :2], axis=0)
    reach = np.hypot(*(survey.footprints - centre).transpose(2, 0, 1)).max(axis=1)
    i = int(np.argmax(reach))
    if not reach[i] > 10 * np.median(reach):
        return ""
    offset = survey.centres[i, :2] - centre
    column = ("x" if abs(offset[0]) >= abs(offset[1]) else "y") if np.hypot(*offset) > reach[i] / 2 else "altitude"
    return (f" -- the frame reaching furthest: {nav.source}, line {int(nav.lines[i])}, field '{column}' "
            f"({nav.images[i]}), {reach[i]:.4g} m from the survey's median position; a typo?")


#: The coverage raster is counted in full-width strips of ``lsgis.products.gpkg.COVERAGE_WINDOW``
#: cells; wider than this a strip alone takes gigabytes (26 km at the default 0.1 m cell).
MAX_COVERAGE_WIDTH = 1 << 18


def check_coverage_cell(survey: Survey, coverage_cell) -> float:
    """Fail early on a coverage cell that is not a positive length, or makes a raster too large.

    Raises
    ------
    OptionError
    """
    if not (isinstance(coverage_cell, (int, float)) and not isinstance(coverage_cell, bool)
            and math.isfinite(coverage_cell) and coverage_cell > 0):
        raise OptionError("coverage_cell", f"must be a positive number of metres, got {coverage_cell!r}")
    _, width, height = coverage_grid(survey.footprints, coverage_cell)
    if width > MAX_COVERAGE_WIDTH or width * height > MAX_GRID_PIXELS:
        raise OptionError("coverage_cell", f"{coverage_cell:g} m gives a {width} x {height} cell coverage "
                          f"raster (at most {MAX_COVERAGE_WIDTH} cells wide){farthest_frame(survey)}")
    return float(coverage_cell)


def tile_frames(survey: Survey, grid: MosaicGrid):
    """Spatial index: the frames whose footprint meets each tile.

    Returns
    -------
    dict mapping (tile_row, tile_col) -> int ndarray of frame positions, ascending
    """
    fp = survey.footprints
    s, t = grid.pixel_size, grid.tile_size
    ntr, ntc = grid.tiles_shape
    c0 = np.clip(np.floor((fp[..., 0].min(1) - grid.x0) / s / t), 0, ntc - 1).astype(int)
    c1 = np.clip(np.floor((fp[..., 0].max(1) - grid.x0) / s / t), 0, ntc - 1).astype(int)
    r0 = np.clip(np.floor((grid.y0 - fp[..., 1].max(1)) / s / t), 0, ntr - 1).astype(int)
    r1 = np.clip(np.floor((grid.y0 - fp[..., 1].min(1)) / s / t), 0, ntr - 1).astype(int)
    nc, nr = c1 - c0 + 1, r1 - r0 + 1
    counts = nc * nr
    frame = np.repeat(np.arange(len(fp)), counts)
    k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    rows = r0[frame] + k // nc[frame]
    cols = c0[frame] + k % nc[frame]
    # Bounding boxes of rotated footprints overlap more tiles than the footprints do.
    polys = shapely.polygons(fp)
    xa = grid.x0 + cols * t * s
    ya = grid.y0 - rows * t * s
    boxes = shapely.box(xa, ya - t * s, xa + t * s, ya)
    hit = shapely.intersects(polys[frame], boxes)
    frame, rows, cols = frame[hit], rows[hit], cols[hit]
    order = np.lexsort((frame, cols, rows))
    frame, rows, cols = frame[order], rows[order], cols[order]
    keys = rows * ntc + cols
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    ends = np.r_[starts[1:], len(keys)]
    return {(int(rows[a]), int(cols[a])): frame[a:b] for a, b in zip(starts, ends)}


def reach_frames(survey: Survey, grid: MosaicGrid, index: dict, margin: int) -> dict:
    """For each tile of ``index``, the frames whose pixel window comes within ``margin`` pixels of it.

    A multiband tile blends its coarse bands a little beyond its edges, so that
    its neighbour computes the same coarse pixels from the same frames.
    """
    fp = survey.footprints
    c0, r0, c1, r1 = grid.pixel_window(fp[..., 0].min(1), fp[..., 1].min(1), fp[..., 0].max(1), fp[..., 1].max(1))
    n = -(-int(margin) // grid.tile_size)  # tiles a margin spans
    steps = range(-n, n + 1)
    out = {}
    for tr, tc in index:
        near = np.unique(np.concatenate([index.get((tr + dr, tc + dc), np.zeros(0, int))
                                         for dr in steps for dc in steps]))
        wc0, wr0, w, h = grid.tile_window(tr, tc)
        hit = ((c0[near] < wc0 + w + margin) & (c1[near] > wc0 - margin) & (r0[near] < wr0 + h + margin)
               & (r1[near] > wr0 - margin) & (c1[near] > c0[near]) & (r1[near] > r0[near]))
        out[(tr, tc)] = near[hit]
    return out


def footprint_attributes(survey: Survey) -> dict:
    """The GeoPackage ``footprints`` fields (angles in degrees)."""
    nav = survey.nav
    attrs = {"image": list(nav.images), "index": survey.index.astype(np.int64),
             "x": survey.centres[:, 0], "y": survey.centres[:, 1], "altitude": survey.centres[:, 2],
             "heading": np.degrees(nav.heading) % 360.0, "pitch": np.degrees(nav.pitch),
             "roll": np.degrees(nav.roll), "area_m2": survey.areas}
    if nav.time is not None:
        attrs["time"] = nav.time
    return attrs


def coverage_grid(footprints, cell):
    """North-up grid over the footprints' bounds, origin on multiples of ``cell``.

    Like ``gdalwarp -tap``: grids of different surveys at the same cell size
    line up.

    Returns
    -------
    transform : affine.Affine
    width, height : int
    """
    # A millionth of a cell absorbs float noise (500010 / 0.1 = 5000100.000000001)
    # that would otherwise add an empty row or column.
    tol = 1e-6
    ix0 = np.floor(footprints[..., 0].min() / cell + tol)
    ix1 = np.ceil(footprints[..., 0].max() / cell - tol)
    iy0 = np.floor(footprints[..., 1].min() / cell + tol)
    iy1 = np.ceil(footprints[..., 1].max() / cell - tol)
    width, height = max(int(ix1 - ix0), 1), max(int(iy1 - iy0), 1)
    return Affine(cell, 0.0, ix0 * cell, 0.0, -cell, iy1 * cell), width, height
