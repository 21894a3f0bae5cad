"""Global alignment: frame poses from correspondences, navigation, fixes and fiducials.

The seed's section 3.2.3: every frame's pose (x, y, altitude, heading, pitch,
roll of the navigation reference point) is adjusted so that corresponding
points of overlapping frames land on the same seafloor point, while the
navigation readings, absolute position fixes (the seed's LBL positions) and
fiducial landmarks pull it toward what they say, each weighed by its sigma.

The seafloor projection of pixel ``p`` in frame ``i`` is ``inv(H_i) p`` with
``H_i = frame_homography(camera, pose_i)`` (flat seafloor, lever arm applied).
It is computed here in closed form, as the ray from the camera centre
intersected with the seafloor, so that its derivatives with respect to the
six pose parameters are analytic. Over a terrain model the ground point is
the ray's first hit on the terrain (ray cast at every evaluation), and its
derivatives follow from the terrain's tangent plane at the hit (implicit
differentiation: no extra ray casts). Each correspondence residual depends on
two frames only, and the normal equations have one 6 x 6 block per frame
and one per pair; they are assembled block-wise and solved by a sparse
direct factorisation (Levenberg-Marquardt with iteratively reweighted least
squares for the robust loss).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lsgis.align.matches import Matches
from lsgis.core.camera import Camera
from lsgis.core.geometry import R_BC, rotation_body_to_ned
from lsgis.errors import OptionError

#: Order of the six pose parameters of a frame.
PARAMETERS = ("x", "y", "altitude", "heading", "pitch", "roll")
NP = len(PARAMETERS)
#: With a local seafloor plane per frame (:func:`align_poses` ``slope_sigma``), two more
#: parameters follow the pose: the plane's rise per metre east and per metre north.
SLOPES = ("slope_east", "slope_north")


# ---------------------------------------------------------------- robust losses

def _cauchy(z):
    t = 1.0 / (1.0 + z)
    return np.log1p(z), t, -t * t


def _huber(z):
    big = z > 1.0
    sq = np.sqrt(np.where(big, z, 1.0))
    return np.where(big, 2.0 * sq - 1.0, z), np.where(big, 1.0 / sq, 1.0), np.where(big, -0.5 / (sq * z), 0.0)


def _soft_l1(z):
    t = 1.0 / np.sqrt(1.0 + z)
    return 2.0 / t - 2.0, t, -0.5 * t ** 3


def _linear(z):
    return z, np.ones_like(z), np.zeros_like(z)


#: Robust losses ``rho(z) -> (rho, rho', rho'')`` of a squared, scaled residual
#: ``z`` (scipy.optimize.least_squares' definitions); ``rho'`` is the IRLS weight.
LOSSES = {"cauchy": _cauchy, "huber": _huber, "soft_l1": _soft_l1, "linear": _linear}


# ---------------------------------------------------------------- inputs

@dataclass
class Priors:
    """What the navigation says about each frame's pose, and how much to trust it.

    Attributes
    ----------
    x, y, altitude : ndarray, shape (N,)
        Navigation reference point: easting, northing (m) and altitude (m).
    heading, pitch, roll : ndarray, shape (N,)
        Radians (spec conventions).
    nav_sigma : float
        Standard deviation of the navigation's x and y, m.
    heading_sigma : float or None
        Of the heading, radians; None when the compass is not to be trusted at
        all (the heading is then set by the matches and the positions alone).
    position_sigma : ndarray, shape (N,), or None
        Per frame, in place of ``nav_sigma`` for x and y (``inf``: no
        absolute pull); None: ``nav_sigma`` everywhere.
    attitude_sigma : float
        Of pitch and roll, radians.
    altitude_sigma : float
        Of the altitude, m.
    """

    x: np.ndarray
    y: np.ndarray
    altitude: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    nav_sigma: float = 2.0
    heading_sigma: float | None = math.radians(5.0)
    attitude_sigma: float = math.radians(1.0)
    altitude_sigma: float = 0.3
    position_sigma: np.ndarray | None = None

    @classmethod
    def from_navigation(cls, nav, **sigmas) -> "Priors":
        """Priors from a :class:`lsgis.core.navigation.Navigation` (or anything with the six arrays)."""
        return cls(*(np.asarray(getattr(nav, name), dtype=float) for name in PARAMETERS), **sigmas)

    def pose_array(self) -> np.ndarray:
        """The readings as one array, shape (N, 6), in :data:`PARAMETERS` order."""
        return np.column_stack([np.asarray(getattr(self, name), dtype=float) for name in PARAMETERS])


@dataclass
class Fixes:
    """Absolute positions of some frames' navigation reference point (the seed's LBL fixes).

    Attributes
    ----------
    frame : ndarray of int, shape (F,)
        Positions of the frames in the survey.
    x, y : ndarray, shape (F,)
        Map coordinates, m.
    sigma : ndarray or float, shape (F,)
        Standard deviation of each fix, m.
    """

    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray


@dataclass
class Fiducials:
    """Landmarks of known map coordinates seen in frames.

    Attributes
    ----------
    frame : ndarray of int, shape (M,)
        The frame that sees the landmark.
    u, v : ndarray, shape (M,)
        Where it sees it, raster pixel coordinates.
    x, y : ndarray, shape (M,)
        The landmark's map coordinates, m.
    sigma : ndarray or float, shape (M,)
        Their standard deviation, m.
    """

    frame: np.ndarray
    u: np.ndarray
    v: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray


@dataclass
class Motion:
    """Relative-motion constraints: the navigation's own increments between consecutive frames.

    Dead reckoning drifts over minutes but is precise over seconds: the step
    from frame ``i`` to frame ``j`` as the navigation recorded it is a
    constraint on the two optimised poses, whatever the drift. A frame that
    registers with no other frame then moves with its neighbours instead of
    keeping its drifted position.

    Attributes
    ----------
    pairs : ndarray of int, shape (M, 2)
        Survey positions ``(i, j)`` of the constrained frames.
    dx, dy : ndarray, shape (M,)
        Recorded position increments ``nav_j - nav_i``, m.
    dheading : ndarray, shape (M,)
        Recorded heading increments, radians (wrapped).
    sigma : ndarray, shape (M,)
        Standard deviation of each position increment (per axis), m.
    heading_sigma : ndarray, shape (M,), or None
        Of each heading increment, radians; None: no heading increments.
    """

    pairs: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dheading: np.ndarray
    sigma: np.ndarray
    heading_sigma: np.ndarray | None = None

    def __len__(self):
        return len(self.pairs)

    def segments(self, n: int) -> np.ndarray:
        """Per frame of ``n``, the number of frames in its chain of constrained steps (1 if none)."""
        cut = np.ones(n, bool)                 # a chain starts at each frame no step reaches
        cut[self.pairs[:, 1]] = False
        label = np.cumsum(cut) - 1
        return np.bincount(label, minlength=label.max() + 1)[label] if n else np.zeros(0, np.int64)


#: A step between consecutive frames longer (in time, or in distance) than
#: this many times the survey's median step is a break: a line end, a gap in
#: the record, a resurfacing. No relative-motion constraint spans it.
MOTION_BREAK_FACTOR = 4.0


def motion_constraints(priors: "Priors", sigma_m: float, heading_sigma: float | None = None, time=None,
                       lines=None, break_factor: float = MOTION_BREAK_FACTOR) -> Motion:
    """Relative-motion constraints between consecutive frames of a navigation.

    Parameters
    ----------
    priors : Priors
        The recorded navigation (frames in survey order).
    sigma_m : float
        Standard deviation of the position increment over the survey's median
        step, m; a longer step's grows as the square root of its length (in
        time where ``time`` is given, else in distance), as a random walk's does.
    heading_sigma : float, optional
        Of a heading increment over the median step, radians (grows likewise);
        None: no heading increments.
    time : array_like, shape (N,), optional
        Frame times, s (breaks at time gaps).
    lines : array_like, shape (N,), optional
        Survey line of each frame; no constraint across a change of line.
    break_factor : float
        Steps longer than this many median steps are breaks.

    Returns
    -------
    Motion

    Raises
    ------
    OptionError
        A sigma <= 0, or arrays of the wrong length.
    """
    for name, value in (("sigma_m", sigma_m), ("heading_sigma", heading_sigma), ("break_factor", break_factor)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise OptionError(name, f"must be a positive number, got {value!r}")
    pose = priors.pose_array()
    n = len(pose)
    i = np.arange(max(n - 1, 0))
    j = i + 1
    dist = np.hypot(pose[j, 0] - pose[i, 0], pose[j, 1] - pose[i, 1])
    keep = np.ones(len(i), bool)
    length = dist
    if time is not None:
        t = np.asarray(time, dtype=float).ravel()
        if len(t) != n:
            raise OptionError("time", f"{len(t)} values for {n} frames")
        dt = t[j] - t[i]
        good = np.isfinite(dt) & (dt > 0)
        if good.any():
            length = np.where(good, dt, np.inf)
        keep &= good | ~good.any()
    finite = np.isfinite(length) & (length > 0)
    unit = float(np.median(length[finite])) if finite.any() else 1.0
    keep &= np.isfinite(length) & (length <= break_factor * unit)
    # distance breaks too (a resurfacing with a continuous clock moves far)
    dunit = float(np.median(dist)) if len(dist) else 1.0
    keep &= dist <= break_factor * max(dunit, 1e-9)
    if lines is not None:
        lines = np.asarray(lines).ravel()
        if len(lines) != n:
            raise OptionError("lines", f"{len(lines)} values for {n} frames")
        keep &= lines[j] == lines[i]
    i, j = i[keep], j[keep]
    grow = np.sqrt(np.maximum(np.where(np.isfinite(length[keep]), length[keep], unit) / max(unit, 1e-12), 1e-6))
    return Motion(np.column_stack([i, j]).astype(np.int64), pose[j, 0] - pose[i, 0], pose[j, 1] - pose[i, 1],
                  wrap_angle(pose[j, 3] - pose[i, 3]), sigma_m * grow,
                  None if heading_sigma is None else heading_sigma * grow)


@dataclass
class Alignment:
    """The result of :func:`align_poses`.

    Attributes
    ----------
    x, y, altitude, heading, pitch, roll : ndarray, shape (N,)
        Optimised poses of the navigation reference point; heading in [0, 2 pi).
        Over a terrain (:func:`align_poses` ``terrain``) ``altitude`` holds the
        reference point's elevation (m, positive up).
    cost_before, cost_after : float
        The robust cost (half the sum of the loss of the squared, sigma-scaled
        residuals) at the navigation and at the solution, same loss and scale.
    terms_before, terms_after : dict of str -> float
        The same split by term: ``matches``, ``position`` (navigation x, y),
        ``heading``, ``attitude`` (pitch and roll), ``altitude``, ``fixes``,
        ``fiducials``, ``motion`` (relative-motion increments), and ``slope``
        (the seafloor slopes' priors) when they are solved for.
    pair_rms_before, pair_rms_after : ndarray, shape (P,)
        RMS over each pair's points of the seafloor distance between their two
        projections, m (NaN for a pair without points).
    pair_weight : ndarray, shape (P,)
        Mean robust weight of each pair's points at the solution, in [0, 1]:
        near 1 for a pair that agrees with the solution, near 0 for an outlier.
    match_sigma : ndarray, shape (P,)
        The sigma of each pair's correspondence residuals, m.
    iterations : int
        Linearisations (Jacobian evaluations) made.
    converged : bool
        Whether the step or the cost change fell below tolerance before
        ``max_iterations``.
    message : str
        Why the iterations stopped.
    slope : ndarray, shape (N, 2), or None
        Each frame's solved seafloor slope (rise per metre east, north), when
        solved for (``slope_sigma``).
    """

    x: np.ndarray
    y: np.ndarray
    altitude: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    cost_before: float
    cost_after: float
    terms_before: dict
    terms_after: dict
    pair_rms_before: np.ndarray
    pair_rms_after: np.ndarray
    pair_weight: np.ndarray
    match_sigma: np.ndarray
    iterations: int
    converged: bool
    message: str = ""
    history: list = field(default_factory=list, repr=False)
    slope: np.ndarray | None = None

    def pose_array(self) -> np.ndarray:
        """The poses as one array, shape (N, 6), in :data:`PARAMETERS` order."""
        return np.column_stack([getattr(self, name) for name in PARAMETERS])

    def outliers(self, threshold: float = 0.5) -> np.ndarray:
        """Indices of the pairs whose :attr:`pair_weight` is below ``threshold``."""
        return np.flatnonzero(self.pair_weight < threshold)


# ---------------------------------------------------------------- projection and its derivatives

def _rotation_derivatives(heading, pitch, roll):
    """R_nb and its derivatives with respect to heading, pitch and roll, each (N, 3, 3)."""
    R = rotation_body_to_ned(heading, pitch, roll)
    ch, sh, cp, sp_ = np.cos(heading), np.sin(heading), np.cos(pitch), np.sin(pitch)
    n = len(R)
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = ch, -sh, sh, ch, 1.0
    Ry = np.zeros((n, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cp, sp_, 1.0, -sp_, cp
    Rx = np.swapaxes(Ry, -1, -2) @ np.swapaxes(Rz, -1, -2) @ R
    # With [e]x the cross-product matrix of axis e: dRz = [z]x Rz, dRy = Ry [y]x, dRx = Rx [x]x.
    ex = np.array([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    ey = np.array([[0.0, 0, 1], [0, 0, 0], [-1, 0, 0]])
    ez = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 0]])
    return R, (ez @ R, Rz @ Ry @ ey @ Rx, R @ ex)


def ground_points(camera: Camera, poses, frame, uv, jacobian: bool = False, terrain=None):
    """Seafloor points of pixels, and optionally their derivatives with respect to the pose.

    Parameters
    ----------
    camera : Camera
    poses : ndarray, shape (N, 6) or (N, 8)
        Poses in :data:`PARAMETERS` order (radians); with eight columns, the
        last two are each frame's seafloor slopes (:data:`SLOPES`): the ground
        under the frame is then the plane through the point ``altitude`` below
        the camera centre rising by ``slope_east`` per metre east and
        ``slope_north`` per metre north, instead of the level plane.
    frame : ndarray of int, shape (K,)
        The frame each pixel is in.
    uv : ndarray, shape (K, 2)
        Raster pixel coordinates.
    jacobian : bool
        Also return the derivatives.
    terrain : lsgis.core.relief.TerrainModel, optional
        The seafloor's shape (elevation, m, positive up; anything with
        ``height(x, y)`` and ``intersect(origins, directions)`` in map axes).
        Then ``poses[:, 2]`` is the reference point's elevation (m, positive
        up, the terrain's datum), not its altitude, and each pixel lands
        where its ray from the camera centre first meets the terrain. The
        derivatives are the implicit function's: with ``F = z_c + t d_up -
        h(x_c + t d_e, y_c + t d_n)`` zero at the hit, ``dt = -F_theta / F_t``
        needs only the terrain's gradient at the hit (its tangent plane
        there), so they cost one gradient per point and no extra ray casts.
        Poses of six columns only (the terrain replaces the slopes).

    Returns
    -------
    ground : ndarray, shape (K, 2)
        Easting, northing, m: the same as ``apply_homography(inv(H_i), uv)``
        with ``H_i = frame_homography(camera, *poses[i])`` (without ``terrain``).
    d_ground : ndarray, shape (K, 2, 6) (or (K, 2, 8) with slopes), only if ``jacobian``
        d(easting, northing) / d(pose parameters of the pixel's own frame).

    Examples
    --------
    >>> cam = Camera(576, 384, 700.0, 700.0)
    >>> g = ground_points(cam, np.array([[0.0, 0, 10, 0, 0, 0]]), np.array([0]), np.array([[288.0, 0.0]]))
    >>> np.round(g, 6) + 0.0   # image top edge, 192 px of 700 at 10 m: north of the camera
    array([[0.      , 2.742857]])
    """
    poses = np.asarray(poses, dtype=float)
    frame = np.asarray(frame, dtype=np.int64)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    R, dR = _rotation_derivatives(poses[:, 3], poses[:, 4], poses[:, 5])
    lever = np.asarray(camera.lever_arm, dtype=float)
    C = R_BC @ np.linalg.inv(camera.K)     # pixel (u, v, 1) -> ray in the body frame

    # The ray of a pixel in NED is M (u, v, 1), M = R_nb R_bc K^-1 per frame;
    # the camera centre is the reference point plus R_nb l. Per-frame values
    # are gathered for the points in one fancy index each (rows of 12).
    def per_frame(Rm, with_position):
        M = (Rm @ C).reshape(-1, 9)
        d = Rm @ lever
        if with_position:     # camera centre (easting, northing, altitude)
            d = np.column_stack([poses[:, 0] + d[:, 1], poses[:, 1] + d[:, 0], poses[:, 2] - d[:, 2]])
        else:                 # its derivative, same order
            d = np.column_stack([d[:, 1], d[:, 0], -d[:, 2]])
        return np.concatenate([M, d], axis=1)[frame]

    u, v = uv[:, 0], uv[:, 1]
    slope = poses[frame, NP:NP + 2] if poses.shape[1] > NP else None

    def rays(m):
        return (m[:, 0] * u + m[:, 1] * v + m[:, 2], m[:, 3] * u + m[:, 4] * v + m[:, 5],
                m[:, 6] * u + m[:, 7] * v + m[:, 8])

    m = per_frame(R, True)
    rn, re, rd = rays(m)
    if terrain is not None:
        return _terrain_points(terrain, m, (rn, re, rd), dR, per_frame, rays, jacobian)
    # The ray (n, e, d) t from the centre meets the plane where t (d + s_e e + s_n n) = h
    # (a level seafloor: s = 0, t = h / d).
    depth = rd if slope is None else rd + slope[:, 0] * re + slope[:, 1] * rn
    inv_d = 1.0 / depth
    tn, te = rn * inv_d, re * inv_d
    h = m[:, 11]
    ground = np.column_stack([m[:, 9] + h * te, m[:, 10] + h * tn])
    if not jacobian:
        return ground
    J = np.zeros((len(uv), 2, poses.shape[1]))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    J[:, 0, 2] = te
    J[:, 1, 2] = tn
    for col, dRa in zip((3, 4, 5), dR):
        dm = per_frame(dRa, False)
        dn, de, dd = rays(dm)
        if slope is not None:
            dd = dd + slope[:, 0] * de + slope[:, 1] * dn
        # d(east) = d(xc) + d(hc) te + hc d(te), d(te) = (de - te dd) / rd; likewise north.
        J[:, 0, col] = dm[:, 9] + dm[:, 11] * te + h * (de - te * dd) * inv_d
        J[:, 1, col] = dm[:, 10] + dm[:, 11] * tn + h * (dn - tn * dd) * inv_d
    if slope is not None:       # d(h te) / d s_e = -h te te, and likewise
        J[:, 0, NP], J[:, 0, NP + 1] = -h * te * te, -h * te * tn
        J[:, 1, NP], J[:, 1, NP + 1] = -h * tn * te, -h * tn * tn
    return ground, J


def _terrain_points(terrain, m, ray, dR, per_frame, rays, jacobian):
    """:func:`ground_points` over a terrain model: ``m`` the points' frames' (ray matrix, centre) rows."""
    rn, re, rd = ray
    centre = m[:, 9:12]                                       # easting, northing, elevation of the camera
    t = terrain.intersect(centre, np.column_stack([re, rn, -rd]))
    ground = np.column_stack([centre[:, 0] + t * re, centre[:, 1] + t * rn])
    if not jacobian:
        return ground
    hx, hy = terrain_gradient(terrain, ground[:, 0], ground[:, 1])
    # F = zc - t rd - h(xc + t re, yc + t rn) = 0 at the hit; -dF/dt = rd + hx re + hy rn (the
    # slope model's denominator, with the tangent plane's slopes), and dt = dF/dtheta / (-dF/dt).
    inv_d = 1.0 / (rd + hx * re + hy * rn)
    J = np.zeros((len(t), 2, NP))
    J[:, 0, 0], J[:, 1, 0] = 1.0 - hx * re * inv_d, -hx * rn * inv_d          # x: dF = -hx
    J[:, 0, 1], J[:, 1, 1] = -hy * re * inv_d, 1.0 - hy * rn * inv_d          # y: dF = -hy
    J[:, 0, 2], J[:, 1, 2] = re * inv_d, rn * inv_d                          # elevation: dF = 1
    for col, dRa in zip((3, 4, 5), dR):
        dm = per_frame(dRa, False)
        dn, de, dd = rays(dm)
        dt = (dm[:, 11] - t * dd - hx * (dm[:, 9] + t * de) - hy * (dm[:, 10] + t * dn)) * inv_d
        J[:, 0, col] = dm[:, 9] + dt * re + t * de
        J[:, 1, col] = dm[:, 10] + dt * rn + t * dn
    return ground, J


def terrain_gradient(terrain, x, y):
    """The terrain's rise per metre east and north at map points: central differences over one cell."""
    e = 0.5 * float(getattr(terrain, "cell", 0.02))
    x, y = np.asarray(x, float), np.asarray(y, float)
    h = terrain.height(np.concatenate([x + e, x - e, x, x]), np.concatenate([y, y, y + e, y - e])).reshape(4, -1)
    return (h[0] - h[1]) / (2.0 * e), (h[2] - h[3]) / (2.0 * e)


def wrap_angle(a):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


# ---------------------------------------------------------------- the problem

#: Over a terrain, a frame's height above the ground is taken as at least this (m) for its match sigma.
_MIN_HEIGHT_M = 0.1


class _Problem:
    """Residuals, Jacobian and normal equations of one alignment problem.

    Residuals are stacked in this order, each already divided by its sigma:
    matches (K x 2, point-major), position (N x 2), heading (N, if a prior),
    pitch and roll (N x 2), altitude (N), then with slopes their priors (N
    each), fixes (F x 2), fiducials (M x 2), motion, and with slopes their
    steps between neighbours (S x 2). Parameters are frame-major:
    ``theta[k i + j]`` is parameter j of frame i, ``k`` 6 (the pose) or 8
    (the pose, then the seafloor's :data:`SLOPES`). With a ``terrain`` the
    pose's third parameter is the reference point's elevation and ground
    points are the rays' hits on it (:func:`ground_points`).
    """

    def __init__(self, camera, priors, matches, fixes, fiducials, match_sigma_px, robust_unit="point",
                 motion=None, slope_sigma=None, slope_step_sigma=None, terrain=None):
        self.camera = camera
        self.terrain = terrain
        self.motion = motion if motion is not None and len(motion) else None
        self.robust_unit = robust_unit
        pose = priors.pose_array()
        self.n = len(pose)
        # Per frame: the six pose parameters, then (with slopes) the local seafloor's two.
        self.k = NP if slope_sigma is None else NP + len(SLOPES)
        self.prior = np.column_stack([pose, np.zeros((self.n, self.k - NP))])
        # Neighbours whose slopes are held alike: consecutive frames see nearly the same seafloor
        # (the relative motion's steps where there are some: none across a break in the record).
        steps = (self.motion.pairs if self.motion is not None
                 else np.column_stack([np.arange(self.n - 1), np.arange(1, self.n)]))
        self.slope_pairs = (steps if self.k > NP and slope_step_sigma is not None
                            else np.zeros((0, 2), np.int64))
        self.slope_step_sigma = slope_step_sigma
        # Pairs with a block off the diagonal: the matches' pairs, the motion's, the slopes'.
        self.block_pairs = np.concatenate([matches.pairs.reshape(-1, 2)]
                                          + ([] if self.motion is None else [self.motion.pairs])
                                          + [self.slope_pairs]).astype(np.int64)
        self.matches = matches
        self.pa = matches.pairs[matches.pair_of_point, 0]
        self.pb = matches.pairs[matches.pair_of_point, 1]
        gsd = np.sqrt(camera.fx * camera.fy)
        # The ground sampling distance scales with the height above the ground: the altitude, or
        # over a terrain the elevation less the terrain's under the vehicle.
        height = self.prior[:, 2] if terrain is None else np.maximum(
            self.prior[:, 2] - terrain.height(self.prior[:, 0], self.prior[:, 1]), _MIN_HEIGHT_M)
        self.match_sigma = match_sigma_px * 0.5 * (height[matches.pairs[:, 0]] + height[matches.pairs[:, 1]]) / gsd
        self.point_sigma = self.match_sigma[matches.pair_of_point]
        self.heading_sigma = priors.heading_sigma
        prior_sig = [priors.nav_sigma, priors.nav_sigma, priors.altitude_sigma,
                     priors.heading_sigma if priors.heading_sigma is not None else np.inf,
                     priors.attitude_sigma, priors.attitude_sigma] + [slope_sigma] * (self.k - NP)
        weight = np.tile(1.0 / np.asarray(prior_sig, dtype=float), (self.n, 1))   # 0 for no heading prior
        if priors.position_sigma is not None:
            weight[:, :2] = (1.0 / np.asarray(priors.position_sigma, dtype=float))[:, None]
        self.prior_weight = weight    # (N, 6)
        self.fixes = fixes
        self.fiducials = fiducials
        self.n_points = len(self.pa)

    # -- the pieces

    def prior_residuals(self, poses):
        diff = poses - self.prior
        diff[:, 3] = wrap_angle(diff[:, 3])
        return diff * self.prior_weight

    def match_residuals(self, poses, jacobian=False):
        m = self.matches
        if not jacobian:
            ga = ground_points(self.camera, poses, self.pa, m.points_a, terrain=self.terrain)
            gb = ground_points(self.camera, poses, self.pb, m.points_b, terrain=self.terrain)
            return (ga - gb) / self.point_sigma[:, None]
        ga, Ja = ground_points(self.camera, poses, self.pa, m.points_a, jacobian=True, terrain=self.terrain)
        gb, Jb = ground_points(self.camera, poses, self.pb, m.points_b, jacobian=True, terrain=self.terrain)
        s = 1.0 / self.point_sigma
        return (ga - gb) * s[:, None], Ja * s[:, None, None], -Jb * s[:, None, None]

    def slope_step_residuals(self, poses):
        """(S, 2) slope differences of neighbouring frames over their sigma."""
        a, b = self.slope_pairs[:, 0], self.slope_pairs[:, 1]
        return (poses[b, NP:] - poses[a, NP:]) / self.slope_step_sigma

    def fix_residuals(self, poses):
        f = self.fixes
        return (poses[f.frame, :2] - np.column_stack([f.x, f.y])) / f.sigma[:, None]

    def motion_residuals(self, poses):
        """(M, 2) position and, with heading increments, (M,) heading residuals of the motion, sigma units."""
        m = self.motion
        a, b = m.pairs[:, 0], m.pairs[:, 1]
        r = np.column_stack([poses[b, 0] - poses[a, 0] - m.dx, poses[b, 1] - poses[a, 1] - m.dy]) / m.sigma[:, None]
        h = None
        if m.heading_sigma is not None:
            h = wrap_angle(poses[b, 3] - poses[a, 3] - m.dheading) / m.heading_sigma
        return r, h

    def fiducial_residuals(self, poses, jacobian=False):
        f = self.fiducials
        out = ground_points(self.camera, poses, f.frame, np.column_stack([f.u, f.v]), jacobian=jacobian,
                            terrain=self.terrain)
        g = out[0] if jacobian else out
        r = (g - np.column_stack([f.x, f.y])) / f.sigma[:, None]
        return (r, out[1] / f.sigma[:, None, None]) if jacobian else r

    def pair_misfit(self, poses):
        """Per pair, the mean squared residual (sigma units) left after the best 2-D similarity.

        Fits ``ground_a = k ground_b + t`` (k complex: rotation and scale) to
        each pair's seafloor points by least squares, with a degrees-of-freedom
        correction; NaN for pairs of fewer than three points. A pair of true
        correspondences is a near-similarity even where the navigation is
        metres off (the pose errors move and turn it, tilt errors distort it
        by millimetres); random correspondences leave metres.
        """
        m = self.matches
        P = len(m.pairs)
        ga = ground_points(self.camera, poses, self.pa, m.points_a, terrain=self.terrain)
        gb = ground_points(self.camera, poses, self.pb, m.points_b, terrain=self.terrain)
        a = (ga[:, 0] + 1j * ga[:, 1]) / self.point_sigma
        b = (gb[:, 0] + 1j * gb[:, 1]) / self.point_sigma
        pop = m.pair_of_point
        count = np.bincount(pop, minlength=P).astype(float)
        safe = np.maximum(count, 1.0)

        def psum(v):
            return np.bincount(pop, weights=v.real, minlength=P) + 1j * np.bincount(pop, weights=v.imag, minlength=P)

        a = a - (psum(a) / safe)[pop]
        b = b - (psum(b) / safe)[pop]
        bb = np.bincount(pop, weights=np.abs(b) ** 2, minlength=P)
        k = psum(np.conj(b) * a) / np.where(bb > 0, bb, 1.0)
        res = np.bincount(pop, weights=np.abs(a - k[pop] * b) ** 2, minlength=P)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count >= 3, res / np.maximum(count - 2.0, 1.0), np.nan)

    # -- costs

    def loss_z(self, z):
        """What the robust loss sees for each point: its own ``z``, or its pair's mean.

        With ``robust_unit="pair"`` the loss is ``n_p rho(mean z)`` for a pair
        of ``n_p`` points, so a pair is kept or discounted as a whole; its
        IRLS weight ``rho'(mean z)`` is then the same for all its points.
        """
        if self.robust_unit == "point" or not self.n_points:
            return z
        pop = self.matches.pair_of_point
        count = np.bincount(pop, minlength=len(self.matches.pairs))
        return (np.bincount(pop, weights=z, minlength=len(count)) / np.maximum(count, 1))[pop]

    def point_z(self, poses):
        """Squared norm of each correspondence point's 2-D residual, sigma units, shape (K,)."""
        r = self.match_residuals(poses)
        return np.einsum("ki,ki->k", r, r)

    def terms(self, poses, rho, scale, z=None):
        """Cost by term (half sums; matches through the robust loss at ``scale`` sigma).

        ``z``: :meth:`point_z` at ``poses``, if already known.
        """
        out = {}
        z = self.point_z(poses) if z is None else z
        out["matches"] = 0.5 * scale ** 2 * float(np.sum(rho(self.loss_z(z) / scale ** 2)[0]))
        pr = self.prior_residuals(poses) ** 2
        out["position"] = 0.5 * float(pr[:, :2].sum())
        out["heading"] = 0.5 * float(pr[:, 3].sum())
        out["attitude"] = 0.5 * float(pr[:, 4:].sum())
        out["altitude"] = 0.5 * float(pr[:, 2].sum())
        if self.k > NP:
            out["slope"] = 0.5 * float(pr[:, NP:].sum()) + (
                0.5 * float(np.sum(self.slope_step_residuals(poses) ** 2)) if len(self.slope_pairs) else 0.0)
        out["fixes"] = 0.5 * float(np.sum(self.fix_residuals(poses) ** 2)) if self.fixes is not None else 0.0
        out["fiducials"] = (0.5 * float(np.sum(self.fiducial_residuals(poses) ** 2))
                            if self.fiducials is not None else 0.0)
        out["motion"] = 0.0
        if self.motion is not None:
            r, h = self.motion_residuals(poses)
            out["motion"] = 0.5 * float(np.sum(r ** 2) + (np.sum(h ** 2) if h is not None else 0.0))
        return out

    # -- the stacked residual vector and its Jacobian (for checks and for scipy)

    def residuals(self, theta):
        poses = theta.reshape(-1, self.k)
        parts = [self.match_residuals(poses).ravel()]
        pr = self.prior_residuals(poses)
        cols = ([0, 1, 3, 4, 5, 2] if self.heading_sigma is not None else [0, 1, 4, 5, 2]) + list(range(NP, self.k))
        parts += [pr[:, cols[:2]].ravel()] + [pr[:, c] for c in cols[2:]]
        if self.fixes is not None:
            parts.append(self.fix_residuals(poses).ravel())
        if self.fiducials is not None:
            parts.append(self.fiducial_residuals(poses).ravel())
        if self.motion is not None:
            r, h = self.motion_residuals(poses)
            parts.append(r.ravel())
            if h is not None:
                parts.append(h)
        if len(self.slope_pairs):
            parts.append(self.slope_step_residuals(poses).ravel())
        return np.concatenate(parts)

    def jacobian(self, theta):
        """The sparse Jacobian of :meth:`residuals`, CSR."""
        NK = self.k
        poses = theta.reshape(-1, NK)
        n, k = self.n, self.n_points
        rows, cols, vals = [], [], []
        row0 = 0
        if k:
            _, Ja, Jb = self.match_residuals(poses, jacobian=True)
            r = row0 + 2 * np.arange(k)[:, None, None] + np.arange(2)[None, :, None]
            r = np.broadcast_to(r, (k, 2, NK))
            for frames, J in ((self.pa, Ja), (self.pb, Jb)):
                c = np.broadcast_to(NK * frames[:, None, None] + np.arange(NK)[None, None, :], (k, 2, NK))
                rows.append(r.ravel()), cols.append(c.ravel()), vals.append(J.ravel())
        row0 += 2 * k
        order = ([0, 1, 3, 4, 5, 2] if self.heading_sigma is not None else [0, 1, 4, 5, 2]) + list(range(NP, NK))
        # position: (N, 2) frame-major, then one block of N per other parameter
        idx = np.arange(n)
        rows.append(row0 + 2 * idx[:, None] + np.arange(2)), cols.append(NK * idx[:, None] + np.arange(2))
        vals.append(self.prior_weight[:, :2])
        row0 += 2 * n
        for p in order[2:]:
            rows.append(row0 + idx), cols.append(NK * idx + p), vals.append(self.prior_weight[:, p])
            row0 += n
        if self.fixes is not None:
            f = self.fixes
            nf = len(f.frame)
            rows.append(row0 + 2 * np.arange(nf)[:, None] + np.arange(2))
            cols.append(NK * f.frame[:, None] + np.arange(2))
            vals.append(np.broadcast_to(1.0 / f.sigma[:, None], (nf, 2)))
            row0 += 2 * nf
        if self.fiducials is not None:
            f = self.fiducials
            nm = len(f.frame)
            _, J = self.fiducial_residuals(poses, jacobian=True)
            r = np.broadcast_to(row0 + 2 * np.arange(nm)[:, None, None] + np.arange(2)[None, :, None], (nm, 2, NK))
            c = np.broadcast_to(NK * f.frame[:, None, None] + np.arange(NK)[None, None, :], (nm, 2, NK))
            rows.append(r), cols.append(c), vals.append(J)
            row0 += 2 * nm
        if self.motion is not None:
            m = self.motion
            nm = len(m)
            a, b = m.pairs[:, 0], m.pairs[:, 1]
            s = 1.0 / m.sigma
            for axis in range(2):
                r = row0 + 2 * np.arange(nm) + axis
                rows += [r, r]
                cols += [NK * b + axis, NK * a + axis]
                vals += [s, -s]
            row0 += 2 * nm
            if m.heading_sigma is not None:
                r = row0 + np.arange(nm)
                rows += [r, r]
                cols += [NK * b + 3, NK * a + 3]
                vals += [1.0 / m.heading_sigma, -1.0 / m.heading_sigma]
                row0 += nm
        if len(self.slope_pairs):
            a, b = self.slope_pairs[:, 0], self.slope_pairs[:, 1]
            ns, s = len(a), 1.0 / self.slope_step_sigma
            for axis in range(NK - NP):
                r = row0 + (NK - NP) * np.arange(ns) + axis
                rows += [r, r]
                cols += [NK * b + NP + axis, NK * a + NP + axis]
                vals += [np.full(ns, s), np.full(ns, -s)]
            row0 += (NK - NP) * ns
        rows = np.concatenate([np.ravel(a) for a in rows])
        cols = np.concatenate([np.ravel(a) for a in cols])
        vals = np.concatenate([np.ravel(a) for a in vals])
        return sp.csr_matrix((vals, (rows, cols)), shape=(row0, NK * n))

    def sparsity(self):
        """The Jacobian's sparsity pattern (for scipy's finite differences)."""
        J = self.jacobian(np.ravel(self.prior))
        J.data[:] = 1.0
        return J

    # -- normal equations, block-wise

    def _indicators(self):
        """Sparse sums over points: per frame a, per frame b, per pair (built once)."""
        if not hasattr(self, "_sum_a"):
            k, ones, idx = self.n_points, np.ones(self.n_points), np.arange(self.n_points)
            self._sum_a = sp.csr_matrix((ones, (self.pa, idx)), shape=(self.n, k))
            self._sum_b = sp.csr_matrix((ones, (self.pb, idx)), shape=(self.n, k))
            self._sum_pair = sp.csr_matrix((ones, (self.matches.pair_of_point, idx)),
                                           shape=(len(self.matches.pairs), k))
        return self._sum_a, self._sum_b, self._sum_pair

    def normal_blocks(self, poses, weight):
        """Blocks of the Gauss-Newton normal equations ``A = J' W J``, ``g = J' W r``.

        Parameters
        ----------
        weight : ndarray, shape (K,)
            The robust loss's ``rho'`` of each correspondence point: the IRLS
            weight. (Adding the loss's second-order term, as scipy's
            least_squares does after Triggs et al. 2000, was measured: it
            needs three times the iterations here, most steps rejected.)

        Returns
        -------
        diag : ndarray, shape (N, k, k)
            The frames' blocks.
        off : ndarray, shape (P, k, k)
            Each pair's (a, b) block.
        grad : ndarray, shape (k N,)
        """
        n, NK = self.n, self.k
        diag = np.zeros((n, NK, NK))
        grad = np.zeros((n, NK))
        diag[:, np.arange(NK), np.arange(NK)] += self.prior_weight ** 2
        grad += self.prior_residuals(poses) * self.prior_weight
        if self.fixes is not None:
            f = self.fixes
            r = self.fix_residuals(poses)
            s = 1.0 / f.sigma
            np.add.at(diag, (f.frame, 0, 0), s ** 2)
            np.add.at(diag, (f.frame, 1, 1), s ** 2)
            np.add.at(grad[:, 0], f.frame, r[:, 0] * s)
            np.add.at(grad[:, 1], f.frame, r[:, 1] * s)
        if self.fiducials is not None:
            r, J = self.fiducial_residuals(poses, jacobian=True)
            np.add.at(diag, self.fiducials.frame, np.matmul(np.swapaxes(J, 1, 2), J))
            np.add.at(grad, self.fiducials.frame, np.einsum("kri,kr->ki", J, r))
        off = np.zeros((len(self.matches.pairs), NK, NK))
        if self.n_points:
            sum_a, sum_b, sum_pair = self._indicators()
            r, Ja, Jb = self.match_residuals(poses, jacobian=True)
            WJa, WJb = Ja * weight[:, None, None], Jb * weight[:, None, None]
            JaT, JbT = np.swapaxes(Ja, 1, 2), np.swapaxes(Jb, 1, 2)
            k = self.n_points
            diag += (sum_a @ np.matmul(JaT, WJa).reshape(k, -1) + sum_b @ np.matmul(JbT, WJb).reshape(k, -1)
                     ).reshape(n, NK, NK)
            wr = r * weight[:, None]
            grad += sum_a @ np.matmul(JaT, wr[:, :, None])[:, :, 0] + sum_b @ np.matmul(JbT, wr[:, :, None])[:, :, 0]
            off = (sum_pair @ np.matmul(JaT, WJb).reshape(k, -1)).reshape(-1, NK, NK)
        if self.motion is not None:
            # Each increment residual is (p_b - p_a - d) / s on one parameter:
            # +1/s^2 on both diagonals, -1/s^2 off it, gradient -+ r/s.
            m = self.motion
            a, b = m.pairs[:, 0], m.pairs[:, 1]
            r, h = self.motion_residuals(poses)
            moff = np.zeros((len(m), NK, NK))
            params = [(0, r[:, 0], m.sigma), (1, r[:, 1], m.sigma)]
            if h is not None:
                params.append((3, h, m.heading_sigma))
            for col, res, sig in params:
                w = 1.0 / sig ** 2
                np.add.at(diag[:, col, col], a, w)
                np.add.at(diag[:, col, col], b, w)
                moff[:, col, col] = -w
                np.add.at(grad[:, col], a, -res / sig)
                np.add.at(grad[:, col], b, res / sig)
            off = np.concatenate([off, moff])
        if len(self.slope_pairs):
            # Like the motion's increments, on the slope parameters.
            a, b = self.slope_pairs[:, 0], self.slope_pairs[:, 1]
            r = self.slope_step_residuals(poses)
            w = 1.0 / self.slope_step_sigma ** 2
            soff = np.zeros((len(a), NK, NK))
            for axis in range(NK - NP):
                col = NP + axis
                np.add.at(diag[:, col, col], a, w)
                np.add.at(diag[:, col, col], b, w)
                soff[:, col, col] = -w
                np.add.at(grad[:, col], a, -r[:, axis] / self.slope_step_sigma)
                np.add.at(grad[:, col], b, r[:, axis] / self.slope_step_sigma)
            off = np.concatenate([off, soff])
        return diag, off, grad.ravel()

    def normal_equations(self, poses, weight):
        """``(A, g)``: the normal matrix (CSC) and gradient of :meth:`normal_blocks`."""
        diag, off, grad = self.normal_blocks(poses, weight)
        return _Pattern(self.n, self.block_pairs, self.k).matrix(diag, off), grad


