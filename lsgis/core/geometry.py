"""Frame geometry: attitude, lever arm, the map -> image homography, footprints.

Everything follows the geometry contract (``docs/geometry.md``) and is vectorised over frames:
angles are arrays of shape (N,), results carry a leading frame axis.
"""

from __future__ import annotations

import numpy as np

from lsgis.core.camera import Camera

#: Camera -> body rotation for the default mounting (image top toward the bow).
R_BC = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

#: Rays further than this from the vertical count as seeing the horizon: past
#: it a footprint is kilometres long and no GIS user wants it in a mosaic.
MAX_RAY_ANGLE_DEG = 85.0


def rotation_body_to_ned(heading, pitch, roll) -> np.ndarray:
    """``R_nb = Rz(heading) . Ry(pitch) . Rx(roll)``, body -> NED.

    Parameters
    ----------
    heading, pitch, roll : array_like, radians
        Heading clockwise from north, pitch bow-up positive, roll
        starboard-down positive.

    Returns
    -------
    ndarray, shape (N, 3, 3)

    Examples
    --------
    >>> R = rotation_body_to_ned(np.pi / 2, 0.0, 0.0)[0]
    >>> np.round(R @ [1, 0, 0], 12) + 0.0   # forward points east
    array([0., 1., 0.])
    """
    h, p, r = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (heading, pitch, roll))
    h, p, r = np.broadcast_arrays(h, p, r)
    ch, sh, cp, sp, cr, sr = np.cos(h), np.sin(h), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    R = np.empty(h.shape + (3, 3))
    # Rz(h) @ Ry(p) @ Rx(r), multiplied out.
    R[..., 0, 0] = ch * cp
    R[..., 0, 1] = ch * sp * sr - sh * cr
    R[..., 0, 2] = ch * sp * cr + sh * sr
    R[..., 1, 0] = sh * cp
    R[..., 1, 1] = sh * sp * sr + ch * cr
    R[..., 1, 2] = sh * sp * cr - ch * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def camera_centres(camera: Camera, x, y, altitude, heading, pitch, roll):
    """Camera centres from navigation positions and the lever arm.

    Returns
    -------
    (easting, northing, altitude) : tuple of ndarray, shape (N,)
    """
    R = rotation_body_to_ned(heading, pitch, roll)
    d = R @ np.asarray(camera.lever_arm, dtype=float)
    x, y, altitude = (np.broadcast_to(np.asarray(a, dtype=float), d.shape[:1]) for a in (x, y, altitude))
    return x + d[:, 1], y + d[:, 0], altitude - d[:, 2]


def frame_homography(camera: Camera, x, y, altitude, heading, pitch, roll) -> np.ndarray:
    """Map -> image homographies ``H`` with ``(u, v, 1) ~ H (x, y, 1)``.

    ``x, y, altitude`` are the navigation reference point's; the lever arm is
    applied here. ``H`` is scaled so that ``H[2, 2] == 1`` where it can be.

    Returns
    -------
    ndarray, shape (N, 3, 3)
    """
    R = rotation_body_to_ned(heading, pitch, roll)
    xc, yc, hc = camera_centres(camera, x, y, altitude, heading, pitch, roll)
    n = R.shape[0]
    M = np.zeros((n, 3, 3))
    M[:, 0, 1] = 1.0
    M[:, 0, 2] = -yc
    M[:, 1, 0] = 1.0
    M[:, 1, 2] = -xc
    M[:, 2, 2] = hc
    H = camera.K @ R_BC.T @ np.swapaxes(R, -1, -2) @ M
    scale = H[:, 2, 2].copy()
    scale[np.abs(scale) < 1e-300] = 1.0
    return H / scale[:, None, None]


def image_corners(camera: Camera) -> np.ndarray:
    """Image corners TL, TR, BR, BL in raster pixel coordinates, shape (4, 2)."""
    w, h = camera.width, camera.height
    return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])


def ray_down_components(camera: Camera, heading, pitch, roll, uv) -> np.ndarray:
    """Cosine of each pixel ray's angle from the vertical (down > 0), shape (N, P)."""
    R = rotation_body_to_ned(heading, pitch, roll) @ R_BC
    uv = np.asarray(uv, dtype=float)
    rays = np.linalg.solve(camera.K, np.column_stack([uv, np.ones(len(uv))]).T)  # (3, P)
    rays /= np.linalg.norm(rays, axis=0)
    return np.einsum("j,njp->np", [0.0, 0.0, 1.0], R @ rays)


def horizon_frames(camera: Camera, heading, pitch, roll) -> np.ndarray:
    """Boolean mask of frames whose view reaches the horizon (spec: invalid frames).

    A frame is valid only when every corner's ray points down, within
    :data:`MAX_RAY_ANGLE_DEG` of the vertical.
    """
    down = ray_down_components(camera, heading, pitch, roll, image_corners(camera))
    return ~np.all(down > np.cos(np.radians(MAX_RAY_ANGLE_DEG)), axis=1)


def apply_homography(H, points) -> np.ndarray:
    """Apply homographies ``H`` (N, 3, 3) to points (P, 2) or (N, P, 2)."""
    H = np.asarray(H, dtype=float)
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 2:
        pts = np.broadcast_to(pts, H.shape[:1] + pts.shape)
    homog = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
    out = np.einsum("nij,npj->npi", H, homog)
    return out[..., :2] / out[..., 2:3]


def frame_footprints(camera: Camera, H) -> np.ndarray:
    """Seafloor corners TL, TR, BR, BL of each frame, shape (N, 4, 2), map metres."""
    return apply_homography(np.linalg.inv(H), image_corners(camera))


def principal_points_on_seafloor(camera: Camera, H) -> np.ndarray:
    """Where each frame's principal point lands on the seafloor, shape (N, 2)."""
    return apply_homography(np.linalg.inv(H), [[camera.cx, camera.cy]])[:, 0, :]


def ground_sampling_distance(camera: Camera, altitude) -> np.ndarray:
    """Nadir ground sampling distance (m/pixel): camera altitude over focal length."""
    return np.asarray(altitude, dtype=float) / np.sqrt(camera.fx * camera.fy)


def polygon_areas(corners) -> np.ndarray:
    """Shoelace areas of polygons (N, P, 2), m^2."""
    x, y = corners[..., 0], corners[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1))
