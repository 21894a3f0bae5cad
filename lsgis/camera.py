"""Camera intrinsics, lens distortion and lever arm (spec: "Intrinsics", "Camera file")."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CameraError

DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")
_INTRINSIC_FORMS = {
    "fx/fy": ("fx", "fy"),
    "K": ("K",),
    "fov": ("hfov_deg", "vfov_deg"),
    "resolution": ("resolution_at_1m",),
}
_ALLOWED_KEYS = {"width", "height", "fx", "fy", "cx", "cy", "K", "hfov_deg",
                 "vfov_deg", "resolution_at_1m", "lever_arm_m", "distortion"}
#: A camera file is a few hundred bytes; a larger one is not a camera file, and is refused unread.
MAX_CAMERA_BYTES = 1 << 20
#: Frames larger than this (pixels) are refused, from the camera or from an image's header,
#: before any is decoded: a header claiming 100000 x 100000 pixels would allocate tens of GB.
MAX_FRAME_PIXELS = 1 << 28
#: Focal lengths beyond this (pixels: a nanoradian a pixel) no survey camera has: a unit error,
#: which would overflow the geometry.
MAX_FOCAL_PX = 1e9
#: A lever arm longer than this (metres) is not on one vehicle.
MAX_LEVER_ARM_M = 1000.0
#: Two corner rays further apart than this cannot both be within 85 deg of the vertical (the
#: horizon limit, lsgis.geometry.MAX_RAY_ANGLE_DEG), whatever the attitude: every frame would
#: see the horizon. Typically fx given in millimetres instead of pixels.
MAX_FIELD_OF_VIEW_DEG = 170.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in the raster pixel convention.

    Pixel (col, row) covers [col, col+1) x [row, row+1); the image spans
    u in [0, width], v in [0, height].

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in raster coordinates (default image centre).
    lever_arm : tuple of float
        Camera centre relative to the navigation reference point, body frame
        (forward, starboard, down), metres.
    distortion : tuple of float or None
        OpenCV (k1, k2, p1, p2, k3), or None for an ideal lens.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float | None = None
    cy: float | None = None
    lever_arm: tuple = (0.0, 0.0, 0.0)
    distortion: tuple | None = None
    source: str | None = field(default=None, compare=False)

    def __post_init__(self):
        if self.cx is None:
            object.__setattr__(self, "cx", self.width / 2.0)
        if self.cy is None:
            object.__setattr__(self, "cy", self.height / 2.0)
        for name in ("width", "height", "fx", "fy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise CameraError(self.source, f"must be a positive number, got {value!r}", field=name)
        for name in ("cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise CameraError(self.source, "must be a finite number", field=name)
        self._check_ranges()
        object.__setattr__(self, "lever_arm", tuple(float(v) for v in self.lever_arm))
        if math.hypot(*self.lever_arm) > MAX_LEVER_ARM_M:
            raise CameraError(self.source, f"{list(self.lever_arm)} m is longer than {MAX_LEVER_ARM_M:g} m: "
                              "not a lever arm on one vehicle (metres?)", field="lever_arm_m")
        if self.distortion is not None:
            dist = tuple(float(v) for v in self.distortion)
            object.__setattr__(self, "distortion", dist if any(dist) else None)

    def _check_ranges(self):
        """Values no camera has: they would overflow the geometry, or see the horizon in every frame."""
        if self.width * self.height > MAX_FRAME_PIXELS:
            raise CameraError(self.source, f"{self.width:g} x {self.height:g} pixels is more than the "
                              f"{MAX_FRAME_PIXELS} a frame may have", field="width")
        for name in ("fx", "fy"):
            if getattr(self, name) > MAX_FOCAL_PX:
                raise CameraError(self.source, f"{getattr(self, name):g} pixels is more than {MAX_FOCAL_PX:g}: "
                                  "is it in pixels?", field=name)
        for name, size in (("cx", self.width), ("cy", self.height)):
            if not -size <= getattr(self, name) <= 2 * size:
                raise CameraError(self.source, f"{getattr(self, name):g} puts the principal point more than an "
                                  f"image size outside the {self.width} x {self.height} image", field=name)
        corners = np.array([[0.0, 0.0], [self.width, 0.0], [self.width, self.height], [0.0, self.height]])
        with np.errstate(over="ignore", invalid="ignore"):
            rays = np.column_stack([(corners[:, 0] - self.cx) / self.fx, (corners[:, 1] - self.cy) / self.fy,
                                    np.ones(4)])
            norms = np.linalg.norm(rays, axis=1, keepdims=True)
        # Rays that overflow (a focal length of a femtopixel) span the half-sphere.
        spread = (math.degrees(math.acos(float(np.clip(((rays / norms) @ (rays / norms).T).min(), -1.0, 1.0))))
                  if np.isfinite(norms).all() else 180.0)
        if spread >= MAX_FIELD_OF_VIEW_DEG:
            raise CameraError(self.source, f"the field of view spans {spread:.1f} deg corner to corner (limit "
                              f"{MAX_FIELD_OF_VIEW_DEG:g}): every frame would see the horizon; are fx, fy in "
                              "pixels?", field="fx")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix, raster convention."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_opencv(self) -> np.ndarray:
        """The intrinsic matrix in OpenCV's convention (pixel centres at integers)."""
        K = self.K
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        return K

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (int(self.width), int(self.height))