class _Pattern:
    """The fixed sparsity pattern of the normal matrix: ``block`` x ``block`` blocks at (i, i), (a, b), (b, a).

    Built once; :meth:`values` then fills the CSC data array of new blocks
    with one ``bincount`` (duplicate pairs summed).
    """

    def __init__(self, n, pairs, block=NP):
        self.size = size = block * n
        brow = np.concatenate([np.arange(n), pairs[:, 0], pairs[:, 1]])
        bcol = np.concatenate([np.arange(n), pairs[:, 1], pairs[:, 0]])
        i = np.arange(block)
        rows = (block * brow[:, None, None] + i[None, :, None]).repeat(block, axis=2).ravel()
        cols = (block * bcol[:, None, None] + i[None, None, :]).repeat(block, axis=1).ravel()
        keys, self.inverse = np.unique(cols * size + rows, return_inverse=True)
        index = np.int32 if size < 2 ** 31 and len(keys) < 2 ** 31 else np.int64   # SuperLU's own type
        self.indices = (keys % size).astype(index)
        self.columns = (keys // size).astype(index)
        self.indptr = np.searchsorted(self.columns, np.arange(size + 1)).astype(index)
        self.inverse = self.inverse.astype(index)
        self.diagonal = np.flatnonzero(self.indices == self.columns)

    def values(self, diag, off):
        """CSC data of the matrix with these blocks."""
        vals = np.concatenate([diag.ravel(), off.ravel(), np.swapaxes(off, 1, 2).ravel()])
        return np.bincount(self.inverse, weights=vals, minlength=len(self.indices))

    def csc(self, data):
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.size, self.size))

    def matrix(self, diag, off):
        return self.csc(self.values(diag, off))


