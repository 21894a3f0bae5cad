"""Reading frames: PNG, JPEG and TIFF; greyscale or RGB; 8- or 16-bit.

A frame's size is read from its header before it is decoded, so a file whose
header claims 100000 x 100000 pixels is refused before anything is allocated,
and a frame of the wrong size costs no decoding.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from lsgis._env import opencv_quiet
from lsgis.core.camera import MAX_FRAME_PIXELS, Camera
from lsgis.errors import ImageError

SUPPORTED_DTYPES = (np.uint8, np.uint16)
#: A frame file larger than this is refused unread (an uncompressed 16-bit RGB frame of
#: :data:`~lsgis.core.camera.MAX_FRAME_PIXELS` is 1.5 GiB).
MAX_FRAME_BYTES = 1 << 31


def _png_size(data: bytes):
    # The IHDR chunk comes first: length, b"IHDR", width, height (big-endian).
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", data[16:24])


def _jpeg_frame_header(data: bytes):
    # Walk the marker segments to the first start-of-frame (SOF0-15 but DHT, JPG, DAC): its offset.
    k = 2
    while k + 9 <= len(data):
        if data[k] != 0xFF:
            return None
        marker = data[k + 1]
        if marker == 0xFF:  # fill byte
            k += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # standalone markers
            k += 2
            continue
        if marker == 0xD9:  # end of image before any frame header
            return None
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return k
        if marker == 0xDA:  # start of scan before any frame header
            return None
        k += 2 + struct.unpack(">H", data[k + 2:k + 4])[0]
    return None


def _jpeg_size(data: bytes):
    k = _jpeg_frame_header(data)
    if k is None:
        return None
    height, width = struct.unpack(">HH", data[k + 5:k + 9])
    return width, height


def jpeg_chroma_subsampled(path) -> bool:
    """Whether ``path`` is a colour JPEG whose chroma is stored at a lower resolution than its luma.

    Read from the frame header's sampling factors (4:2:0 and 4:2:2 are; 4:4:4,
    greyscale and non-JPEG files are not). Unreadable files count as not.

    Examples
    --------
    >>> import struct, tempfile, os
    >>> sof = b"\\xff\\xc0" + struct.pack(">HBHHB", 17, 8, 16, 16, 3) + bytes([1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = open(os.path.join(d, "f.jpg"), "wb").write(b"\\xff\\xd8" + sof)
    ...     jpeg_chroma_subsampled(os.path.join(d, "f.jpg"))
    True
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read(1 << 16)
    except OSError:
        return False
    k = _jpeg_frame_header(data) if data.startswith(b"\xff\xd8") else None
    if k is None or k + 10 > len(data) or data[k + 9] < 3 or k + 10 + 3 * data[k + 9] > len(data):
        return False
    factors = [data[k + 11 + 3 * c] for c in range(data[k + 9])]
    # Each component's (horizontal << 4 | vertical) sampling factor; chroma below luma's is subsampled.
    return any((f >> 4) < (factors[0] >> 4) or (f & 15) < (factors[0] & 15) for f in factors[1:])


def _tiff_size(data: bytes):
    # The first image file directory's ImageWidth (256) and ImageLength (257) tags.
    order = "<" if data[:2] == b"II" else ">"
    try:
        version = struct.unpack(order + "H", data[2:4])[0]
        if version == 42:
            (offset,) = struct.unpack(order + "I", data[4:8])
            (count,) = struct.unpack(order + "H", data[offset:offset + 2])
            entries, size, head = offset + 2, 12, "HHI"
        elif version == 43:  # BigTIFF
            (offset,) = struct.unpack(order + "Q", data[8:16])
            (count,) = struct.unpack(order + "Q", data[offset:offset + 8])
            entries, size, head = offset + 8, 20, "HHQ"
        else:
            return None
        found, head = {}, order + head
        for n in range(min(count, 4096)):
            at = entries + n * size
            tag, kind, _ = struct.unpack(head, data[at:at + struct.calcsize(head)])
            if tag in (256, 257):
                value = data[at + struct.calcsize(head):at + size]
                fmt = {3: "H", 4: "I", 16: "Q"}.get(kind)
                if fmt is None:
                    return None
                found[tag] = struct.unpack(order + fmt, value[:struct.calcsize(fmt)])[0]
    except struct.error:  # the directory runs past the end of the file
        return None
    return (found[256], found[257]) if len(found) == 2 else None


#: Signature -> (format name, header reader).
_FORMATS = ((b"\x89PNG\r\n\x1a\n", "PNG", _png_size), (b"\xff\xd8\xff", "JPEG", _jpeg_size),
            (b"II*\x00", "TIFF", _tiff_size), (b"MM\x00*", "TIFF", _tiff_size),
            (b"II+\x00", "TIFF", _tiff_size), (b"MM\x00+", "TIFF", _tiff_size))


def frame_header(data: bytes) -> tuple:
    """``(format, width, height)`` from the first bytes of a frame file, or ``(format, None, None)``.

    ``format`` is ``"PNG"``, ``"JPEG"``, ``"TIFF"`` or None (not one of them);
    the size is None when the header is truncated or unreadable.

    Examples
    --------
    >>> import struct
    >>> frame_header(b"\\x89PNG\\r\\n\\x1a\\n" + b"\\0\\0\\0\\rIHDR" + struct.pack(">II", 100000, 100000))
    ('PNG', 100000, 100000)
    """
    for signature, name, reader in _FORMATS:
        if data.startswith(signature):
            size = reader(data)
            return (name, *size) if size else (name, None, None)
    return (None, None, None)


def _jpeg_complete(data: bytes) -> bool:
    # A complete JPEG has its end-of-image marker after its last scan; data after it (a
    # maker's trailer, a second picture) is fine. libjpeg would pad a truncated scan with grey.
    sos = data.rfind(b"\xff\xda")
    return sos >= 0 and data.find(b"\xff\xd9", sos) >= 0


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
        The file is missing or unreadable, not a PNG, JPEG or TIFF image, of
        an unsupported pixel type, truncated, or not the camera's size; or
        its header claims more than :data:`~lsgis.core.camera.MAX_FRAME_PIXELS`
        pixels (refused before decoding).
    """
    where = where or {"path": str(path), "line": None, "field": None}

    def fail(message):
        return ImageError(where.get("path"), message, line=where.get("line"), field=where.get("field") or "image")

    path = Path(path)
    if not path.is_file():
        raise fail(f"image {path}: {'not found' if not path.exists() else 'not a file'}")
    try:
        size = path.stat().st_size
        if size > MAX_FRAME_BYTES:
            raise fail(f"image {path}: {size} bytes, more than the {MAX_FRAME_BYTES} a frame file may have")
        data = path.read_bytes()
    except OSError as exc:
        raise fail(f"image {path}: cannot read: {exc.strerror or exc}") from None
    kind, width, height = frame_header(data)
    if kind is None:
        raise fail(f"image {path}: cannot decode (not a PNG, JPEG or TIFF image)")
    if width is None:
        raise fail(f"image {path}: cannot decode (truncated or damaged {kind} header)")
    if camera is not None and (width, height) != camera.size:
        raise fail(f"image {path}: {width}x{height} pixels, the camera is {camera.width}x{camera.height}")
    if width * height > MAX_FRAME_PIXELS:
        raise fail(f"image {path}: the {kind} header says {width} x {height} pixels, more than the "
                   f"{MAX_FRAME_PIXELS} a frame may have (refused before decoding)")
    if kind == "JPEG" and not _jpeg_complete(data):
        raise fail(f"image {path}: truncated JPEG (no end-of-image marker after its last scan)")
    # lsgis reports what is wrong with a frame on one line; OpenCV's own log lines (TIFF tags it
    # does not know, decoder errors) would only repeat it on stderr.
    with opencv_quiet():
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise fail(f"image {path}: cannot decode (damaged or truncated {kind} image)")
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
    if (image.shape[1], image.shape[0]) != (width, height):
        raise fail(f"image {path}: decoded as {image.shape[1]}x{image.shape[0]} pixels, its header says "
                   f"{width}x{height}")
    return image


def frame_bands(image: np.ndarray) -> int:
    """Number of bands of a decoded frame (1 or 3)."""
    return 1 if image.ndim == 2 else image.shape[2]
