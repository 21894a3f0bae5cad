"""Camera files: the JSON mapping of intrinsics, distortion and lever arm (docs/geometry.md, "Camera file")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lsgis.core.camera import DISTORTION_KEYS, Camera, camera_from_fov, camera_from_resolution, is_finite_number
from lsgis.core.navigation import Navigation
from lsgis.errors import CameraError, OptionError
from lsgis.io.images import read_frame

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
        if not is_finite_number(value) or (positive and value <= 0):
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
        if not (isinstance(arm, list) and len(arm) == 3 and all(is_finite_number(v) for v in arm)):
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
            if not is_finite_number(value):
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


def survey_camera(nav: Navigation, camera_path=None, fov=None, resolution_at_1m=None,
                  lever_arm=(0.0, 0.0, 0.0)) -> Camera:
    """The camera from a file, or from a shortcut with the size of the first frame.

    Exactly one of ``camera_path``, ``fov`` (hfov_deg, vfov_deg) and
    ``resolution_at_1m`` must be given.

    Raises
    ------
    OptionError, CameraError, ImageError
    """
    given = [f"`{name}`" for name, v in (("camera_path", camera_path), ("fov", fov),
                                         ("resolution_at_1m", resolution_at_1m)) if v is not None]
    if len(given) != 1:
        raise OptionError("give one of `camera_path` FILE, `fov` H V or `resolution_at_1m` R"
                          + (f" (got {' and '.join(given)})" if given else ""))
    if camera_path is not None:
        return read_camera(camera_path)
    first = read_frame(nav.paths[0], where=nav.location(0, "image"))
    height, width = first.shape[:2]
    if fov is not None:
        return camera_from_fov(width, height, float(fov[0]), float(fov[1]), lever_arm=lever_arm)
    return camera_from_resolution(width, height, float(resolution_at_1m), lever_arm=lever_arm)