# ---------------------------------------------------------------- the solver

#: Graduated non-convexity: the loss scale starts at this percentile of the
#: correspondence residuals at the navigation and shrinks by _GNC_SHRINK a step.
_GNC_PERCENTILE = 50.0
_GNC_SHRINK = 0.25
#: Step doublings tried after each accepted step.
_MAX_EXTRAPOLATIONS = 3
#: SuperLU's supernode relaxation and panel size. Its default relaxation (10)
#: factors the 120,000-unknown normal matrix of 20,000 frames in 6.5 s; up to
#: the pose block size (6) it takes 0.55 s, the same factor (measured, scipy
#: 1.17; the fill and the residual are identical).
_SUPERLU_RELAX = NP
_SUPERLU_PANEL = 10


def align_poses(camera: Camera, priors: Priors, matches: Matches, fixes: Fixes | None = None,
                fiducials: Fiducials | None = None, motion: Motion | None = None, *, match_sigma_px: float = 1.0,
                loss: str = "cauchy",
                loss_scale: float = 3.0, robust_unit: str = "point", max_iterations: int = 50,
                tolerance: float = 1e-6, slope_sigma: float | None = None, slope_step_sigma: float | None = None,
                terrain=None, progress=None) -> Alignment:
    """Globally align frame poses (seed section 3.2.3).

    Minimises half the sum of squared, sigma-scaled residuals of
    (a) the correspondences, through the robust ``loss``: for point k of pair
    (a, b), ``ground_a(points_a[k]) - ground_b(points_b[k])`` over
    ``match_sigma_px`` times the nadir ground sampling distance at the mean
    prior altitude of the two frames; the loss applies to each point's squared
    2-D residual norm, with a scale of ``loss_scale`` sigma;
    (b) the navigation positions, (c) the heading (wrapped), pitch, roll and
    altitude, against ``priors``; (d) the ``fixes``; (e) the ``fiducials``.

    The solver is Levenberg-Marquardt on the normal equations, assembled from
    the analytic 6 x 6 pose blocks and factorised with SuperLU; the robust
    loss enters as iteratively reweighted least squares. Its scale starts
    wide (the median correspondence residual at the navigation, so that a
    correspondence metres off at the start still pulls) and shrinks to
    ``loss_scale`` in a few iterations (graduated non-convexity); meanwhile a
    pair that no 2-D similarity explains (see ``_Problem.pair_misfit``) is
    held back. From there on the loss alone weighs the points: a wrong pair
    ends with almost no weight.

    Parameters
    ----------
    camera : Camera
    priors : Priors
        The navigation, one reading per frame (N frames); the starting point.
    matches : Matches
        Correspondences, frame indices into the N frames.
    fixes : Fixes, optional
        Absolute positions of some frames.
    fiducials : Fiducials, optional
        Landmarks of known map coordinates seen in frames.
    motion : Motion, optional
        Relative-motion constraints between consecutive frames
        (:func:`motion_constraints`): (f) each increment against the
        navigation's own, over its sigma.
    match_sigma_px : float
        Sigma of a correspondence, pixels.
    loss : {"cauchy", "huber", "soft_l1", "linear"}
        Robust loss of the correspondences (``linear``: plain least squares).
    loss_scale : float
        Where the loss starts to discount a point, in sigmas.
    robust_unit : {"point", "pair"}
        What the loss discounts: each correspondence on its own (a pair keeps
        its good points when a few are wrong; a pair of random points may
        keep the one it happens to fit), or each pair as a whole, on the mean
        of its points (wrong pairs end with no weight at all, in fewer
        iterations, but one wrong point costs its pair). Measured at 20,000
        frames with 5% of the pairs holding one wrong point: "point" 0.36 m
        largest position error, "pair" 0.90 m.
    max_iterations : int
        Most linearisations; 0 evaluates the navigation only.
    tolerance : float
        Convergence when the relative cost decrease of a step, or its size
        relative to the prior sigmas, falls below this.
    slope_sigma : float, optional
        Model each frame's seafloor as a plane of its own, through the point
        ``altitude`` below the camera centre (what an altimeter measures),
        with two slopes (rise per metre east and north, :data:`SLOPES`)
        solved for with the poses, each held to 0 with this sigma. Over
        relief the level plane of the flat model makes correspondences of a
        sloping or stepped seafloor look like a wrong tilt of the camera, and
        a tilt moves the frame's footprint by altitude times the angle; the
        plane's slope bends the projection without moving the footprint's
        centre, so the attitude stays with its sensor. None: a level seafloor.
    slope_step_sigma : float, optional
        With slopes, hold the slopes of consecutive frames this close (the
        same seafloor seen a step apart; with ``motion``, its steps, so not
        across a break); None: no such constraint.
    terrain : lsgis.core.relief.TerrainModel, optional
        The seafloor's shape: each correspondence's (and fiducial's) ground
        point is where the pixel's ray from the current camera pose meets it
        (:func:`ground_points`). The poses' third parameter is then the
        reference point's elevation (m, positive up, the terrain's datum):
        ``priors.altitude`` holds the elevations (e.g.
        :func:`lsgis.core.survey.vehicle_elevation`, ``-depth``), held with
        ``priors.altitude_sigma``, and so does the result's ``altitude``.
        Not with ``slope_sigma`` (the terrain is the ground's shape).
    progress : callable(fraction, message), optional

    Returns
    -------
    Alignment

    Raises
    ------
    OptionError
        On inconsistent array lengths, frame indices out of range, a pair of a
        frame with itself, non-finite values, a sigma <= 0 or an unknown loss.
    """
    # Long: one solver loop (graduated robust loss around sparse Levenberg-Marquardt)
    # whose state every step reads and writes; split, each piece would take a dozen arrays.
    priors, matches, fixes, fiducials = _validate(priors, matches, fixes, fiducials, match_sigma_px, loss,
                                                  loss_scale, max_iterations, tolerance)
    rho = LOSSES[loss]
    if robust_unit not in ("point", "pair"):
        raise OptionError("robust_unit", f"must be 'point' or 'pair', got {robust_unit!r}")
    motion = _checked_motion(motion, len(priors.x))
    for name, value in (("slope_sigma", slope_sigma), ("slope_step_sigma", slope_step_sigma)):
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise OptionError(name, f"must be a positive number or None, got {value!r}")
    if terrain is not None and slope_sigma is not None:
        raise OptionError("slope_sigma", "must be None with a `terrain` (the terrain is the seafloor's shape)")
    problem = _Problem(camera, priors, matches, fixes, fiducials, match_sigma_px, robust_unit, motion,
                       slope_sigma, slope_step_sigma, terrain)
    poses = problem.prior.copy()
    final = float(loss_scale)

    def cost(p, scale, z=None):
        return sum(problem.terms(p, rho, scale, z).values())

    def report(fraction, message):
        if progress is not None:
            progress(min(max(fraction, 0.0), 1.0), message)

    terms_before = problem.terms(poses, rho, final)
    rms_before = _pair_rms(problem, poses)
    # Graduated non-convexity: start where most correspondences are still in
    # the loss's quadratic zone, then shrink by `shrink` every accepted step.
    scale, shrink = final, _GNC_SHRINK
    z = problem.point_z(poses)
    if problem.n_points and loss != "linear":
        scale = max(final, float(np.sqrt(np.percentile(z, _GNC_PERCENTILE))))
    # Steps are measured against the prior sigmas (metres vs radians).
    step_unit = np.array([priors.nav_sigma, priors.nav_sigma, priors.altitude_sigma,
                          priors.heading_sigma or math.radians(5.0), priors.attitude_sigma,
                          priors.attitude_sigma] + [slope_sigma] * (problem.k - NP))
    # During the graduated start, a pair that no similarity explains (random
    # correspondences) is held back: it would otherwise drag a frame with few
    # other pairs far enough to lose its true pairs once the scale is small.
    # The final iterations use the loss alone, so the optimum is unchanged.
    held = np.ones(problem.n_points)
    if problem.n_points and loss != "linear":
        misfit = problem.pair_misfit(poses)
        held = np.where(np.isfinite(misfit), rho(np.nan_to_num(misfit) / final ** 2)[1], 1.0)[matches.pair_of_point]
    lam, lam_min, lam_max = 1e-5, 1e-12, 1e8
    current = cost(poses, scale, z)
    history, converged, message, iterations = [], False, "max_iterations reached", 0
    report(0.0, "alignment: starting")
    if max_iterations == 0:
        message = "max_iterations is 0"
    pattern = _Pattern(problem.n, problem.block_pairs, problem.k)
    for it in range(max_iterations):
        iterations = it + 1
        weight = rho(problem.loss_z(z) / scale ** 2)[1]
        if scale > final:
            weight = weight * held
        diag, off, g = problem.normal_blocks(poses, weight)
        if not np.any(g):
            converged, message = True, "gradient is zero"
            break
        data = pattern.values(diag, off)
        d = data[pattern.diagonal]
        # Jacobi scaling: metres and radians, and a column without any
        # constraint (no heading prior, no match) gets a unit diagonal.
        inv = 1.0 / np.sqrt(np.where(d > 0, d, 1.0))
        data *= inv[pattern.indices] * inv[pattern.columns]
        rhs = -g * inv
        while True:
            trial_data = data.copy()
            trial_data[pattern.diagonal] += lam
            lu = spla.splu(pattern.csc(trial_data), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True), relax=_SUPERLU_RELAX, panel_size=_SUPERLU_PANEL)
            step = (lu.solve(rhs) * inv).reshape(-1, problem.k)
            factor_nnz = lu.L.nnz + lu.U.nnz
            del lu, trial_data        # before the next factorisation or assembly: hundreds of MB at 20k frames
            trial = poses + step
            trial_z = problem.point_z(trial)
            new = cost(trial, scale, trial_z)
            if new <= current:
                break
            lam *= 10.0
            if lam > lam_max:
                break
        if lam > lam_max:
            converged, message = True, "no step decreases the cost"
            break
        # IRLS creeps where a point's weight grows as its residual shrinks:
        # try longer steps along the same direction (a residual evaluation
        # each, against a factorisation per iteration).
        for _ in range(_MAX_EXTRAPOLATIONS):
            longer = poses + 2.0 * step
            longer_z = problem.point_z(longer)
            longer_cost = cost(longer, scale, longer_z)
            if longer_cost >= new:
                break
            step, trial, trial_z, new = 2.0 * step, longer, longer_z, longer_cost
        decrease = (current - new) / max(current, 1e-300)
        scaled = np.abs(step) / step_unit
        worst = np.unravel_index(int(np.argmax(scaled)), scaled.shape)
        size = float(scaled[worst])
        poses, current, z = trial, new, trial_z
        lam = max(lam / 10.0, lam_min)
        history.append(dict(iteration=iterations, scale=scale, cost=current, step=size,
                            step_at=(int(worst[0]), (PARAMETERS + SLOPES)[worst[1]]), lam=lam, factor_nnz=factor_nnz))
        report(iterations / max_iterations, f"alignment: iteration {iterations}, cost {current:.6g}, "
               f"loss scale {scale:.3g} sigma")
        if scale > final:
            scale = max(final, scale * shrink)
            current = cost(poses, scale, z)
        elif decrease < tolerance or size < tolerance:
            converged, message = True, ("cost decrease below tolerance" if decrease < tolerance
                                        else "step below tolerance")
            break
    terms_after = problem.terms(poses, rho, final, z)
    if problem.n_points:
        w = rho(problem.loss_z(z) / final ** 2)[1]
        counts = np.bincount(matches.pair_of_point, minlength=len(matches.pairs))
        sums = np.bincount(matches.pair_of_point, weights=w, minlength=len(matches.pairs))
        pair_weight = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    else:
        pair_weight = np.full(len(matches.pairs), np.nan)
    report(1.0, "alignment: done")
    out = poses[:, :NP].T.copy()
    out[3] %= 2.0 * np.pi
    return Alignment(*out, slope=poses[:, NP:].copy() if problem.k > NP else None,
                     cost_before=sum(terms_before.values()), cost_after=sum(terms_after.values()),
                     terms_before=terms_before, terms_after=terms_after, pair_rms_before=rms_before,
                     pair_rms_after=_pair_rms(problem, poses), pair_weight=pair_weight,
                     match_sigma=problem.match_sigma, iterations=iterations, converged=converged,
                     message=message, history=history)


