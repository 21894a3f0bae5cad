"""Frames over relief: a terrain model, rays cast onto it, and each frame's map -> image projection.

Without a terrain model every frame is projected onto a flat seafloor through
its homography (:mod:`lsgis.core.geometry`). With one, a ground point is
``(x, y, z(x, y))`` with ``z`` the terrain's elevation (m, positive up), and a
frame's 3x4 projection matrix ``P`` takes it to the image:
``(u, v, 1) ~ P (x, y, z, 1)``. ``P`` restricted to a level plane ``z = c``
is the homography of a camera ``zc - c`` above it (tested).

The camera's elevation ``zc`` comes from the vehicle's depth when the
navigation has one (exact: ``-depth``, less the lever arm's downward part),
otherwise from the altitude: the altimeter is modelled (its beams cast onto
the terrain, :mod:`lsgis.core.altimeter`) and the vehicle's elevation is
the one at which the modelled reading equals the recorded one.

Occlusion is ignored: each mosaic pixel takes the frame's value where its
ground point projects, whether or not nearer ground hides it (near-nadir
imaging sees little hidden ground; docs/relief.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lsgis.core.altimeter import altitude_reading, beam_directions
from lsgis.core.camera import Camera
from lsgis.core.geometry import R_BC, camera_centres, image_corners, rotation_body_to_ned

#: Border points per image side of a footprint over relief (corners included once).
FOOTPRINT_SIDE_POINTS = 8


@dataclass
class TerrainModel:
    """Seafloor elevation (m, positive up) on a north-up grid in the survey's CRS.

    Cell ``(row, col)`` has its centre at ``(x0 + (col + 0.5) * cell, y0 -
    (row + 0.5) * cell)``. ``z`` is finite everywhere: cells the source had no
    data for were filled (``filled`` True there) with a local mean, so that a
    frame over a hole falls back to a level plane at the ground around it.
    Heights between cell centres are bilinear; beyond the grid's edge the edge
    value holds.
    """

    z: np.ndarray
    x0: float
    y0: float
    cell: float
    filled: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self):
        self.z = np.asarray(self.z, dtype=float)
        if self.z.ndim != 2 or min(self.z.shape) < 1:
            raise ValueError("a terrain model needs a 2-D grid")
        if min(self.z.shape) < 2:  # bilinear needs two cells each way
            self.z = np.pad(self.z, ((0, self.z.shape[0] < 2), (0, self.z.shape[1] < 2)), mode="edge")
            if self.filled is not None:
                self.filled = np.pad(self.filled, ((0, self.filled.shape[0] < 2), (0, self.filled.shape[1] < 2)),
                                     mode="edge")
        if not np.isfinite(self.z).all():
            raise ValueError("a terrain model's elevations must be finite (fill holes first)")
        self.h_min = float(self.z.min())
        self.h_max = float(self.z.max())
        self._filled_sum = None
        if self.filled is not None and self.filled.any():
            # A summed-area table: whether a frame's box holds a filled cell is O(1) per frame.
            self._filled_sum = np.pad(self.filled.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))

    @property
    def shape(self) -> tuple:
        return self.z.shape

    @property
    def bounds(self) -> tuple:
        """(xmin, ymin, xmax, ymax) of the grid, m."""
        rows, cols = self.z.shape
        return (self.x0, self.y0 - rows * self.cell, self.x0 + cols * self.cell, self.y0)

    def _index(self, x, y):
        return (self.y0 - np.asarray(y, float)) / self.cell - 0.5, (np.asarray(x, float) - self.x0) / self.cell - 0.5

    def height(self, x, y) -> np.ndarray:
        """Elevation at map points (bilinear), same shape as ``x``."""
        r, c = self._index(x, y)
        shape = np.shape(r)
        rows, cols = self.z.shape
        (r0, wr), (c0, wc) = _weights(np.ravel(r), rows), _weights(np.ravel(c), cols)
        # Four gathers from the flattened grid: several times quicker than ndimage.map_coordinates here.
        flat, k = self.z.ravel(), r0 * cols + c0
        top = flat[k] + wc * (flat[k + 1] - flat[k])
        bottom = flat[k + cols] + wc * (flat[k + cols + 1] - flat[k + cols])
        return (top + wr * (bottom - top)).reshape(shape)

    def grid_heights(self, xs, ys) -> np.ndarray:
        """Elevations at every (ys[i], xs[j]) (a separable grid of points), shape ``(len(ys), len(xs))``.

        Bilinear as :meth:`height`, one axis at a time: a mosaic tile costs
        a few passes over its pixels (no matrix product: BLAS threads would
        fight the compositor's).
        """
        r, _ = self._index(0.0, np.asarray(ys, float))
        _, c = self._index(np.asarray(xs, float), 0.0)
        (r0, wr), (c0, wc) = _weights(r, self.z.shape[0]), _weights(c, self.z.shape[1])
        lo, hi = int(c0.min()), int(c0.max()) + 2
        band = self.z[:, lo:hi]
        rows = band[r0] * (1.0 - wr)[:, None] + band[r0 + 1] * wr[:, None]  # (len(ys), hi - lo)
        c0 = c0 - lo
        return rows[:, c0] * (1.0 - wc) + rows[:, c0 + 1] * wc

    def window_heights(self, grid, col_off, row_off, width, height) -> np.ndarray:
        """Elevations at the pixel centres of a window of ``grid`` (a :class:`~lsgis.core.grid.MosaicGrid`)."""
        s = grid.pixel_size
        xs = grid.x0 + (col_off + np.arange(width) + 0.5) * s
        ys = grid.y0 - (row_off + np.arange(height) + 0.5) * s
        return self.grid_heights(xs, ys)

    def filled_in_boxes(self, xmin, ymin, xmax, ymax) -> np.ndarray:
        """Whether each box (arrays of map coordinates) holds a cell the source had no data for."""
        xmin = np.asarray(xmin, float)
        if self._filled_sum is None:
            return np.zeros(xmin.shape, bool)
        rows, cols = self.z.shape
        c0 = np.clip(np.floor((xmin - self.x0) / self.cell), 0, cols).astype(int)
        c1 = np.clip(np.floor((np.asarray(xmax) - self.x0) / self.cell) + 1, 0, cols).astype(int)
        r0 = np.clip(np.floor((self.y0 - np.asarray(ymax)) / self.cell), 0, rows).astype(int)
        r1 = np.clip(np.floor((self.y0 - np.asarray(ymin)) / self.cell) + 1, 0, rows).astype(int)
        S = self._filled_sum
        return (S[r1, c1] - S[r0, c1] - S[r1, c0] + S[r0, c0]) > 0

    def intersect(self, origins, directions) -> np.ndarray:
        """Range along each ray to its first hit on the terrain (see :func:`intersect_height_field`)."""
        return intersect_height_field(self.height, origins, directions, self.h_min, self.h_max)


def _weights(f, n):
    """Lower cell index and weight of bilinear interpolation at fractional indices ``f`` on ``n`` cells."""
    f = np.clip(f, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(f), n - 2).astype(int)
    return i0, f - i0


def intersect_height_field(height, origins, directions, h_min, h_max, steps: int = 32,
                           bisections: int = 12) -> np.ndarray:
    """Ray parameter ``t`` of each ray's first hit on a height field ``z = height(x, y)``.

    ``origins`` (3,) or (N, 3) above the field, ``directions`` (N, 3) in map
    axes (east, north, up) pointing down. Each ray is marched in ``steps``
    equal steps through the slab between the field's bounds ``h_min`` and
    ``h_max`` until the first sign change of ``z - height``, then the bracket
    is bisected and finished by a secant step, so steep ground (a scarp)
    converges as well as flat.
    """
    d = np.asarray(directions, float)
    o = np.broadcast_to(np.asarray(origins, float), d.shape)
    ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    t0 = np.maximum((oz - h_max) / -dz, 0.0)
    t1 = (oz - h_min) / -dz

    def f(t, sel=slice(None)):
        return oz[sel] + t * dz[sel] - height(ox[sel] + t * dx[sel], oy[sel] + t * dy[sel])

    lo, hi = t0.copy(), t1.copy()
    f_lo = np.full(len(d), np.inf)  # z - h where the march last was above, and below
    f_hi = np.full(len(d), -np.inf)
    # The rays still marching, compacted as they hit.
    todo, a, span, prev, f_prev = np.arange(len(d)), t0, t1 - t0, t0, f(t0)
    for s in range(1, steps + 1):
        if not len(todo):
            break
        t = a + span * (s / steps)
        ft = f(t, todo)
        below = ft <= 0
        hit = todo[below]
        lo[hit], hi[hit] = prev[below], t[below]
        f_lo[hit], f_hi[hit] = f_prev[below], ft[below]
        keep = ~below
        todo, a, span, prev, f_prev = todo[keep], a[keep], span[keep], t[keep], ft[keep]
    if len(todo):  # never below within the slab (numerically): take its bottom
        f_lo[todo], f_hi[todo] = 1.0, 0.0
        lo[todo] = hi[todo]
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        above = fm > 0
        np.copyto(lo, mid, where=above)
        np.copyto(f_lo, fm, where=above)
        above = ~above
        np.copyto(hi, mid, where=above)
        np.copyto(f_hi, fm, where=above)
    span = f_lo - f_hi
    w = np.where(span > 0, f_lo / np.where(span > 0, span, 1.0), 0.5)
    return lo + np.clip(w, 0.0, 1.0) * (hi - lo)


def _to_map(ned):
    """NED vectors (..., 3) -> map axes (east, north, up)."""
    return np.stack([ned[..., 1], ned[..., 0], -ned[..., 2]], axis=-1)


def altimeter_reading(terrain: TerrainModel, x, y, z, heading, pitch, roll, altimeter: str = "dvl") -> np.ndarray:
    """What the altimeter ``altimeter`` (a key of :data:`lsgis.core.altimeter.ALTIMETERS`) at the
    vehicle's reference points ``(x, y, z)`` (z elevation, m) would read over ``terrain``, m.

    Each beam is cast onto the terrain; the reading is the mean over the beams
    of the slant range times the cosine of the beam's angle from the body's
    down axis (a DVL's altitude; a single vertical beam's range).
    """
    dirs = _to_map(beam_directions(altimeter, heading, pitch, roll))  # (N, k, 3)
    n, k = dirs.shape[:2]
    origins = np.repeat(np.column_stack(np.broadcast_arrays(x, y, z)), k, axis=0)
    t = terrain.intersect(origins, dirs.reshape(-1, 3)).reshape(n, k)
    return altitude_reading(altimeter, t)


def vehicle_elevations(terrain: TerrainModel, nav, altimeter: str = "dvl", iterations: int = 6):
    """The vehicle reference points' elevations (m, positive up) implied by the recorded altitude.

    Starts from the terrain under the vehicle plus the altitude and moves each
    vehicle up or down by the difference between the recorded and the modelled
    altimeter reading (:func:`altimeter_reading`) until they agree (over
    level ground the first step is exact).
    """
    z = terrain.height(nav.x, nav.y) + nav.altitude
    for _ in range(iterations):
        reading = altimeter_reading(terrain, nav.x, nav.y, z, nav.heading, nav.pitch, nav.roll, altimeter)
        step = nav.altitude - reading
        z = z + step
        if np.abs(step).max() < 1e-5:
            break
    return z


def smooth_along_track(values, frames: float) -> np.ndarray:
    """``values`` smoothed along the track: a Gaussian of ``frames`` frames' standard deviation (0: as they are)."""
    if not frames:
        return np.asarray(values, float)
    return ndimage.gaussian_filter1d(np.asarray(values, float), frames, mode="nearest")


def frame_projections(camera: Camera, nav, elevations) -> tuple:
    """Map -> image projection matrices of frames whose reference points are at ``elevations``.

    Returns
    -------
    P : ndarray (N, 3, 4), ``(u, v, 1) ~ P (x, y, z, 1)``, scaled so that ``|P[:, 2, :3]| = 1``
    centres : ndarray (N, 3), the camera centres (x, y, elevation)
    """
    R = rotation_body_to_ned(nav.heading, nav.pitch, nav.roll)
    # camera_centres' third value is the height above a plane `altitude` below; only its lever-arm part is used.
    xc, yc, hc = camera_centres(camera, nav.x, nav.y, np.zeros(len(nav)), nav.heading, nav.pitch, nav.roll)
    zc = np.asarray(elevations, float) + hc
    n = len(xc)
    Q = np.zeros((n, 3, 4))  # (x, y, z, 1) -> (north, east, down) from the camera
    Q[:, 0, 1] = 1.0
    Q[:, 0, 3] = -yc
    Q[:, 1, 0] = 1.0
    Q[:, 1, 3] = -xc
    Q[:, 2, 2] = -1.0
    Q[:, 2, 3] = zc
    P = camera.K @ R_BC.T @ np.swapaxes(R, -1, -2) @ Q
    P /= np.linalg.norm(P[:, 2, :3], axis=1)[:, None, None]
    return P, np.column_stack([xc, yc, zc])


def plane_homography(P, level) -> np.ndarray:
    """The homographies ``P`` induces on the level planes ``z = level`` (N,), ``H[2, 2] = 1`` where it can be."""
    P = np.asarray(P, float)
    H = P[:, :, [0, 1, 3]].copy()
    H[:, :, 2] += np.asarray(level, float)[:, None] * P[:, :, 2]
    scale = H[:, 2, 2].copy()
    scale[np.abs(scale) < 1e-300] = 1.0
    return H / scale[:, None, None]


def border_pixels(camera: Camera, per_side: int = FOOTPRINT_SIDE_POINTS) -> np.ndarray:
    """Points along the image border, clockwise from TL (TL, ..., TR, ..., BR, ..., BL, ...), (4 per_side, 2)."""
    c = image_corners(camera)
    s = np.arange(per_side)[:, None] / per_side
    return np.concatenate([c[k] + s * (c[(k + 1) % 4] - c[k]) for k in range(4)])


def pixel_rays(camera: Camera, nav, uv) -> np.ndarray:
    """Unit rays in map axes (east, north, up) through pixels ``uv`` (P, 2) of each frame, (N, P, 3)."""
    R = rotation_body_to_ned(nav.heading, nav.pitch, nav.roll) @ R_BC
    uv = np.asarray(uv, float)
    rays = np.linalg.solve(camera.K, np.column_stack([uv, np.ones(len(uv))]).T)  # (3, P) camera axes
    ned = np.einsum("nij,jp->npi", R, rays)
    ned /= np.linalg.norm(ned, axis=-1, keepdims=True)
    return _to_map(ned)


def terrain_footprints(camera: Camera, nav, centres, terrain: TerrainModel,
                       per_side: int = FOOTPRINT_SIDE_POINTS) -> tuple:
    """Where each frame's border rays meet the terrain.

    Returns
    -------
    footprints : ndarray (N, 4 per_side, 2), map metres, TL first, running as the image border does
    levels : ndarray (N,), the mean elevation of the border's hits (the level plane of a frame's homography)
    """
    rays = pixel_rays(camera, nav, border_pixels(camera, per_side))  # (N, P, 3)
    n, p = rays.shape[:2]
    origins = np.repeat(centres, p, axis=0)
    t = terrain.intersect(origins, rays.reshape(-1, 3)).reshape(n, p)
    hits = centres[:, None, :] + t[..., None] * rays
    return hits[..., :2], hits[..., 2].mean(axis=1)
