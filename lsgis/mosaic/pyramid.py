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

from lsgis._env import gdal_config
from lsgis.core.grid import MosaicGrid
from lsgis.mosaic.cog import MASK_MODES
from lsgis.mosaic.stats import histogram_bins, statistics_tags, tile_histogram, zeros_to_one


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
    """A tile transform for :meth:`lsgis.mosaic.compositor.Compositor.tiles`: adds the tile's levels.

    Runs in the compositor's worker threads, so the reductions are parallel.
    """
    levels = tile_level_count(grid)
    return lambda window, data, mask, labels: (window, data, mask, labels, reduce_tile(data, mask > 0, levels))


def _mask_band(v):
    return v.astype(np.uint8) * np.uint8(255)


class PyramidWriter:
    """Writes one part of a mosaic (a range of tile rows) and its overview levels.

    Full resolution and the finer levels go to uncompressed sparse GeoTIFFs
    covering the part's rows (``<stem>.tif``, ``<stem>.L{k}.tif``); levels of
    1/256 of the pixels or less are kept in memory and saved with
    :meth:`close` as ``<stem>.small.npz``. :func:`assemble_pyramid` ties the
    parts of a mosaic into one VRT. Tiles must come strip by strip, from one
    thread.
    """

    def __init__(self, path, grid: MosaicGrid, bands: int, dtype, crs, rows=None, histogram=True):
        self.path = Path(path)
        self.grid = grid
        ntr = grid.tiles_shape[0]
        self.rows = (0, ntr) if rows is None else (int(rows[0]), int(rows[1]))
        t = grid.tile_size
        self.row0 = self.rows[0] * t  # first full-resolution row of the part
        self.row1 = min(self.rows[1] * t, grid.height)
        self.levels = overview_count(grid.width, grid.height, t)
        self.tile_levels = tile_level_count(grid)
        self.bands, self.dtype, self.crs = bands, np.dtype(dtype), crs
        small = [k for k in range(1, self.levels + 1) if 2 ** k >= MEMORY_FACTOR]
        self.file_levels = [k for k in range(0, self.tile_levels + 1) if k not in small]
        self.memory_levels = [k for k in small if k <= self.tile_levels]
        self._env = gdal_config(GDAL_TIFF_INTERNAL_MASK=True)
        self._datasets = {}
        self._memory = {}
        # Exact per-band histogram of the valid full-resolution pixels (lsgis.mosaic.stats), saved with the
        # small levels so a resumed run's parts keep theirs.
        self.histogram = np.zeros((bands, histogram_bins(self.dtype)), np.int64) if histogram else None
        # Finer levels are gathered for one strip (tile row) and written as runs
        # of adjacent tiles: rasterio's per-call cost dwarfs a 128-px copy.
        self._strip = None

    @property
    def files(self) -> list:
        return [self.level_path(k) for k in self.file_levels] + [self.small_path]

    @property
    def small_path(self) -> Path:
        return self.path.with_name(f"{self.path.stem}.small.npz")

    def level_path(self, k: int) -> Path:
        return self.path if k == 0 else self.path.with_name(f"{self.path.stem}.L{k}.tif")

    def level_rows(self, k: int) -> tuple:
        """First row and row count of this part in level ``k``."""
        f = 2 ** k
        return self.row0 // f, -(-self.row1 // f) - self.row0 // f

    def __enter__(self):
        self._env.__enter__()
        for k in self.file_levels:
            r0, h = self.level_rows(k)
            w = level_shape(self.grid, k)[1]
            s, f = self.grid.pixel_size, 2 ** k
            transform = rasterio.Affine(s * f, 0.0, self.grid.x0, 0.0, -s * f, self.grid.y0 - r0 * s * f)
            self._datasets[k] = rasterio.open(
                self.level_path(k), "w", driver="GTiff", width=w, height=h, count=self.bands,
                dtype=self.dtype, crs=self.crs, transform=transform, tiled=True,
                blockxsize=self.grid.tile_size, blockysize=self.grid.tile_size, sparse_ok=True,
                bigtiff="IF_SAFER", photometric="RGB" if self.bands == 3 else "MINISBLACK")
        for k in self.memory_levels:
            _, h = self.level_rows(k)
            w = level_shape(self.grid, k)[1]
            self._memory[k] = (np.zeros((self.bands, h, w), self.dtype), np.zeros((h, w), bool))
        return self

    def write(self, window: Window, data: np.ndarray, mask: np.ndarray, levels=None):
        """Write one full-resolution tile (tile-aligned, strips in order) and its reductions."""
        if levels is None:
            levels = reduce_tile(data, mask > 0, self.tile_levels)
        local = Window(window.col_off, window.row_off - self.row0, window.width, window.height)
        self._datasets[0].write(data, window=local)
        self._datasets[0].write_mask(mask, window=local)
        if self.histogram is not None:
            self.histogram += tile_histogram(data, mask > 0)
        if self._strip is not None and self._strip["row_off"] != window.row_off:
            self._flush_strip()
        if self._strip is None:
            self._strip = {"row_off": window.row_off, "cols": [], "levels": {}}
        self._strip["cols"].append(window.col_off // self.grid.tile_size)
        for k, (d, v) in enumerate(levels, start=1):
            f = 2 ** k
            c0, r0 = window.col_off // f, (window.row_off - self.row0) // f
            if k in self._memory:
                md, mv = self._memory[k]
                md[:, r0:r0 + d.shape[1], c0:c0 + d.shape[2]] = d
                mv[r0:r0 + d.shape[1], c0:c0 + d.shape[2]] = v
                continue
            if k not in self._strip["levels"]:
                w = level_shape(self.grid, k)[1]
                self._strip["levels"][k] = (np.zeros((self.bands, d.shape[1], w), self.dtype),
                                            np.zeros((d.shape[1], w), np.uint8))
            bd, bv = self._strip["levels"][k]
            bd[:, :, c0:c0 + d.shape[2]] = d
            bv[:, c0:c0 + d.shape[2]] = _mask_band(v)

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
            width = level_shape(self.grid, k)[1]
            for c_start, c_end in runs:
                x0, x1 = c_start * t // f, min(c_end * t // f, width)
                w = Window(x0, (strip["row_off"] - self.row0) // f, x1 - x0, bd.shape[1])
                self._datasets[k].write(bd[:, :, x0:x1], window=w)
                self._datasets[k].write_mask(bv[:, x0:x1], window=w)

    def close(self):
        """Flush, close every file and save the in-memory levels."""
        if self._strip is not None:
            self._flush_strip()
        for ds in self._datasets.values():
            ds.close()
        self._datasets = {}
        if self._memory is not None:
            arrays = {}
            for k, (d, v) in self._memory.items():
                arrays[f"data{k}"], arrays[f"valid{k}"] = d, v
            if self.histogram is not None:
                arrays["histogram"] = self.histogram
            np.savez(self.small_path, **arrays)
            self._memory = None

    def __exit__(self, exc_type, exc, tb):
        try:
            self.close()
        finally:
            self._env.__exit__(exc_type, exc, tb)
        return False

    def cleanup(self):
        for p in self.files:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()


def level_shape(grid: MosaicGrid, k: int) -> tuple:
    """(rows, cols) of overview level ``k`` (factor ``2**k``), as GDAL sizes them."""
    f = 2 ** k
    return (-(-grid.height // f), -(-grid.width // f))


def _gdal_type(dtype) -> str:
    return {"uint8": "Byte", "uint16": "UInt16"}[np.dtype(dtype).name]


def _vrt_root(grid, k, crs):
    rows, cols = level_shape(grid, k)
    s = grid.pixel_size * 2 ** k
    root = etree.Element("VRTDataset", rasterXSize=str(cols), rasterYSize=str(rows))
    etree.SubElement(root, "SRS").text = crs.to_wkt()
    etree.SubElement(root, "GeoTransform").text = ", ".join(repr(v) for v in (grid.x0, s, 0.0, grid.y0, 0.0, -s))
    return root


def _source(band_el, path, source_band, row_off, rows, cols, kind="SimpleSource"):
    src = etree.SubElement(band_el, kind)
    etree.SubElement(src, "SourceFilename", relativeToVRT="0").text = str(Path(path).resolve())
    etree.SubElement(src, "SourceBand").text = source_band
    etree.SubElement(src, "SrcRect", xOff="0", yOff="0", xSize=str(cols), ySize=str(rows))
    etree.SubElement(src, "DstRect", xOff="0", yOff=str(row_off), xSize=str(cols), ySize=str(rows))
    return src


def assemble_pyramid(parts: list, grid: MosaicGrid, bands: int, dtype, crs, folder, mask: str = "internal",
                     statistics: bool = True) -> Path:
    """One VRT of the whole mosaic from its parts, the overview levels listed as overviews.

    Parameters
    ----------
    parts : list of PyramidWriter
        Closed writers covering the mosaic's tile rows that hold data, in any order.
    folder : path-like
        Where the level VRTs, the small levels' GeoTIFFs and ``mosaic.vrt`` go.
    mask : str
        How the COG copied from the VRT marks unseen pixels, a key of
        :data:`lsgis.mosaic.cog.MASK_MODES`: ``"internal"`` (a mask band), ``"alpha"`` (an
        alpha band) or ``"nodata"`` (0, valid zeros written as 1).
    statistics : bool
        Give the top VRT's bands GDAL's ``STATISTICS_*`` metadata over the
        valid pixels (:mod:`lsgis.mosaic.stats`), which the COG driver copies into
        the COG; False only to measure what it costs.

    Returns
    -------
    Path of the top VRT.
    """
    if mask not in MASK_MODES:
        raise ValueError(f"mask: {mask!r} is not one of {', '.join(MASK_MODES)}")
    folder = Path(folder)
    parts = sorted(parts, key=lambda p: p.rows[0])
    first = parts[0]
    levels, tile_levels = first.levels, first.tile_levels
    dtype = np.dtype(dtype)
    colours = ["Red", "Green", "Blue"] if bands == 3 else ["Gray"]

    # Levels held in memory: stacked from the parts, then the coarse tail below one pixel per tile.
    small = {}
    for k in first.memory_levels:
        data = np.zeros((bands,) + level_shape(grid, k), dtype)
        valid = np.zeros(level_shape(grid, k), bool)
        for p in parts:
            with np.load(p.small_path) as z:
                r0, h = p.level_rows(k)
                data[:, r0:r0 + h] = z[f"data{k}"]
                valid[r0:r0 + h] = z[f"valid{k}"]
        small[k] = (data, valid)
    if levels > tile_levels:
        if tile_levels in small:
            base = small[tile_levels]
        else:
            shape = level_shape(grid, tile_levels)
            base = (np.zeros((bands,) + shape, dtype), np.zeros(shape, bool))
            for p in parts:
                with rasterio.open(p.level_path(tile_levels)) as src:
                    r0, h = p.level_rows(tile_levels)
                    base[0][:, r0:r0 + h] = src.read()
                    base[1][r0:r0 + h] = src.read_masks(1) > 0
        for k, (d, v) in enumerate(reduce_tile(base[0], base[1], levels - tile_levels), start=tile_levels + 1):
            small[k] = (d, v)

    overview_paths = []
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True):
        for k in range(1, levels + 1):
            if k in small:
                path = folder / f"level{k}.tif"
                d, v = small[k]
                s = grid.pixel_size * 2 ** k
                with rasterio.open(path, "w", driver="GTiff", width=d.shape[2], height=d.shape[1], count=bands,
                                   dtype=dtype, crs=crs, transform=rasterio.Affine(s, 0, grid.x0, 0, -s, grid.y0),
                                   tiled=True, blockxsize=grid.tile_size, blockysize=grid.tile_size) as dst:
                    dst.write(d)
                    dst.write_mask(_mask_band(v))
                overview_paths.append(path)
            else:
                overview_paths.append(_level_vrt(parts, grid, k, bands, dtype, crs, folder / f"level{k}.vrt"))
    metadata = None
    if statistics:
        histogram = sum(_part_histogram(p) for p in parts)
        if mask == "nodata":
            histogram = zeros_to_one(histogram)
        total = grid.width * grid.height
        if mask == "alpha":
            # The alpha band is all valid: opaque where seen, 0 elsewhere (else a client computes it, .aux.xml).
            alpha = np.zeros((1, histogram.shape[1]), np.int64)
            alpha[0, -1] = histogram[0].sum()
            alpha[0, 0] = total - alpha[0, -1]
        metadata = statistics_tags(histogram, total) + (statistics_tags(alpha, total) if mask == "alpha" else [])
    if mask == "internal":
        return _level_vrt(parts, grid, 0, bands, dtype, crs, folder / "mosaic.vrt", overview_paths, colours,
                          metadata)
    # The other marks wrap each level's VRT (or GeoTIFF) in one more VRT: no pixel is copied twice.
    base = _level_vrt(parts, grid, 0, bands, dtype, crs, folder / "level0.vrt", overview_paths, colours)
    wrapped = []
    for k in range(1, levels + 1):
        wrapped.append(_marked_vrt(overview_paths[k - 1], grid, k, bands, dtype, crs, folder / f"{mask}{k}.vrt",
                                   mask, colours=colours))
    return _marked_vrt(base, grid, 0, bands, dtype, crs, folder / "mosaic.vrt", mask, wrapped, colours, metadata)


def _part_histogram(part) -> np.ndarray:
    with np.load(part.small_path) as z:
        return z["histogram"]


def _overviews(band_el, overviews, source_band):
    for ov in overviews:
        o = etree.SubElement(band_el, "Overview")
        etree.SubElement(o, "SourceFilename", relativeToVRT="0").text = str(Path(ov).resolve())
        etree.SubElement(o, "SourceBand").text = source_band


def _metadata(band_el, tags):
    if tags:
        md = etree.SubElement(band_el, "Metadata")
        for key, value in tags.items():
            etree.SubElement(md, "MDI", key=key).text = value


def _nodata_source(band_el, path, source_band, rows, cols, dtype):
    """A source writing only the valid pixels (the rest stay the band's nodata 0), zeros as 1."""
    src = _source(band_el, path, source_band, 0, rows, cols, "ComplexSource")
    top = np.iinfo(dtype).max
    # Linear between the points: 0 -> 1, and every other value onto itself.
    etree.SubElement(src, "LUT").text = f"0:1,1:1,{top}:{top}"
    etree.SubElement(src, "UseMaskBand").text = "true"


def _alpha_source(band_el, path, rows, cols, dtype):
    """The mask (0/255) as an alpha band of ``dtype``: opaque is the type's maximum (65535 for 16 bits)."""
    src = _source(band_el, path, MASK_MODES["alpha"], 0, rows, cols, "ComplexSource")
    etree.SubElement(src, "ScaleRatio").text = str(np.iinfo(dtype).max // 255)


def _marked_vrt(src, grid, k, bands, dtype, crs, path, mask, overviews=(), colours=None, metadata=None) -> Path:
    """Level ``k`` of ``src`` (a dataset with a mask band) with its mask as an alpha band or as nodata."""
    root = _vrt_root(grid, k, crs)
    rows, cols = level_shape(grid, k)
    names = list(colours or [None] * bands) + (["Alpha"] if mask == "alpha" else [])
    for b, colour in enumerate(names):
        el = etree.SubElement(root, "VRTRasterBand", dataType=_gdal_type(dtype), band=str(b + 1))
        if colour:
            etree.SubElement(el, "ColorInterp").text = colour
        if mask == "nodata":
            etree.SubElement(el, "NoDataValue").text = str(MASK_MODES["nodata"])
            _nodata_source(el, src, str(b + 1), rows, cols, dtype)
        elif b < bands:
            _source(el, src, str(b + 1), 0, rows, cols)
        else:
            _alpha_source(el, src, rows, cols, dtype)
        _overviews(el, overviews, str(b + 1))
        if metadata is not None:
            _metadata(el, metadata[b])
    path.write_bytes(etree.tostring(root, pretty_print=True))
    return path


def _level_vrt(parts, grid, k, bands, dtype, crs, path, overviews=(), colours=None, metadata=None) -> Path:
    """A VRT of level ``k`` mosaicking the parts' files, with its mask (and overviews)."""
    root = _vrt_root(grid, k, crs)
    cols = level_shape(grid, k)[1]

    def band(parent, source_band, gdal_type, **attrs):
        el = etree.SubElement(parent, "VRTRasterBand", dataType=gdal_type, **attrs)
        for p in parts:
            r0, h = p.level_rows(k)
            _source(el, p.level_path(k), source_band, r0, h, cols)
        _overviews(el, overviews, source_band)
        return el

    for b in range(bands):
        el = band(root, str(b + 1), _gdal_type(dtype), band=str(b + 1))
        if colours:
            ci = etree.Element("ColorInterp")
            ci.text = colours[b]
            el.insert(0, ci)
        if metadata is not None:
            _metadata(el, metadata[b])
    band(etree.SubElement(root, "MaskBand"), "mask,1", "Byte")
    path.write_bytes(etree.tostring(root, pretty_print=True))
    return path
