"""The navigation-based mosaic: composite tile by tile, write a COG and a GeoPackage.

Memory does not grow with the mosaic's area: tiles are composited one tile
row (strip) at a time from the frames a spatial index says touch them, and
only the frames of the current strip stay decoded.
"""

from __future__ import annotations

import concurrent.futures
import os
import warnings
from pathlib import Path

import numpy as np
import rasterio
import rasterio.errors
from rasterio.windows import Window

from lsgis.core.coverage import reach_frames, tile_frames
from lsgis.core.grid import MosaicGrid, coarser_grid
from lsgis.core.survey import Survey
from lsgis.errors import BadFrameWarning, ImageError, OptionError
from lsgis.io.images import frame_bands, read_frame
from lsgis.io.output import OutputSet, refuse_inputs
from lsgis.mosaic.blend import BLEND_METHODS, EXTEND, MARGIN, PAD, TileAccumulator, blend_mean
from lsgis.mosaic.warp import BandWarp, CoarseBands, FrameWarper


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


def _terrain(survey):
    return None if survey.relief is None else survey.relief.terrain


class Compositor:
    """Composites a survey onto a grid, tile by tile (see :meth:`tiles`)."""

    def __init__(self, survey: Survey, grid: MosaicGrid, blend: str = "nadir",
                 skip_bad_frames: bool = False, workers: int | None = None, index: dict | None = None,
                 illumination=None, store=None):
        if blend not in BLEND_METHODS:
            raise OptionError("blend", f"{blend!r} is not one of {', '.join(BLEND_METHODS)}")
        self.survey, self.grid = survey, grid
        self.method = BLEND_METHODS[blend]
        self.split = getattr(self.method, "split", None)
        self.taus = None if self.split is None else self.split.taus(survey.camera, survey.centres)
        self.warper = FrameWarper(survey.camera, grid, _terrain(survey))
        self.workers = workers or os.cpu_count() or 1
        self.skip_bad_frames = skip_bad_frames
        self.index = tile_frames(survey, grid) if index is None else index
        self.illumination = illumination
        self.store = store  # frames decoded before (lsgis.mosaic.framestore.FrameStore), read instead of decoding
        self.cache = None
        self.reach = self.index
        if self.split is not None:
            self.warpers = {g: self.warper.for_grid(coarser_grid(grid, g)) for g in set(self.split.grids) | {1}}
            self.reach = reach_frames(survey, grid, self.index, max(self.split.grids) * (MARGIN + EXTEND + 3))

    def _coarse(self, i, lows):
        """Frame ``i``'s score and blurred frames on the coarse band grids (:class:`lsgis.mosaic.warp.CoarseBands`)."""
        fp = self.survey.footprints[i]
        bbox = self.grid.pixel_window(fp[:, 0].min(), fp[:, 1].min(), fp[:, 0].max(), fp[:, 1].max())
        return CoarseBands(self.warpers, lows, self.split.factors, self.split.grids, self.survey.projection(i),
                           bbox, PAD)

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
                    data, score = self.warper.warp(self.cache.images[i], self.survey.projection(i), sub)
                    self.method(acc, data, score, window, int(i))
                continue
            # multiband, first pass: every pixel's nadir frame and lowest score, on each band's grid;
            # frames that only reach a coarse grid's margin (beyond the tile) count there alone
            image, lows, coarse = self.cache.images[i]
            data = BandWarp(self.warpers, image, lows, self.split.factors, self.survey.projection(i),
                            (fc0[k], fr0[k], fc1[k], fr1[k]), coarse)
            score = self.warper.warp_score(self.survey.projection(i), sub) if inside else None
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
    warper = FrameWarper(survey.camera, grid, _terrain(survey))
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
        data, score = warper.warp(image, survey.projection(i), window)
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


