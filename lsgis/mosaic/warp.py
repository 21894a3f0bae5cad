"""Warping frames onto the mosaic grid with OpenCV.

OpenCV puts pixel centres at integers, docs/geometry.md at half-integers: the
matrices here convert at both ends so that a mosaic pixel takes the value of
the frame at exactly ``H`` applied to the pixel's centre.

Over relief a frame's matrix is its 3x4 projection ``P``
(:mod:`lsgis.core.relief`): each window pixel's ground point ``(x, y, z(x,
y))`` is projected through it into per-pixel maps for ``cv2.remap``, in place
of ``cv2.warpPerspective``; the flat path is untouched.
"""

from __future__ import annotations

import collections
import copy
import math
import threading

import cv2
import numpy as np

from lsgis.core.camera import Camera
from lsgis.core.grid import MosaicGrid
from lsgis.mosaic.blend import _extend, cover, upsample

#: Tiles of terrain heights a warper keeps (2 MiB each at 512 px): a tile's frames are warped one after
#: another by one worker, so a few per worker suffice.
Z_TILES = 16

#: Raster (half-integer centres) -> OpenCV (integer centres) pixel coordinates.
RASTER_TO_CV = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])


def nadir_score_image(camera: Camera) -> np.ndarray:
    """Per-pixel squared distance from the principal point, in focal lengths."""
    u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
    return (v[:, None] ** 2 + u[None, :] ** 2).astype(np.float32)


