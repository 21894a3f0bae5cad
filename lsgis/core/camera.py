"""Camera intrinsics, lens distortion and lever arm (spec: "Intrinsics", "Camera file")."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from lsgis.errors import CameraError

DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")
#: Frames larger than this (pixels) are refused, from the camera or from an image's header,
#: before any is decoded: a header claiming 100000 x 100000 pixels would allocate tens of GB.
MAX_FRAME_PIXELS = 1 << 28
#: Focal lengths beyond this (pixels: a nanoradian a pixel) no survey camera has: a unit error,
#: which would overflow the geometry.
MAX_FOCAL_PX = 1e9
#: A lever arm longer than this (metres) is not on one vehicle.
MAX_LEVER_ARM_M = 1000.0
#: Two corner rays further apart than this cannot both be within 85 deg of the vertical (the
#: horizon limit, lsgis.core.geometry.MAX_RAY_ANGLE_DEG), whatever the attitude: every frame would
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
        if not (is_finite_number(value) and 0 < value < 180):
            raise CameraError(kw.get("source") or "`fov`", f"must be in (0, 180) degrees, got {value!r}",
                              field=name)
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    return _shortcut_camera("`fov`", width, height, fx, fy, kw)


def camera_from_resolution(width, height, resolution_at_1m, **kw) -> Camera:
    """Camera from the seed's resolution at 1 m altitude: ``fx = fy = 1/r``."""
    if not (is_finite_number(resolution_at_1m) and resolution_at_1m > 0):
        raise CameraError(kw.get("source") or "`resolution_at_1m`",
                          f"must be a positive number, got {resolution_at_1m!r}", field="resolution_at_1m")
    f = 1.0 / resolution_at_1m
    return _shortcut_camera("`resolution_at_1m`", width, height, f, f, kw)


def _shortcut_camera(option, width, height, fx, fy, kw) -> Camera:
    # Without a camera file, an error names the option the camera came from.
    try:
        return Camera(width, height, fx, fy, **kw)
    except CameraError as exc:
        if exc.path is not None:
            raise
        raise CameraError(option, exc.reason, field=exc.field) from None


def is_finite_number(value) -> bool:
    """Whether ``value`` is an int or float (not a bool), finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)



def undistort_points(camera: Camera, points_cv) -> np.ndarray:
    """Sensor positions -> ideal pinhole positions, both in OpenCV pixel coordinates.

    OpenCV's lens model re-projected with ``P = K_opencv``; points pass
    through unchanged when the camera has no distortion. Shape (P, 2).
    """
    pts = np.asarray(points_cv, dtype=np.float64).reshape(-1, 2)
    if camera.distortion is None or not len(pts):
        return pts
    K, dist = camera.K_opencv, np.array(camera.distortion, dtype=np.float64)
    # OpenCV's default 5 iterations leave ~0.1 px at the corners of a strong lens.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4's name for the call with criteria
        return cv2.undistortPointsIter(pts[:, None, :], K, dist, None, K, criteria)[:, 0, :]
    return cv2.undistortPoints(pts[:, None, :], K, dist, R=None, P=K, criteria=criteria)[:, 0, :]
