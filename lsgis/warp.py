"""Warping frames onto the mosaic grid with OpenCV.

OpenCV puts pixel centres at integers, docs/geometry.md at half-integers: the
matrices here convert at both ends so that a mosaic pixel takes the value of
the frame at exactly ``H`` applied to the pixel's centre.
"""

from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .grid import MosaicGrid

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

    def __init__(self, camera: Camera, grid: MosaicGrid):
        self.camera = camera
        self.grid = grid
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

    def warp(self, image: np.ndarray, H: np.ndarray, window: tuple):
        """Warp an (undistorted) frame onto ``window`` = (col_off, row_off, width, height).

        Returns
        -------
        data : ndarray, the frame's pixels, bilinear
        score : float32 ndarray, distance from the principal point; ``inf``
            where the pixel centre falls outside the frame
        """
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
        col_off, row_off, width, height = window
        return cv2.warpPerspective(image, self.matrix(H, col_off, row_off), (width, height),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    def warp_score(self, H: np.ndarray, window: tuple) -> np.ndarray:
        """:meth:`warp`'s ``score`` alone."""
        col_off, row_off, width, height = window
        return cv2.warpPerspective(self.score, self.matrix(H, col_off, row_off), (width, height),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=float("inf"))

    def warp_reduced(self, band: np.ndarray, factor: int, H: np.ndarray, window: tuple) -> np.ndarray:
        """Warp a band kept at ``1 / factor`` of the frame's size onto ``window`` (bilinear, float32)."""
        col_off, row_off, width, height = window
        f = float(factor)
        # full-size OpenCV pixel index -> reduced one (pixel centres at (i + 0.5) / f - 0.5)
        S = np.array([[1.0 / f, 0.0, 0.5 / f - 0.5], [0.0, 1.0 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]])
        M = S @ self.matrix(H, col_off, row_off)
        return cv2.warpPerspective(band, M, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE)


class BandWarp:
    """One frame's multiband bands, warped on demand onto boxes of one window (see :mod:`lsgis.blend`)."""

    def __init__(self, warper: FrameWarper, image, lows, factors, H, window):
        self.warper, self.image_, self.lows, self.factors, self.H = warper, image, lows, factors, H
        self.col_off, self.row_off = window[0], window[1]

    def _sub(self, box):
        rows, cols = box
        return (self.col_off + cols.start, self.row_off + rows.start, cols.stop - cols.start, rows.stop - rows.start)

    def image(self, box):
        """The frame itself (bilinear, the frame's dtype) on ``box`` = (row slice, col slice) of the window."""
        return self.warper.warp_pixels(self.image_, self.H, self._sub(box))

    def low(self, k, box):
        """Blurred frame ``L_k`` (float32) on ``box``."""
        return self.warper.warp_reduced(self.lows[k], self.factors[k], self.H, self._sub(box))