class FrameWarper:
    """Warps frames of one camera onto windows of one mosaic grid.

    Lens distortion, when the camera has it, is removed first with maps built
    once for the camera (docs/geometry.md: frames are undistorted before the plane
    projection); pixels that come from outside the sensor are invalid.
    """

    def __init__(self, camera: Camera, grid: MosaicGrid, terrain=None):
        self.camera = camera
        self.grid = grid
        self.terrain = terrain  # lsgis.core.relief.TerrainModel: 3x4 matrices are projected onto it
        self._z_tiles, self._z_lock = collections.OrderedDict(), threading.Lock()
        self._maps = None
        score = nadir_score_image(camera)
        if camera.distortion is not None:
            K = camera.K_opencv
            self._maps = cv2.initUndistortRectifyMap(K, np.array(camera.distortion), None, K,
                                                     camera.size, cv2.CV_32FC1)
            score = cv2.remap(score, *self._maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=float("inf"))
        self.score = score

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """The frame as an ideal pinhole camera would have taken it."""
        if self._maps is None:
            return image
        return cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def matrix(self, H: np.ndarray, col_off: int, row_off: int) -> np.ndarray:
        """OpenCV inverse map: window pixel index -> frame pixel index."""
        return RASTER_TO_CV @ H @ self.grid.window_matrix(col_off, row_off)

    def maps(self, P: np.ndarray, window: tuple, factor: int = 1) -> tuple:
        """``cv2.remap`` maps (float32 x, y) of ``window``'s pixels into the frame over the terrain.

        ``factor`` > 1: into the frame reduced ``factor`` times (as :meth:`warp_reduced`).
        Pixels whose ground point is behind the camera map outside the frame.
        """
        col_off, row_off, width, height = window
        g = self.grid
        s = g.pixel_size
        # About the grid pixel under the camera and the terrain's lowest point: in float32, map coordinates
        # of 1e5-1e7 m or elevations of -1e3 m would cost the digits that matter. Both are the frame's, not
        # the window's, so a pixel maps the same whatever window it is warped in (mosaic tile or frame GeoTIFF).
        centre = np.linalg.solve(P[:, :3], -P[:, 3])
        col_o = math.floor((centre[0] - g.x0) / s)
        row_o = math.floor((g.y0 - centre[1]) / s)
        x_o, y_o, z_o = g.x0 + (col_o + 0.5) * s, g.y0 - (row_o + 0.5) * s, self.terrain.h_min
        z = self._heights(window)
        b = P[:, 0] * x_o + P[:, 1] * y_o + P[:, 2] * z_o + P[:, 3]
        dz = (z - z_o).astype(np.float32)
        dx, dy = (np.arange(width) + (col_off - col_o)) * s, -(np.arange(height) + (row_off - row_o)) * s
        f = float(factor)
        # Raster (half-integer centres) -> OpenCV on the (reduced) frame: u / f - 0.5 = (U - 0.5 f W) / (f W).
        rows = [P[0] - 0.5 * f * P[2], P[1] - 0.5 * f * P[2], f * P[2]]
        consts = [b[0] - 0.5 * f * b[2], b[1] - 0.5 * f * b[2], f * b[2]]
        uvw = []
        for k in range(3):
            A = rows[k]
            plane = (A[0] * dx + consts[k]).astype(np.float32)[None, :] + (A[1] * dy).astype(np.float32)[:, None]
            uvw.append(plane + np.float32(A[2]) * dz)
        w = uvw[2]
        behind = w <= 0
        np.copyto(w, np.float32(1.0), where=behind)
        lim = (self.camera.width / f + 16.0, self.camera.height / f + 16.0)
        out = []
        for k in range(2):
            m = uvw[k]
            np.divide(m, w, out=m)
            np.clip(m, -16.0, lim[k], out=m)
            m[behind] = -16.0
            out.append(m)
        return tuple(out)

    def _heights(self, window) -> np.ndarray:
        """The terrain at ``window``'s pixel centres; windows inside one tile share the tile's, computed once."""
        col_off, row_off, width, height = window
        t = self.grid.tile_size
        key = (col_off // t, row_off // t)
        if (col_off + width - 1) // t != key[0] or (row_off + height - 1) // t != key[1]:
            return self.terrain.window_heights(self.grid, col_off, row_off, width, height)
        block = self._z_tiles.get(key)
        if block is None:
            block = self.terrain.window_heights(self.grid, key[0] * t, key[1] * t, t, t)
            with self._z_lock:
                self._z_tiles[key] = block
                while len(self._z_tiles) > Z_TILES:
                    self._z_tiles.popitem(last=False)
        c, r = col_off - key[0] * t, row_off - key[1] * t
        return block[r:r + height, c:c + width]

    def warp(self, image: np.ndarray, H: np.ndarray, window: tuple):
        """Warp an (undistorted) frame onto ``window`` = (col_off, row_off, width, height).

        Returns
        -------
        data : ndarray, the frame's pixels, bilinear
        score : float32 ndarray, distance from the principal point; ``inf``
            where the pixel centre falls outside the frame
        """
        if H.shape == (3, 4):
            mx, my = self.maps(H, window)
            return (cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                    self._remap_score(mx, my))
        col_off, row_off, width, height = window
        M = self.matrix(H, col_off, row_off)
        flags = cv2.WARP_INVERSE_MAP
        data = cv2.warpPerspective(image, M, (width, height), flags=cv2.INTER_LINEAR | flags,
                                   borderMode=cv2.BORDER_REPLICATE)
        # Nearest-neighbour on the score rounds to the source pixel whose
        # square holds the centre: exactly "u in [0, W), v in [0, H)".
        score = cv2.warpPerspective(self.score, M, (width, height), flags=cv2.INTER_NEAREST | flags,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        return data, score

    def warp_pixels(self, image: np.ndarray, H: np.ndarray, window: tuple) -> np.ndarray:
        """:meth:`warp`'s ``data`` alone."""
        if H.shape == (3, 4):
            return cv2.remap(image, *self.maps(H, window), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        col_off, row_off, width, height = window
        return cv2.warpPerspective(image, self.matrix(H, col_off, row_off), (width, height),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    def warp_score(self, H: np.ndarray, window: tuple) -> np.ndarray:
        """:meth:`warp`'s ``score`` alone."""
        if H.shape == (3, 4):
            return self._remap_score(*self.maps(H, window))
        col_off, row_off, width, height = window
        return cv2.warpPerspective(self.score, self.matrix(H, col_off, row_off), (width, height),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=float("inf"))

    def _remap_score(self, mx, my):
        return cv2.remap(self.score, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=float("inf"))

    def for_grid(self, grid: MosaicGrid) -> "FrameWarper":
        """A copy of this warper onto another grid (a coarser one for the multiband bands), sharing its maps."""
        other = copy.copy(self)
        other.grid = grid
        other._z_tiles, other._z_lock = collections.OrderedDict(), threading.Lock()
        return other

    def warp_reduced(self, band: np.ndarray, factor: int, H: np.ndarray, window: tuple) -> np.ndarray:
        """Warp a band kept at ``1 / factor`` of the frame's size onto ``window`` (bilinear, float32)."""
        if H.shape == (3, 4):
            return cv2.remap(band, *self.maps(H, window, factor), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        col_off, row_off, width, height = window
        f = float(factor)
        # full-size OpenCV pixel index -> reduced one (pixel centres at (i + 0.5) / f - 0.5)
        S = np.array([[1.0 / f, 0.0, 0.5 / f - 0.5], [0.0, 1.0 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]])
        M = S @ self.matrix(H, col_off, row_off)
        return cv2.warpPerspective(band, M, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE)


class CoarseBands:
    """A frame's nadir score and blurred frames on the multiband's coarse grids, warped once per
    decoded frame over its whole window (``bbox`` // grid, ``pad`` coarse pixels more each side).

    Tiles slice them: a frame meets several tiles (and their margins), and a warp per
    tile would redo the same pixels. The scores are extended ``EXTEND`` pixels beyond
    the frame (:func:`lsgis.mosaic.blend._extend`).
    """

    def __init__(self, warpers: dict, lows, factors, grids, H, bbox, pad: int):
        c0, r0, c1, r1 = (int(v) for v in bbox)
        self.scores, self.lows = {}, {}
        for g in sorted(set(grids) - {1}):
            row, col = r0 // g - pad, c0 // g - pad
            rows, cols = -(-r1 // g) + pad - row, -(-c1 // g) + pad - col
            self.scores[g] = (row, col, _extend(warpers[g].warp_score(H, (col, row, cols, rows))))
        for k, g in enumerate(grids):
            if g > 1:
                row, col, sc = self.scores[g]
                self.lows[(k, g)] = (row, col, warpers[g].warp_reduced(lows[k], factors[k], H,
                                                                        (col, row, sc.shape[1], sc.shape[0])))


def _inside(held, row, col, rows, cols):
    """``held`` (row0, col0, array) sliced to the window, or None when the window is not all inside."""
    if held is None:
        return None
    r, c, arr = held
    if row < r or col < c or row + rows > r + arr.shape[0] or col + cols > c + arr.shape[1]:
        return None
    return arr[row - r:row - r + rows, col - c:col - c + cols]


class BandWarp:
    """One frame's multiband bands, warped on demand onto windows of the mosaic grid or of coarser
    ones (see :mod:`lsgis.mosaic.blend`); windows are (row, col, rows, cols) of that grid's pixels.

    ``warpers`` maps a coarsening factor to the :class:`FrameWarper` of that
    grid (1: the mosaic's); ``bbox`` is the frame's (c0, r0, c1, r1) pixel
    window on the mosaic grid.
    """

    def __init__(self, warpers: dict, image, lows, factors, H, bbox, coarse: CoarseBands | None = None):
        self.warpers, self.image_, self.lows, self.factors, self.H = warpers, image, lows, factors, H
        self.bbox = tuple(int(v) for v in bbox)
        self.coarse = coarse
        self.wanted, self.cache = {}, {}

    def want(self, k, factor, row, col, rows, cols, fine=None):
        """Say that :meth:`low` (``fine`` None) or :meth:`upsampled` onto the grid coarsened by ``fine``
        will ask for ``L_k`` on this window: the first :meth:`low` of ``k`` warps the union at once.
        """
        if fine is not None and fine != factor:
            q = factor // fine
            (row, r1), (col, c1) = cover(row, rows, q), cover(col, cols, q)
            rows, cols = r1 - row, c1 - col
        got = self.wanted.get((k, factor))
        if got is not None:
            r0, c0 = min(got[0], row), min(got[1], col)
            rows, cols = max(got[0] + got[2], row + rows) - r0, max(got[1] + got[3], col + cols) - c0
            row, col = r0, c0
        self.wanted[(k, factor)] = (row, col, rows, cols)

    def image(self, row, col, rows, cols):
        """The frame itself (bilinear, the frame's dtype) on the mosaic grid."""
        return self.warpers[1].warp_pixels(self.image_, self.H, (col, row, cols, rows))

    def score(self, factor, row, col, rows, cols):
        """The nadir score on the grid coarsened by ``factor`` > 1, extended beyond the frame's edge
        (:func:`lsgis.mosaic.blend._extend`; ``inf`` further out).
        """
        got = None if self.coarse is None else _inside(self.coarse.scores.get(factor), row, col, rows, cols)
        if got is not None:
            return got

        return _extend(self.warpers[factor].warp_score(self.H, (col, row, cols, rows)))

    def low(self, k, factor, row, col, rows, cols):
        """Blurred frame ``L_k`` (float32) on the grid coarsened by ``factor``."""
        key = (k, factor)
        got = None if self.coarse is None else _inside(self.coarse.lows.get(key), row, col, rows, cols)
        if got is not None:
            return got
        if key not in self.cache and key in self.wanted:
            r, c, h, w = self.wanted[key]
            self.cache[key] = (r, c, self.warpers[factor].warp_reduced(self.lows[k], self.factors[k], self.H,
                                                                       (c, r, w, h)))
        r, c, arr = self.cache.get(key, (0, 0, None))
        if arr is None or row < r or col < c or row + rows > r + arr.shape[0] or col + cols > c + arr.shape[1]:
            return self.warpers[factor].warp_reduced(self.lows[k], self.factors[k], self.H, (col, row, cols, rows))
        return arr[row - r:row - r + rows, col - c:col - c + cols]

    def upsampled(self, k, level, factor, row, col, rows, cols):
        """``L_k`` on ``level``'s grid, upsampled onto the grid coarsened by ``factor``: the values
        the band sum gives ``L_k`` there (:func:`lsgis.mosaic.blend.upsample`).
        """
        q = level.factor // factor
        if q == 1:
            return self.low(k, factor, row, col, rows, cols)
        r0, r1 = cover(row, rows, q)
        c0, c1 = cover(col, cols, q)
        coarse = self.low(k, level.factor, r0, c0, r1 - r0, c1 - c0)
        return upsample(coarse, r0, c0, q, row, col, rows, cols)
