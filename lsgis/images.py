"""Reading frames: PNG, JPEG and TIFF; greyscale or RGB; 8- or 16-bit."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .camera import Camera
from .errors import ImageError

SUPPORTED_DTYPES = (np.uint8, np.uint16)


def read_frame(path, camera: Camera | None = None, where: dict | None = None) -> np.ndarray:
    """Decode one frame as (rows, cols) or (rows, cols, 3) RGB, uint8 or uint16.

    Parameters
    ----------
    path : path-like
    camera : Camera, optional
        When given, the frame must be ``camera.width x camera.height``.
    where : dict, optional
        ``path``/``line``/``field`` naming the navigation row that refers to
        the frame, used in error messages.

    Raises
    ------
    ImageError
        The file is missing, not a decodable image, of an unsupported pixel
        type, or not the camera's size.
    """
    where = where or {"path": str(path), "line": None, "field": None}

    def fail(message):
        return ImageError(where.get("path"), message, line=where.get("line"), field=where.get("field") or "image")

    path = Path(path)
    if not path.is_file():
        raise fail(f"image {path}: {'not found' if not path.exists() else 'not a file'}")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise fail(f"image {path}: cannot decode (not a PNG, JPEG or TIFF image, or truncated)")
    if image.dtype not in SUPPORTED_DTYPES:
        raise fail(f"image {path}: pixel type {image.dtype} not supported (8- or 16-bit)")
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels in (3, 4):
            # Colour frames come out of OpenCV as BGR(A); GIS bands are RGB.
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if channels == 4 else cv2.COLOR_BGR2RGB)
        else:
            raise fail(f"image {path}: {channels} channels not supported (1, 3 or 4)")
    if camera is not None and (image.shape[1], image.shape[0]) != camera.size:
        raise fail(f"image {path}: {image.shape[1]}x{image.shape[0]} pixels, "
                   f"the camera is {camera.width}x{camera.height}")
    return image


def frame_bands(image: np.ndarray) -> int:
    """Number of bands of a decoded frame (1 or 3)."""
    return 1 if image.ndim == 2 else image.shape[2]