def _pair_rms(problem, poses):
    """RMS seafloor distance between the two projections of each pair's points, m."""
    m = problem.matches
    if not len(m.pairs):
        return np.zeros(0)
    r = problem.match_residuals(poses) * problem.point_sigma[:, None]
    counts = np.bincount(m.pair_of_point, minlength=len(m.pairs))
    sq = np.bincount(m.pair_of_point, weights=np.einsum("ki,ki->k", r, r), minlength=len(m.pairs))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, np.sqrt(sq / counts), np.nan)


def _validate(priors, matches, fixes, fiducials, match_sigma_px, loss, loss_scale, max_iterations, tolerance):
    """Checked copies of the inputs (arrays as float / int64, sigmas broadcast)."""
    if loss not in LOSSES:
        raise OptionError("loss", f"unknown {loss!r} (choose from {', '.join(LOSSES)})")
    for name, value in (("match_sigma_px", match_sigma_px), ("loss_scale", loss_scale), ("tolerance", tolerance)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise OptionError(name, f"must be a positive number, got {value!r}")
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 0):
        raise OptionError("max_iterations", f"must be a whole number >= 0, got {max_iterations!r}")
    if not isinstance(priors, Priors):
        raise OptionError("priors", "must be a Priors")
    arrays = {}
    for name in PARAMETERS:
        a = np.atleast_1d(np.asarray(getattr(priors, name), dtype=float)).ravel()
        if not np.all(np.isfinite(a)):
            raise OptionError(f"priors.{name}: must be finite")
        arrays[name] = a
    n = len(arrays["x"])
    if n == 0:
        raise OptionError("priors", "no frames")
    for name, a in arrays.items():
        if len(a) != n:
            raise OptionError(f"priors.{name}: {len(a)} values for {n} frames")
    for name in ("nav_sigma", "heading_sigma", "attitude_sigma", "altitude_sigma"):
        value = getattr(priors, name)
        if name == "heading_sigma" and value is None:
            continue
        if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and value > 0):
            raise OptionError(f"priors.{name}: must be a positive number"
                              + (" or None" if name == "heading_sigma" else "") + f", got {value!r}")
    position_sigma = priors.position_sigma
    if position_sigma is not None:
        position_sigma = np.broadcast_to(np.asarray(position_sigma, dtype=float), (n,)).copy()
        if np.any(np.isnan(position_sigma)) or np.any(position_sigma <= 0):
            raise OptionError("priors.position_sigma: must be > 0 (inf: no absolute pull)")
    priors = Priors(**arrays, nav_sigma=float(priors.nav_sigma),
                    heading_sigma=None if priors.heading_sigma is None else float(priors.heading_sigma),
                    attitude_sigma=float(priors.attitude_sigma), altitude_sigma=float(priors.altitude_sigma),
                    position_sigma=position_sigma)
    if matches is None:
        matches = Matches.empty()
    if not isinstance(matches, Matches):
        raise OptionError("matches", "must be a Matches")
    pairs = matches.pairs
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= n):
        bad = int(np.flatnonzero((pairs < 0).any(axis=1) | (pairs >= n).any(axis=1))[0])
        raise OptionError("matches", f"pair {bad} {tuple(int(v) for v in pairs[bad])} names a frame outside "
                          f"0..{n - 1}")
    if len(pairs) and np.any(pairs[:, 0] == pairs[:, 1]):
        bad = int(np.flatnonzero(pairs[:, 0] == pairs[:, 1])[0])
        raise OptionError("matches", f"pair {bad} pairs frame {int(pairs[bad, 0])} with itself")
    pop = matches.pair_of_point
    if len(pop) and (pop.min() < 0 or pop.max() >= len(pairs)):
        raise OptionError("matches", "pair_of_point names a pair that does not exist")
    if not (np.all(np.isfinite(matches.points_a)) and np.all(np.isfinite(matches.points_b))):
        raise OptionError("matches", "points must be finite")
    if fixes is not None:
        fixes = Fixes(*_checked(fixes, "fixes", ("x", "y", "sigma"), n))
    if fiducials is not None:
        fiducials = Fiducials(*_checked(fiducials, "fiducials", ("u", "v", "x", "y", "sigma"), n))
        if not len(fiducials.frame):
            fiducials = None
    if fixes is not None and not len(fixes.frame):
        fixes = None
    return priors, matches, fixes, fiducials


