"""The navigation-based mosaic: composite tile by tile, write a COG and a GeoPackage.

Memory does not grow with the mosaic's area: tiles are composited one tile
row (strip) at a time from the frames a spatial index says touch them, and
only the frames of the current strip stay decoded.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
import rasterio.errors
import shapely
from rasterio.windows import Window

from ._env import blas_threads, gdal_threads, opencv_threads
from .framestore import FrameStore
from .blend import BLEND_METHODS, EXTEND, MARGIN, PAD, TileAccumulator, blend_mean
from .cog import check_mask, cog_profile, write_cog
from .errors import BadFrameWarning, ImageError, LsgisError, OptionError, OutputError
from .geometry import ground_sampling_distance
from .grid import MAX_GRID_PIXELS, MosaicGrid, plan_grid
from .images import frame_bands, read_frame
from .output import OutputSet, check_writable, refuse_inputs, write_error
from .progress import Stages
from .results import grid_dict, plain, skipped_dicts
from . import engine
from .pyramid import PyramidWriter, assemble_pyramid
from .seamlines import mosaic_seamlines
from .survey import Survey
from .warp import BandWarp, CoarseBands, FrameWarper


@dataclass
class MosaicResult:
    """What :func:`build_mosaic` made."""

    mosaic: Path
    gpkg: Path | None
    grid: MosaicGrid
    frames_used: int
    skipped: list = field(default_factory=list)
    frames_dir: Path | None = None
    pixel_size_default: bool = False
    coverage_tif: Path | None = None
    stac: Path | None = None
    mask: str = "internal"

    def to_dict(self) -> dict:
        """``lsgis cog --json``: the outputs, the grid (px, m, map units) and the frames (docs/json.md)."""
        return plain({"mosaic": self.mosaic, "gpkg": self.gpkg, "coverage_tif": self.coverage_tif,
                      "stac": self.stac, "mask": self.mask, "frames_dir": self.frames_dir,
                      **grid_dict(self.grid), "pixel_size_default": self.pixel_size_default,
                      "frames_used": self.frames_used, "skipped": skipped_dicts(self.skipped)})


@dataclass
class FootprintsResult:
    """What :func:`footprints_from_files` wrote: the GeoPackage of ``survey``."""

    gpkg: Path
    survey: Survey
    layers: tuple = ("footprints", "track", "coverage")
    coverage_tif: Path | None = None

    def to_dict(self) -> dict:
        """``lsgis footprints --json`` (docs/json.md)."""
        return plain({"gpkg": self.gpkg, "coverage_tif": self.coverage_tif, "layers": self.layers,
                      "frames": len(self.survey),
                      "skipped": skipped_dicts(self.survey.skipped)})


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
        A grid too large to be meant (:data:`lsgis.grid.MAX_GRID_PIXELS`); the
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


#: The coverage raster is counted in full-width strips of ``lsgis.gpkg.COVERAGE_WINDOW``
#: cells; wider than this a strip alone takes gigabytes (26 km at the default 0.1 m cell).
MAX_COVERAGE_WIDTH = 1 << 18


def check_coverage_cell(survey: Survey, coverage_cell) -> float:
    """Fail early on a coverage cell that is not a positive length, or makes a raster too large.

    Raises
    ------
    OptionError
    """
    from .gpkg import coverage_grid

    if not (isinstance(coverage_cell, (int, float)) and not isinstance(coverage_cell, bool)
            and math.isfinite(coverage_cell) and coverage_cell > 0):
        raise OptionError(f"--coverage-cell: must be a positive number of metres, got {coverage_cell!r}")
    _, width, height = coverage_grid(survey.footprints, coverage_cell)
    if width > MAX_COVERAGE_WIDTH or width * height > MAX_GRID_PIXELS:
        raise OptionError(f"--coverage-cell: {coverage_cell:g} m gives a {width} x {height} cell coverage "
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


def coarser_grid(grid: MosaicGrid, factor: int) -> MosaicGrid:
    """The grid of ``factor`` x ``factor`` blocks of ``grid``'s pixels (same origin)."""
    if factor == 1:
        return grid
    return dataclasses.replace(grid, pixel_size=grid.pixel_size * factor, width=-(-grid.width // factor),
                               height=-(-grid.height // factor))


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


class _FrameCache:
    """Decoded (and undistorted) frames of the current strip, and the next one's on the way."""

    def __init__(self, survey, warper, skip_bad_frames, pool, illumination=None, split=None, coarse=None,
                 store=None):
        self.survey, self.warper, self.skip, self.pool = survey, warper, skip_bad_frames, pool
        self.illumination, self.split, self.coarse, self.store = illumination, split, coarse, store
        self.images, self.bad, self.pending = {}, {}, {}
        self.kind = None  # (bands, dtype) of the first frame: every frame must match

    def _load(self, i):
        nav = self.survey.nav
        image = None if self.store is None else self.store.get(i)
        if image is None:
            image = read_frame(nav.paths[i], self.survey.camera, where=nav.location(i, "image"))
        if self.illumination is not None:
            # vignetting is a sensor-plane effect: corrected before undistortion
            image = self.illumination.apply(image, i)
        image = self.warper.undistort(image)
        if self.split is None:
            return image
        # multiband: the frame's frequency bands, split once per decoded frame, and on the coarse grids
        lows = self.split.split(image)
        return image, lows, self.coarse(i, lows)

    def prefetch(self, needed):
        """Queue the decoding of the frames in ``needed`` not cached or queued yet."""
        for i in needed:
            if i not in self.images and i not in self.bad and i not in self.pending:
                self.pending[i] = self.pool.submit(self._load, i)

    def collect(self, needed):
        """Wait for the frames in ``needed``; bad ones raise, or are listed with ``skip``."""
        self.prefetch(needed)
        for i in needed:
            future = self.pending.pop(i, None)
            if future is None:
                continue
            try:
                image = future.result()
                pixels = image[0] if isinstance(image, tuple) else image
                kind = (frame_bands(pixels), pixels.dtype)
                if self.kind is None:
                    self.kind = kind
                elif kind != self.kind:
                    nav = self.survey.nav
                    raise ImageError(nav.source, f"image {nav.paths[i]}: {kind[0]} band(s) of {kind[1]}, "
                                     f"the survey's first frame has {self.kind[0]} of {self.kind[1]}",
                                     line=int(nav.lines[i]), field="image")
                self.images[i] = image
            except ImageError as exc:
                if not self.skip:
                    raise
                warnings.warn(str(exc), BadFrameWarning, stacklevel=2)
                self.bad[i] = str(exc)

    def evict(self, keep):
        """Forget decoded frames for which ``keep(i)`` is false."""
        for i in [i for i in self.images if not keep(i)]:
            del self.images[i]


class Compositor:
    """Composites a survey onto a grid, tile by tile (see :meth:`tiles`)."""

    def __init__(self, survey: Survey, grid: MosaicGrid, blend: str = "nadir",
                 skip_bad_frames: bool = False, workers: int | None = None, index: dict | None = None,
                 illumination=None, store=None):
        if blend not in BLEND_METHODS:
            raise OptionError(f"--blend: {blend!r} is not one of {', '.join(BLEND_METHODS)}")
        self.survey, self.grid = survey, grid
        self.method = BLEND_METHODS[blend]
        self.split = getattr(self.method, "split", None)
        self.taus = None if self.split is None else self.split.taus(survey.camera, survey.centres)
        self.warper = FrameWarper(survey.camera, grid)
        self.workers = workers or os.cpu_count() or 1
        self.skip_bad_frames = skip_bad_frames
        self.index = tile_frames(survey, grid) if index is None else index
        self.illumination = illumination
        self.store = store  # frames decoded before (lsgis.framestore.FrameStore), read instead of decoding
        self.cache = None
        self.reach = self.index
        if self.split is not None:
            self.warpers = {g: self.warper.for_grid(coarser_grid(grid, g)) for g in set(self.split.grids) | {1}}
            self.reach = reach_frames(survey, grid, self.index, max(self.split.grids) * (MARGIN + EXTEND + 3))

    def _coarse(self, i, lows):
        """Frame ``i``'s score and blurred frames on the coarse band grids (:class:`lsgis.warp.CoarseBands`)."""
        fp = self.survey.footprints[i]
        bbox = self.grid.pixel_window(fp[:, 0].min(), fp[:, 1].min(), fp[:, 0].max(), fp[:, 1].max())
        return CoarseBands(self.warpers, lows, self.split.factors, self.split.grids, self.survey.H[i], bbox, PAD)

    @property
    def bad_frames(self) -> dict:
        """Positions (into the survey) of frames that failed to decode -> message."""
        return {} if self.cache is None else dict(self.cache.bad)

    @property
    def kind(self):
        """(bands, dtype) of the frames, known once the first frame is decoded."""
        return None if self.cache is None else self.cache.kind

    def _tile(self, key, transform=None):
        result = self._composite_tile(key)
        return result if result is None or transform is None else transform(*result)

    def _composite_tile(self, key):
        c0, r0, w, h = self.grid.tile_window(*key)
        frames = [i for i in self.reach[key] if i in self.cache.images]
        if not frames:
            return None
        bands, dtype = self.cache.kind
        acc = TileAccumulator((h, w), bands, dtype, mean=self.method is blend_mean, taus=self.taus,
                              grids=None if self.split is None else self.split.grids, origin=(r0, c0))
        fp = self.survey.footprints[frames]
        fc0, fr0, fc1, fr1 = self.grid.pixel_window(fp[..., 0].min(1), fp[..., 1].min(1),
                                                    fp[..., 0].max(1), fp[..., 1].max(1))
        ranked = []
        for k, i in enumerate(frames):
            a0, a1 = max(fc0[k], c0), min(fc1[k], c0 + w)
            b0, b1 = max(fr0[k], r0), min(fr1[k], r0 + h)
            inside = a1 > a0 and b1 > b0
            sub = (int(a0), int(b0), int(a1 - a0), int(b1 - b0))
            window = (slice(b0 - r0, b1 - r0), slice(a0 - c0, a1 - c0))
            if self.split is None:
                if inside:
                    data, score = self.warper.warp(self.cache.images[i], self.survey.H[i], sub)
                    self.method(acc, data, score, window, int(i))
                continue
            # multiband, first pass: every pixel's nadir frame and lowest score, on each band's grid;
            # frames that only reach a coarse grid's margin (beyond the tile) count there alone
            image, lows, coarse = self.cache.images[i]
            data = BandWarp(self.warpers, image, lows, self.split.factors, self.survey.H[i],
                            (fc0[k], fr0[k], fc1[k], fr1[k]), coarse)
            score = self.warper.warp_score(self.survey.H[i], sub) if inside else None
            self.method.rank(acc, score, window if inside else None, int(i), data)
            ranked.append((i, data, score, window))
        for i, data, score, window in ranked:
            self.method(acc, data, score, window, int(i))
        valid = acc.valid
        if not valid.any():
            return None
        data = acc.result()
        data = data[None] if data.ndim == 2 else np.moveaxis(data, -1, 0)
        return Window(c0, r0, w, h), data, valid.astype(np.uint8) * 255, acc.label

    def tiles(self, progress=None, transform=None, rows=None):
        """Yield ``(window, data, mask, labels)`` for every tile some frame sees, strip by strip.

        ``data`` is (bands, rows, cols) in the frames' dtype; ``mask`` uint8
        0/255; ``labels`` int32 (rows, cols), the survey position of the frame
        each pixel was taken from (-1 where none). Frames that fail to decode raise, or with ``skip_bad_frames``
        are left out and listed in :attr:`bad_frames`. ``transform(window,
        data, mask, labels)``, if given, runs in the worker threads and its result is
        yielded instead. ``rows``, a range of tile rows, limits the work to them.
        """
        ntr, _ = self.grid.tiles_shape
        by_row = {}
        for key in self.index:
            by_row.setdefault(key[0], []).append(key)
        last_row = {}
        for key, frames in self.reach.items():
            for i in frames:
                last_row[int(i)] = max(last_row.get(int(i), -1), key[0])
        rows = sorted(r for r in by_row if rows is None or r in rows)
        needed = {row: sorted({int(i) for key in by_row[row] for i in self.reach[key]}) for row in rows}
        # Decoding the next strip's frames is queued behind the current strip's
        # tiles, so the workers stay busy while this thread writes results.
        pool = concurrent.futures.ThreadPoolExecutor(self.workers)
        try:
            self.cache = _FrameCache(self.survey, self.warper, self.skip_bad_frames, pool, self.illumination,
                                     self.split, self._coarse, self.store)
            if rows:
                self.cache.prefetch(needed[rows[0]])
            if progress is not None:
                progress(0.0, f"compositing {len(self.index)} tiles in {len(rows)} tile rows")
            for n, row in enumerate(rows):
                self.cache.collect(needed[row])
                self.cache.evict(lambda i: last_row[i] >= row)
                if self.cache.kind is not None:
                    futures = [pool.submit(self._tile, key, transform) for key in sorted(by_row[row])]
                    if n + 1 < len(rows):
                        self.cache.prefetch(needed[rows[n + 1]])
                    for future in futures:
                        result = future.result()
                        if result is not None:
                            yield result
                elif n + 1 < len(rows):
                    self.cache.prefetch(needed[rows[n + 1]])
                if progress is not None:
                    progress((n + 1) / len(rows), f"compositing tile row {row + 1}/{ntr}")
        finally:
            # On an error or an early close, queued work is dropped, not run.
            pool.shutdown(wait=True, cancel_futures=True)
            if self.cache is not None:
                self.cache.images.clear()
                self.cache.pending.clear()


def write_frame_geotiffs(survey: Survey, grid: MosaicGrid, frames_dir, crs, positions=None,
                         progress=None) -> list:
    """Each frame as its own GeoTIFF on the mosaic grid, footprint-sized, with a mask.

    Parameters
    ----------
    positions : sequence of int, optional
        Frames (positions in ``survey``) to write; default all.

    Returns
    -------
    list of Path, the files written (named after the images' stems).
    """
    frames_dir = Path(frames_dir)
    frames_dir.mkdir(parents=True, exist_ok=True)
    warper = FrameWarper(survey.camera, grid)
    fp = survey.footprints
    c0, r0, c1, r1 = grid.pixel_window(fp[..., 0].min(1), fp[..., 1].min(1), fp[..., 0].max(1), fp[..., 1].max(1))
    positions = range(len(survey)) if positions is None else positions
    n = len(positions)
    written = []
    frames = {}  # file name -> the frames of that name: a GeoTIFF must not replace one
    for p in survey.nav.paths:
        frames.setdefault(p.name, []).append(str(p))
    for done, i in enumerate(positions, start=1):
        if c1[i] <= c0[i] or r1[i] <= r0[i]:
            continue
        nav = survey.nav
        image = warper.undistort(read_frame(nav.paths[i], survey.camera, where=nav.location(i, "image")))
        window = (int(c0[i]), int(r0[i]), int(c1[i] - c0[i]), int(r1[i] - r0[i]))
        data, score = warper.warp(image, survey.H[i], window)
        data = data[None] if data.ndim == 2 else np.moveaxis(data, -1, 0)
        s = grid.pixel_size
        transform = rasterio.Affine(s, 0.0, grid.x0 + window[0] * s, 0.0, -s, grid.y0 - window[1] * s)
        final = frames_dir / (Path(nav.images[i]).stem + ".tif")
        refuse_inputs(final, frames.get(final.name, []), "frame")
        with OutputSet() as out:
            tmp = out.add(final)
            profile = dict(driver="GTiff", width=window[2], height=window[3], count=data.shape[0],
                           dtype=data.dtype, crs=crs, transform=transform, compress="DEFLATE",
                           predictor=2)
            if window[2] >= 256 and window[3] >= 256:
                profile.update(tiled=True, blockxsize=256, blockysize=256)
            with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), rasterio.open(tmp, "w", **profile) as dst:
                dst.write(data)
                dst.write_mask(np.isfinite(score).astype(np.uint8) * 255)
        written.append(final)
        if progress is not None:
            progress(done / n, f"frame GeoTIFF {done}/{n}")
    return written


#: ``build_mosaic``'s (and ``lsgis cog``'s) default blend mode and illumination correction.
DEFAULT_BLEND = "multiband"
DEFAULT_CORRECTION = "lamp"


@blas_threads()  # lsgis's own threads do the parallel work (lsgis._env.BLAS_THREADS, OPENCV_THREADS)
@opencv_threads()
def build_mosaic(survey: Survey, crs, mosaic_path, gpkg_path=None, pixel_size=None, blend=DEFAULT_BLEND,
                 compress="DEFLATE", coverage_cell=0.1, frames_dir=None, skip_bad_frames=False,
                 workers=None, scheduler=None, resume=False, clahe=False, normalise_gain=False,
                 vignetting=False, correction=DEFAULT_CORRECTION, progress=None,
                 seamlines=True, mask="internal", statistics=True, coverage_tif=True,
                 stac=False, keep_frames=True) -> MosaicResult:
    """Build the navigation-based mosaic COG and the survey GeoPackage.

    Parameters
    ----------
    survey : Survey
        From :func:`lsgis.survey.prepare_survey`.
    crs : pyproj.CRS
        The projected CRS of the navigation's x, y.
    mosaic_path : path-like
        The COG to write.
    gpkg_path : path-like, optional
        Default: beside the mosaic, same stem, ``.gpkg``.
    pixel_size : float, optional
        Metres; default the median ground sampling distance of the frames.
    blend : str
        A key of :data:`lsgis.blend.BLEND_METHODS`; default ``"multiband"``
        (seam-free), ``"nadir"`` the earlier default.
    compress : str
        A key of :data:`lsgis.cog.COG_PROFILES`.
    coverage_cell : float
        Cell size of the GeoPackage's coverage raster, metres.
    frames_dir : path-like, optional
        Also write each frame as its own GeoTIFF on the mosaic grid.
    skip_bad_frames : bool
        Drop frames that fail to decode, with a warning each, instead of failing.
    workers : int, optional
        Local worker processes (default: all cores). The result is the same
        for any number.
    scheduler : str, optional
        Address of a dask.distributed scheduler to run the parts on instead.
    resume : bool
        Reuse the parts an interrupted run of the same job finished.
    clahe, normalise_gain, vignetting : bool
        The earlier illumination corrections (:mod:`lsgis.illumination`):
        CLAHE, one gain per frame so overlaps agree, and division by the
        survey's smoothed median frame. Any of them replaces ``correction``.
    correction : str
        ``"lamp"`` (default): each frame divided by the survey's lamp flat
        field at its altitude and by one gain per colour channel
        (:func:`lsgis.illumination.plan_correction`); ``"none"``: raw pixels.
    progress : callable, optional
        ``progress(fraction, message)``.
    seamlines : bool
        Write the GeoPackage's ``seamlines`` layer (:mod:`lsgis.seamlines`);
        False only to measure what it costs.
    mask : str
        How the COG marks pixels no frame saw (:data:`lsgis.cog.MASK_MODES`):
        ``"internal"`` (default) a TIFF internal mask, ``"alpha"`` an alpha
        band, ``"nodata"`` nodata 0 with valid zeros written as 1.
    statistics : bool
        Write GDAL's ``STATISTICS_*`` over the valid pixels into the COG's
        bands (:mod:`lsgis.stats`); False only to measure what it costs.
    coverage_tif : bool
        Also write the coverage counts as a COG beside the GeoPackage
        (:func:`lsgis.gpkg.coverage_tif_path`).
    stac : bool
        Also write a STAC Item beside the mosaic (:mod:`lsgis.stac`).
    keep_frames : bool
        Keep the frames the lamp correction decodes (raw, in a hidden folder
        beside the mosaic, removed at the end: :mod:`lsgis.framestore`) so the
        compositor does not decode them again; False only to measure what it saves.

    Returns
    -------
    MosaicResult

    Raises
    ------
    LsgisError
        Subclasses naming the file, line and field of bad input. Nothing is
        left at ``mosaic_path`` or ``gpkg_path`` unless the whole run succeeded.
    """
    from .gpkg import coverage_tif_path, write_coverage_tif, write_gpkg
    from .stac import stac_path, write_survey_item

    mosaic_path = Path(mosaic_path)
    gpkg_path = Path(gpkg_path) if gpkg_path is not None else mosaic_path.with_suffix(".gpkg")
    nav_source = survey.nav.source
    check_writable(mosaic_path, inputs=[nav_source])
    check_writable(gpkg_path, inputs=[nav_source, mosaic_path])
    if gpkg_path.resolve() == mosaic_path.resolve():
        raise OptionError(f"--gpkg: {gpkg_path} is the mosaic's own path")
    frames = [str(p) for p in survey.nav.paths]
    coverage_path, item_path = coverage_tif_path(gpkg_path), stac_path(mosaic_path)
    extras = [p for p, wanted in ((coverage_path, coverage_tif), (item_path, stac)) if wanted]
    for path in [mosaic_path, gpkg_path, *extras]:
        refuse_inputs(path, frames, "frame")
    for path in extras:
        check_writable(path, inputs=[nav_source, mosaic_path, gpkg_path])
    if frames_dir is not None:
        check_writable(Path(frames_dir) / "frame.tif")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise OptionError(f"--workers: 1 (one thread) or more (processes), got {workers!r}")
    profile = cog_profile(compress)
    check_mask(mask, compress)
    is_default = pixel_size is None
    grid = survey_grid(survey, pixel_size)
    check_coverage_cell(survey, coverage_cell)
    if blend not in BLEND_METHODS:
        raise OptionError(f"--blend: {blend!r} is not one of {', '.join(BLEND_METHODS)}")
    from .illumination import CORRECTIONS, plan_correction

    if correction not in CORRECTIONS:
        raise OptionError(f"correction: {correction!r} is not one of {', '.join(CORRECTIONS)}")
    corrections = clahe or normalise_gain or vignetting or correction != "none"
    stages = Stages(progress, {"illumination": 10 if corrections else 0, "composite": 70, "cog": 20, "gpkg": 8,
                               "frames": 2 if frames_dir else 0})
    # The lamp correction decodes every frame: kept, the compositor need not decode them again.
    lamp = correction == "lamp" and not (clahe or normalise_gain or vignetting)
    with contextlib.ExitStack() as cleanup:
        store = None
        if keep_frames and lamp:
            try:
                store = FrameStore.beside(mosaic_path)
            except OSError:
                pass  # the store only saves time: without it, the compositor decodes the frames again
            else:
                cleanup.callback(store.remove)
        illumination = plan_correction(survey, correction, clahe=clahe, normalise_gain=normalise_gain,
                                       vignetting=vignetting, workers=workers, skip_bad_frames=skip_bad_frames,
                                       progress=stages.stage("illumination"), store=store)
        index = tile_frames(survey, grid)
        parts = engine.plan_parts(index, grid)
        folder = engine.work_folder(mosaic_path)
        job = engine.Job(survey, grid, crs, blend, skip_bad_frames, str(folder), index=index,
                         illumination=illumination, seamlines=seamlines, statistics=statistics, store=store)
        nav_bytes = Path(nav_source).read_bytes() if nav_source and Path(nav_source).is_file() else b""
        try:
            done = engine.prepare_folder(folder, engine.job_fingerprint(job, nav_bytes), resume)
        except OSError as exc:
            engine.remove_folder(folder)
            raise write_error(folder, exc) from None

        keep_folder = False
        try:
            with OutputSet() as out:
                tmp_mosaic = out.add(mosaic_path)
                tmp_gpkg = out.add(gpkg_path)
                # An earlier run's coverage COG beside this GeoPackage would describe another survey.
                tmp_coverage = out.add(coverage_path) if coverage_tif else out.obsolete(coverage_path)
                tmp_item = out.add(item_path) if stac else None
                try:
                    summaries = engine.run_parts(job, parts, done, workers, scheduler, stages.stage("composite"))
                except KeyboardInterrupt:
                    keep_folder = True  # finished parts stay for --resume
                    raise
                except LsgisError:
                    raise
                except (OSError, rasterio.errors.RasterioError) as exc:  # the parts' files (frames raise ImageError)
                    raise write_error(folder, exc) from None
                if store is not None:
                    store.remove()  # its disk back as soon as the frames are composited
                bad = {int(k): v for s in summaries for k, v in s["bad"].items()}
                for k in sorted(bad):
                    warnings.warn(bad[k], BadFrameWarning, stacklevel=2)
                kind = engine.check_kinds(summaries, survey)
                if kind is None:
                    raise ImageError(survey.nav.source, "no frame could be read: nothing to mosaic" if bad else
                                     "no frame left a pixel on the mosaic: is the camera's distortion right?")
                bands, dtype = kind
                writers = [PyramidWriter(engine.part_stem(folder, s["rows"]), grid, bands, dtype, crs, s["rows"])
                           for s in summaries if s["written"]]
                stages.report("cog", 0.0, "writing COG")
                try:
                    pyramid = assemble_pyramid(writers, grid, bands, dtype, crs, folder, mask, statistics)
                except (OSError, rasterio.errors.RasterioError) as exc:
                    raise write_error(folder, exc) from None
                write_cog(pyramid, tmp_mosaic, profile, threads=gdal_threads(workers))
                stages.report("cog", 1.0, "COG written")
                used = survey if not bad else survey.drop(sorted(bad), [bad[k] for k in sorted(bad)])
                seams = mosaic_seamlines(survey, grid, blend, folder, summaries) if seamlines else None
                try:
                    histogram = write_gpkg(tmp_gpkg, crs, used.footprints, footprint_attributes(used),
                                           used.centres[:, :2], coverage_cell=coverage_cell,
                                           progress=stages.stage("gpkg"), seamlines=seams)
                    if coverage_tif:
                        write_coverage_tif(tmp_gpkg, tmp_coverage, histogram, threads=gdal_threads(workers))
                except OutputError as exc:
                    raise write_error(gpkg_path, exc) from None  # says when the disk is full
                if stac:
                    write_survey_item(tmp_item, item_path, used, crs, grid, mosaic_path, gpkg_path,
                                      coverage_path if coverage_tif else None)
        finally:
            if not keep_folder:
                engine.remove_folder(folder)
        if frames_dir is not None:
            write_frame_geotiffs(used, grid, frames_dir, crs, progress=stages.stage("frames"))
        if progress is not None:
            progress(1.0, "done")
        return MosaicResult(mosaic_path, gpkg_path, grid, len(used), used.skipped,
                            Path(frames_dir) if frames_dir else None, is_default,
                            coverage_path if coverage_tif else None, item_path if stac else None, mask)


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


def mosaic_from_files(navigation, mosaic_path, crs, camera_path=None, fov=None, resolution_at_1m=None,
                      degrees=False, skip_bad_frames=False, max_overlap=None, **kwargs) -> MosaicResult:
    """:func:`build_mosaic` from file names and option values, as the CLI gives them.

    Reads the navigation, resolves the camera (file or shortcut) and the CRS,
    and checks the outputs can be written, all before any frame is decoded.
    ``max_overlap`` keeps only the frames :func:`lsgis.select.select_frames` keeps.
    """
    from .select import subset_survey

    check_writable(mosaic_path, inputs=[navigation, camera_path])
    crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                    skip_bad_frames)
    survey = subset_survey(survey, max_overlap)
    return build_mosaic(survey, crs, mosaic_path, skip_bad_frames=skip_bad_frames, **kwargs)


def survey_from_files(navigation, crs, camera_path=None, fov=None, resolution_at_1m=None, degrees=False,
                      skip_bad_frames=False):
    """``(crs, survey)`` from a navigation file, a camera (file or shortcut) and a CRS string."""
    from .crs import resolve_crs
    from .navigation import read_navigation
    from .survey import prepare_survey, survey_camera

    crs = resolve_crs(crs)
    nav = read_navigation(navigation, degrees=degrees)
    camera = survey_camera(nav, camera_path, fov, resolution_at_1m)
    survey = prepare_survey(nav, camera, skip_bad_frames=skip_bad_frames)
    return crs, survey


def footprints_from_files(navigation, gpkg_path, crs, camera_path=None, fov=None, resolution_at_1m=None,
                          degrees=False, skip_bad_frames=False, coverage_cell=0.1,
                          progress=None, coverage_tif=True) -> FootprintsResult:
    """The survey GeoPackage (footprints, track, coverage) without a mosaic.

    Decodes no frame (except the first, for a --fov/--resolution camera), so
    it previews a 20k-frame survey in seconds. Returns the GeoPackage's path
    and the survey it holds. ``coverage_tif``: also the coverage counts as a
    COG beside it (:func:`lsgis.gpkg.write_coverage_tif`).
    """
    from .gpkg import coverage_tif_path, write_coverage_tif, write_gpkg

    gpkg_path = check_writable(gpkg_path, inputs=[navigation, camera_path])
    crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                    skip_bad_frames)
    coverage_path = coverage_tif_path(gpkg_path)
    refuse_inputs(gpkg_path, [str(p) for p in survey.nav.paths], "frame")
    if coverage_tif:
        refuse_inputs(coverage_path, [str(p) for p in survey.nav.paths], "frame")
        check_writable(coverage_path, inputs=[navigation, camera_path])
    check_coverage_cell(survey, coverage_cell)
    with OutputSet() as out:
        tmp_gpkg = out.add(gpkg_path)
        tmp_coverage = out.add(coverage_path) if coverage_tif else out.obsolete(coverage_path)
        try:
            histogram = write_gpkg(tmp_gpkg, crs, survey.footprints, footprint_attributes(survey),
                                   survey.centres[:, :2], coverage_cell=coverage_cell, progress=progress)
            if coverage_tif:
                write_coverage_tif(tmp_gpkg, tmp_coverage, histogram)
        except OutputError as exc:
            raise write_error(gpkg_path, exc) from None  # says when the disk is full
    return FootprintsResult(Path(gpkg_path), survey, coverage_tif=coverage_path if coverage_tif else None)
