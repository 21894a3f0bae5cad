"""Overviews built while the mosaic is composited, and the COG assembled from them.

GDAL's COG driver, given a finished mosaic, reads it all back to average
its overviews into a temporary file, then reads both again to compress them:
that made it three quarters of a full-scale run. Here each composited tile
is reduced at once, in numpy, into every overview level it covers, with
exact mask-aware means (sums and counts, not means of means). Full
resolution and levels go to uncompressed sparse GeoTIFFs, a VRT declares the
levels as the overviews of the data and of its mask, and the COG driver with
``OVERVIEWS=FORCE_USE_EXISTING`` compresses each pixel once.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np
import rasterio
from lxml import etree
from rasterio.windows import Window

from .grid import MosaicGrid

#: GDAL block cache while writing: dirty blocks are flushed long before this,
#: and GDAL's default (5% of RAM) would make peak memory grow with the machine.
GDAL_CACHE_MB = 256


def overview_count(width: int, height: int, block: int = 512) -> int:
    """Levels (factors 2, 4, ...) until the smallest is no larger than one block."""
    n = 0
    while max(width, height) > block:
        width, height = -(-width // 2), -(-height // 2)
        n += 1
    return n


#: Levels this coarse (1/256 of the pixels and less) are kept in memory and
#: written once at the end, instead of as thousands of few-pixel windows.
MEMORY_FACTOR = 16


def reduce_tile(data: np.ndarray, valid: np.ndarray, levels: int) -> list:
    """Mask-aware means of a (bands, rows, cols) tile at factors 2, 4, ... 2**levels.

    Each level halves sums of valid values and counts of valid pixels with
    OpenCV's area resampling (exact for a factor of 2), so a level's mean is
    the mean of the full-resolution pixels it covers, not a mean of means.

    Returns
    -------
    list of (data_k, valid_k) for k = 1..levels, ``data_k`` in ``data``'s dtype.
    """
    bands = data.shape[0]
    pixels = np.moveaxis(data, 0, -1).astype(np.float32)
    total = pixels[..., 0] * valid if bands == 1 else pixels * valid[..., None]
    count = valid.astype(np.float32)
    out = []
    for _ in range(levels):
        h, w = count.shape
        if h % 2 or w % 2:
            # a tile smaller than the factor still owns one pixel of the level
            total = cv2.copyMakeBorder(total, 0, h % 2, 0, w % 2, cv2.BORDER_CONSTANT, value=0)
            count = cv2.copyMakeBorder(count, 0, h % 2, 0, w % 2, cv2.BORDER_CONSTANT, value=0)
            h, w = count.shape
        total = cv2.resize(total, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        count = cv2.resize(count, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        total = total.reshape(count.shape + ((bands,) if bands > 1 else ()))
        seen = count > 0
        mean = total / (np.where(seen, count, 1.0)[..., None] if bands > 1 else np.where(seen, count, 1.0))
        level = np.rint(mean).astype(data.dtype)
        out.append((level[None] if bands == 1 else np.moveaxis(level, -1, 0), seen))
    return out


def tile_level_count(grid: MosaicGrid) -> int:
    """Levels each tile is reduced to on its own: down to one pixel per tile at most.

    Coarser levels (mosaics over 512 tiles across) are made from the last of
    these when the pyramid is closed.
    """
    return min(overview_count(grid.width, grid.height, grid.tile_size), int(np.log2(grid.tile_size)))


def reduce_for_pyramid(grid: MosaicGrid):
    """A tile transform for :meth:`lsgis.mosaic.Compositor.tiles`: adds the tile's levels.

    Runs in the compositor's worker threads, so the reductions are parallel.
    """
    levels = tile_level_count(grid)
    return lambda window, data, mask: (window, data, mask, reduce_tile(data, mask > 0, levels))


class PyramidWriter:
    """Writes a mosaic and its overview levels tile by tile, then a VRT tying them.

    Use as a context manager; files go next to ``path`` (its stem plus
    ``.L{k}.tif``) and are removed by :meth:`cleanup`. :meth:`reduce` is
    pure and may run in worker threads; :meth:`write` must be called from
    one thread.
    """

    def __init__(self, path, grid: MosaicGrid, bands: int, dtype, crs):
        self.path = Path(path)
        self.grid = grid
        self.levels = overview_count(grid.width, grid.height, grid.tile_size)
        self.tile_levels = tile_level_count(grid)
        self.bands, self.dtype, self.crs = bands, np.dtype(dtype), crs
        self.files = [self.path] + [self.level_path(k) for k in range(1, self.levels + 1)]
        self.in_memory = {k for k in range(1, self.levels + 1) if 2 ** k >= MEMORY_FACTOR}
        self._env = rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True, GDAL_CACHEMAX=GDAL_CACHE_MB)
        self._datasets = {}
        self._memory = {}
        # Finer levels are gathered for one strip (tile row) and written as runs
        # of adjacent tiles: rasterio's per-call cost dwarfs a 128-px copy.
        self._strip = None

    def level_path(self, k: int) -> Path:
        return self.path.with_name(f"{self.path.stem}.L{k}.tif")

    def level_shape(self, k: int) -> tuple:
        f = 2 ** k
        return (-(-self.grid.height // f), -(-self.grid.width // f))

    def _open(self, k):
        h, w = self.level_shape(k)
        s, f = self.grid.pixel_size, 2 ** k
        transform = rasterio.Affine(s * f, 0.0, self.grid.x0, 0.0, -s * f, self.grid.y0)
        return rasterio.open(self.files[k], "w", driver="GTiff", width=w, height=h, count=self.bands,
                             dtype=self.dtype, crs=self.crs, transform=transform, tiled=True,
                             blockxsize=self.grid.tile_size, blockysize=self.grid.tile_size, sparse_ok=True,
                             bigtiff="IF_SAFER", photometric="RGB" if self.bands == 3 else "MINISBLACK")

    def __enter__(self):
        self._env.__enter__()
        for k in range(self.levels + 1):
            if k in self.in_memory:
                h, w = self.level_shape(k)
                self._memory[k] = (np.zeros((self.bands, h, w), self.dtype), np.zeros((h, w), bool))
            else:
                self._datasets[k] = self._open(k)
        return self

    def write(self, window: Window, data: np.ndarray, mask: np.ndarray, levels=None):
        """Write one full-resolution tile (tile-aligned, strips in order) and its reductions."""
        if levels is None:
            levels = reduce_tile(data, mask > 0, self.tile_levels)
        self._datasets[0].write(data, window=window)
        self._datasets[0].write_mask(mask, window=window)
        if self._strip is not None and self._strip["row_off"] != window.row_off:
            self._flush_strip()
        if self._strip is None:
            self._strip = {"row_off": window.row_off, "height": window.height, "cols": [], "levels": {}}
        t = self.grid.tile_size
        self._strip["cols"].append(window.col_off // t)
        for k, (d, v) in enumerate(levels, start=1):
            f = 2 ** k
            c0, r0 = window.col_off // f, window.row_off // f
            if k in self._memory:
                md, mv = self._memory[k]
                md[:, r0:r0 + d.shape[1], c0:c0 + d.shape[2]] = d
                mv[r0:r0 + d.shape[1], c0:c0 + d.shape[2]] = v
                continue
            if k not in self._strip["levels"]:
                w = self.level_shape(k)[1]
                self._strip["levels"][k] = (np.zeros((self.bands, d.shape[1], w), self.dtype),
                                            np.zeros((d.shape[1], w), np.uint8))
            bd, bv = self._strip["levels"][k]
            bd[:, :, c0:c0 + d.shape[2]] = d
            bv[:, c0:c0 + d.shape[2]] = v * np.uint8(255)

    def _flush_strip(self):
        strip, self._strip = self._strip, None
        cols = sorted(strip["cols"])
        runs, start = [], cols[0]
        for a, b in zip(cols, cols[1:] + [None]):
            if b != a + 1:
                runs.append((start, a + 1))
                start = b
        t = self.grid.tile_size
        for k, (bd, bv) in strip["levels"].items():
            f = 2 ** k
            width = self.level_shape(k)[1]
            for c_start, c_end in runs:
                x0, x1 = c_start * t // f, min(c_end * t // f, width)
                w = Window(x0, strip["row_off"] // f, x1 - x0, bd.shape[1])
                self._datasets[k].write(bd[:, :, x0:x1], window=w)
                self._datasets[k].write_mask(bv[:, x0:x1], window=w)

    def _level_array(self, k):
        if k in self._memory:
            return self._memory[k]
        self._datasets[k].close()
        with rasterio.open(self.files[k]) as src:
            return src.read(), src.read_masks(1) > 0

    def close(self):
        """Finish the coarse levels, write the in-memory ones and close every file."""
        if not self._datasets and not self._memory:
            return
        if self._strip is not None:
            self._flush_strip()
        if self.levels > self.tile_levels:
            data, valid = self._level_array(self.tile_levels)
            for k, (d, v) in enumerate(reduce_tile(data, valid, self.levels - self.tile_levels),
                                       start=self.tile_levels + 1):
                self._memory[k] = (d, v)
        for k, (d, v) in sorted(self._memory.items()):
            with self._open(k) as dst:
                dst.write(d)
                dst.write_mask(v.astype(np.uint8) * 255)
        for ds in self._datasets.values():
            ds.close()
        self._datasets, self._memory = {}, {}

    def __exit__(self, exc_type, exc, tb):
        try:
            self.close()
        finally:
            self._env.__exit__(exc_type, exc, tb)
        return False

    def write_vrt(self, path) -> Path:
        """A VRT of the mosaic whose bands and mask list the levels as overviews."""
        path = Path(path)
        g = self.grid
        root = etree.Element("VRTDataset", rasterXSize=str(g.width), rasterYSize=str(g.height))
        etree.SubElement(root, "SRS").text = self.crs.to_wkt()
        etree.SubElement(root, "GeoTransform").text = ", ".join(
            repr(v) for v in (g.x0, g.pixel_size, 0.0, g.y0, 0.0, -g.pixel_size))
        gdal_type = {"uint8": "Byte", "uint16": "UInt16"}[self.dtype.name]
        colours = ["Red", "Green", "Blue"] if self.bands == 3 else ["Gray"]

        def band(parent, source_band, dtype, **attrs):
            el = etree.SubElement(parent, "VRTRasterBand", dataType=dtype, **attrs)
            src = etree.SubElement(el, "SimpleSource")
            etree.SubElement(src, "SourceFilename", relativeToVRT="0").text = str(self.files[0].resolve())
            etree.SubElement(src, "SourceBand").text = source_band
            for f in self.files[1:]:
                ov = etree.SubElement(el, "Overview")
                etree.SubElement(ov, "SourceFilename", relativeToVRT="0").text = str(f.resolve())
                etree.SubElement(ov, "SourceBand").text = source_band
            return el

        for b in range(self.bands):
            el = band(root, str(b + 1), gdal_type, band=str(b + 1))
            el.insert(0, etree.Element("ColorInterp"))
            el[0].text = colours[b]
        mask = etree.SubElement(root, "MaskBand")
        band(mask, "mask,1", "Byte")
        path.write_bytes(etree.tostring(root, pretty_print=True))
        return path

    def cleanup(self):
        for p in self.files:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