def _checked_motion(motion, n):
    """``motion`` with its arrays checked, or None."""
    if motion is None:
        return None
    if not isinstance(motion, Motion):
        raise OptionError("motion", "must be a Motion")
    pairs = np.asarray(motion.pairs, dtype=np.int64).reshape(-1, 2)
    if not len(pairs):
        return None
    if pairs.min() < 0 or pairs.max() >= n or np.any(pairs[:, 0] == pairs[:, 1]):
        raise OptionError(f"motion.pairs: frames must be two different positions in 0..{n - 1}")
    out = [pairs]
    for name in ("dx", "dy", "dheading", "sigma", "heading_sigma"):
        value = getattr(motion, name)
        if value is None and name == "heading_sigma":
            out.append(None)
            continue
        a = np.broadcast_to(np.asarray(value, dtype=float), (len(pairs),)).copy()
        if not np.all(np.isfinite(a)) or (name.endswith("sigma") and np.any(a <= 0)):
            raise OptionError(f"motion.{name}: must be finite" + (" and > 0" if name.endswith("sigma") else ""))
        out.append(a)
    return Motion(*out)


def _checked(obj, what, names, n):
    frame = np.atleast_1d(np.asarray(obj.frame))
    if frame.size and not np.issubdtype(frame.dtype, np.integer):
        if not np.all(np.isfinite(frame.astype(float))) or np.any(frame != np.round(frame)):
            raise OptionError(f"{what}.frame: must be whole frame positions")
    frame = frame.astype(np.int64).ravel()
    if frame.size and (frame.min() < 0 or frame.max() >= n):
        bad = int(np.flatnonzero((frame < 0) | (frame >= n))[0])
        raise OptionError(f"{what}.frame: entry {bad} is {int(frame[bad])}, outside 0..{n - 1}")
    out = [frame]
    for name in names:
        try:
            a = np.asarray(getattr(obj, name), dtype=float)
        except (TypeError, ValueError):
            raise OptionError(f"{what}.{name}: must be numbers") from None
        if name == "sigma" and a.ndim == 0:
            a = np.full(len(frame), float(a))
        a = a.ravel()
        if len(a) != len(frame):
            raise OptionError(f"{what}.{name}: {len(a)} values for {len(frame)} frames")
        if not np.all(np.isfinite(a)):
            raise OptionError(f"{what}.{name}: must be finite")
        if name == "sigma" and np.any(a <= 0):
            raise OptionError(f"{what}.sigma: must be > 0 (entry {int(np.flatnonzero(a <= 0)[0])} is "
                              f"{a[a <= 0][0]!r})")
        out.append(a)
    return out


# ---------------------------------------------------------------- synthetic problems


