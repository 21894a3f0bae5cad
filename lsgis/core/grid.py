"""The mosaic's pixel grid and its tiles (spec "Mosaic grid")."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from affine import Affine

from lsgis.errors import OptionError

#: A grid larger than this is a pixel size typed wrong (1e12 px is ~100x LUSTRE'96).
MAX_GRID_PIXELS = 10**12


@dataclass(frozen=True)
class MosaicGrid:
    """A north-up grid of square pixels, origin snapped to multiples of ``pixel_size``.

    Mosaic pixel (col, row) has its centre at
    ``(x0 + (col + 0.5) * pixel_size, y0 - (row + 0.5) * pixel_size)``.
    """

    x0: float
    y0: float
    pixel_size: float
    width: int
    height: int
    tile_size: int = 512

    @property
    def transform(self) -> Affine:
        """The GDAL geotransform as an :class:`affine.Affine`."""
        return Affine(self.pixel_size, 0.0, self.x0, 0.0, -self.pixel_size, self.y0)

    @property
    def bounds(self) -> tuple:
        """(xmin, ymin, xmax, ymax) in map units."""
        return (self.x0, self.y0 - self.height * self.pixel_size,
                self.x0 + self.width * self.pixel_size, self.y0)

    @property
    def tiles_shape(self) -> tuple:
        """Number of tile rows and columns."""
        t = self.tile_size
        return (-(-self.height // t), -(-self.width // t))

    def tile_window(self, row: int, col: int) -> tuple:
        """(col_off, row_off, width, height) of tile (row, col), clipped to the grid."""
        t = self.tile_size
        c0, r0 = col * t, row * t
        return (c0, r0, min(t, self.width - c0), min(t, self.height - r0))

    def window_matrix(self, col_off: float, row_off: float) -> np.ndarray:
        """3x3 matrix taking integer pixel indices of a window (OpenCV style) to map x, y."""
        s = self.pixel_size
        return np.array([[s, 0.0, self.x0 + (col_off + 0.5) * s],
                         [0.0, -s, self.y0 - (row_off + 0.5) * s],
                         [0.0, 0.0, 1.0]])

    def pixel_window(self, xmin, ymin, xmax, ymax) -> tuple:
        """Pixel index ranges (c0, r0, c1, r1), end-exclusive, of pixels whose
        centres may fall inside the given map bounds, clipped to the grid.
        Works on arrays of bounds too.
        """
        s = self.pixel_size
        c0 = np.clip(np.floor((np.asarray(xmin) - self.x0) / s - 0.5), 0, self.width).astype(np.int64)
        c1 = np.clip(np.ceil((np.asarray(xmax) - self.x0) / s - 0.5), 0, self.width).astype(np.int64)
        r0 = np.clip(np.floor((self.y0 - np.asarray(ymax)) / s - 0.5), 0, self.height).astype(np.int64)
        r1 = np.clip(np.ceil((self.y0 - np.asarray(ymin)) / s - 0.5), 0, self.height).astype(np.int64)
        return c0, r0, c1, r1


def plan_grid(bounds, pixel_size: float, tile_size: int = 512) -> MosaicGrid:
    """The smallest snapped grid that covers ``bounds`` (like ``gdalwarp -tap``).

    Parameters
    ----------
    bounds : (xmin, ymin, xmax, ymax)
    pixel_size : float, metres

    Raises
    ------
    OptionError
        On a non-positive pixel size, or a grid too large to be meant.
    """
    if not (isinstance(pixel_size, (int, float)) and math.isfinite(pixel_size) and pixel_size > 0):
        raise OptionError("pixel_size", f"must be a positive number of metres, got {pixel_size!r}")
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    s = float(pixel_size)
    # Round before floor/ceil so that bounds already on the grid do not grow a pixel.
    x0 = math.floor(round(xmin / s, 6)) * s
    y0 = math.ceil(round(ymax / s, 6)) * s
    width = max(1, math.ceil(round((xmax - x0) / s, 6)))
    height = max(1, math.ceil(round((y0 - ymin) / s, 6)))
    if width * height > MAX_GRID_PIXELS:
        raise OptionError("pixel_size", f"{s:g} m gives a {width} x {height} pixel mosaic; "
                          "is the pixel size in metres?")
    return MosaicGrid(x0, y0, s, width, height, tile_size)


def window_transform(transform: Affine, col_off, row_off) -> Affine:
    """The transform of a window whose first pixel is ``(col_off, row_off)`` of a raster with ``transform``.

    rasterio's ``window_transform`` gives the same, through the ``*`` product of
    two Affines that affine deprecates (a warning per call).
    """
    return transform @ Affine.translation(col_off, row_off)


def coarser_grid(grid: MosaicGrid, factor: int) -> MosaicGrid:
    """The grid of ``factor`` x ``factor`` blocks of ``grid``'s pixels (same origin)."""
    if factor == 1:
        return grid
    return dataclasses.replace(grid, pixel_size=grid.pixel_size * factor, width=-(-grid.width // factor),
                               height=-(-grid.height // factor))