def camera_from_fov(width, height, hfov_deg, vfov_deg, **kw) -> Camera:
    """Camera from its field of view: ``fx = (W/2) / tan(hfov/2)``."""
    for name, value in (("hfov_deg", hfov_deg), ("vfov_deg", vfov_deg)):
        if not (_is_number(value) and 0 < value < 180):
            raise CameraError(kw.get("source") or "--fov", f"must be in (0, 180) degrees, got {value!r}",
                              field=name)
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    return _shortcut_camera("--fov", width, height, fx, fy, kw)


def camera_from_resolution(width, height, resolution_at_1m, **kw) -> Camera:
    """Camera from the seed's resolution at 1 m altitude: ``fx = fy = 1/r``."""
    if not (_is_number(resolution_at_1m) and resolution_at_1m > 0):
        raise CameraError(kw.get("source") or "--resolution-at-1m",
                          f"must be a positive number, got {resolution_at_1m!r}", field="resolution_at_1m")
    f = 1.0 / resolution_at_1m
    return _shortcut_camera("--resolution-at-1m", width, height, f, f, kw)


def _shortcut_camera(option, width, height, fx, fy, kw) -> Camera:
    # Without a camera file, an error names the option the camera came from.
    try:
        return Camera(width, height, fx, fy, **kw)
    except CameraError as exc:
        if exc.path is not None:
            raise
        raise CameraError(option, exc.reason, field=exc.field) from None


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def camera_from_dict(spec: dict, source=None) -> Camera:
    """Build a :class:`Camera` from the camera file's JSON mapping (docs/geometry.md).

    Raises
    ------
    CameraError
        Naming the field on an unknown key, a missing value, a non-positive
        value or an ambiguous choice of intrinsics.
    """
    if not isinstance(spec, dict):
        raise CameraError(source, "must be a JSON object")
    unknown = sorted(set(spec) - _ALLOWED_KEYS)
    if unknown:
        raise CameraError(source, f"unknown key (allowed: {', '.join(sorted(_ALLOWED_KEYS))})",
                          field=unknown[0])

    def number(key, positive=True):
        if key not in spec:
            raise CameraError(source, "is missing", field=key)
        value = spec[key]
        if not _is_number(value) or (positive and value <= 0):
            kind = "a positive number" if positive else "a finite number"
            raise CameraError(source, f"must be {kind}, got {value!r}", field=key)
        return float(value)

    width, height = number("width"), number("height")
    for key, value in (("width", width), ("height", height)):
        if value != int(value):
            raise CameraError(source, f"must be a whole number of pixels, got {value!r}", field=key)
    width, height = int(width), int(height)

    forms = [name for name, keys in _INTRINSIC_FORMS.items() if any(k in spec for k in keys)]
    if not forms:
        raise CameraError(source, "give fx/fy, K, hfov_deg/vfov_deg or resolution_at_1m", field="fx")
    if len(forms) > 1:
        raise CameraError(source, f"give only one of fx/fy, K, hfov_deg/vfov_deg, resolution_at_1m "
                          f"(found {' and '.join(forms)})", field=_INTRINSIC_FORMS[forms[1]][0])

    kw = {"source": source}
    if "lever_arm_m" in spec:
        arm = spec["lever_arm_m"]
        if not (isinstance(arm, list) and len(arm) == 3 and all(_is_number(v) for v in arm)):
            raise CameraError(source, "must be [forward, starboard, down] in metres", field="lever_arm_m")
        kw["lever_arm"] = tuple(arm)
    if "distortion" in spec:
        dist = spec["distortion"]
        if not isinstance(dist, dict):
            raise CameraError(source, "must be an object with k1, k2, p1, p2[, k3]", field="distortion")
        bad = sorted(set(dist) - set(DISTORTION_KEYS))
        if bad:
            raise CameraError(source, "unknown distortion coefficient (allowed: k1, k2, p1, p2, k3)",
                              field=f"distortion.{bad[0]}")
        coeffs = []
        for key in DISTORTION_KEYS:
            value = dist.get(key, 0.0)
            if not _is_number(value):
                raise CameraError(source, f"must be a finite number, got {value!r}", field=f"distortion.{key}")
            coeffs.append(float(value))
        kw["distortion"] = tuple(coeffs)

    form = forms[0]
    if form == "fx/fy":
        cx = number("cx", positive=False) if "cx" in spec else None
        cy = number("cy", positive=False) if "cy" in spec else None
        return Camera(width, height, number("fx"), number("fy"), cx, cy, **kw)
    if form == "K":
        K = spec["K"]
        try:
            K = np.array(K, dtype=float)
        except (TypeError, ValueError):
            raise CameraError(source, "must be a 3x3 matrix of numbers", field="K") from None
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise CameraError(source, "must be a 3x3 matrix of numbers", field="K")
        if K[0, 1] != 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            raise CameraError(source, "must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)", field="K")
        return Camera(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], **kw)
    for key in ("cx", "cy"):
        if key in spec:
            raise CameraError(source, f"goes with fx/fy, not with {form}", field=key)
    if form == "fov":
        return camera_from_fov(width, height, number("hfov_deg"), number("vfov_deg"), **kw)
    return camera_from_resolution(width, height, number("resolution_at_1m"), **kw)


def read_camera(path) -> Camera:
    """Read a camera JSON file (spec "Camera file").

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Camera

    Raises
    ------
    CameraError
        On a missing file, a JSON syntax error (with its line), or any field
        error from :func:`camera_from_dict`.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_CAMERA_BYTES:
            raise CameraError(path, f"{size} bytes: not a camera file (at most {MAX_CAMERA_BYTES})")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CameraError(path, "file not found") from None
    except OSError as exc:
        raise CameraError(path, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark, as Windows editors write, is fine
    except UnicodeDecodeError as exc:
        raise CameraError(path, "not UTF-8 text", line=raw[: exc.start].count(b"\n") + 1) from None
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CameraError(path, f"JSON syntax error: {exc.msg} (column {exc.colno})", line=exc.lineno) from None
    except RecursionError:
        raise CameraError(path, "JSON nested too deeply: not a camera file") from None
    return camera_from_dict(spec, source=str(path))


def camera_to_dict(camera: Camera) -> dict:
    """The camera file's JSON mapping (docs/geometry.md) for ``camera`` (inverse of :func:`camera_from_dict`)."""
    out = {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
           "cx": camera.cx, "cy": camera.cy, "lever_arm_m": list(camera.lever_arm)}
    if camera.distortion is not None:
        out["distortion"] = dict(zip(DISTORTION_KEYS, camera.distortion))
    return out


def undistort_points(camera: Camera, points_cv) -> np.ndarray:
    """Sensor positions -> ideal pinhole positions, both in OpenCV pixel coordinates.

    OpenCV's lens model re-projected with ``P = K_opencv``; points pass
    through unchanged when the camera has no distortion. Shape (P, 2).
    """
    import cv2

    pts = np.asarray(points_cv, dtype=np.float64).reshape(-1, 2)
    if camera.distortion is None or not len(pts):
        return pts
    K, dist = camera.K_opencv, np.array(camera.distortion, dtype=np.float64)
    # OpenCV's default 5 iterations leave ~0.1 px at the corners of a strong lens.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4's name for the call with criteria
        return cv2.undistortPointsIter(pts[:, None, :], K, dist, None, K, criteria)[:, 0, :]
    return cv2.undistortPoints(pts[:, None, :], K, dist, R=None, P=K, criteria=criteria)[:, 0, :]
