"""Heading from the images, for a survey whose compass is missing or broken.

The seed (section 2, paragraphs 10-11) discarded ARGO II's fluxgate compass
and rebuilt the heading from the imagery: consecutive frames are registered
(homographies), the homographies are chained over sets of 10 consecutive
frames, and each set is rotated so that its image-derived trajectory follows
the navigation track; every frame's heading is then the set's rotation plus
its own chained rotation.

Here each consecutive registration becomes a rigid step in the *level
frame* of a frame (the seafloor plane around the frame's navigation point,
axes starboard and forward: the map frame of a vehicle at heading 0, which
pitch, roll, altitude and the lever arm define without the heading). The
steps are chained into a trajectory, and each set's rotation is the
least-squares 2-D rotation taking the trajectory onto the navigation
positions over the set (``fit="track"``), or, as the seed did, over its
first three frames (``fit="seed"``). Because the fit compares *positions*,
a vehicle that crabs, turns at a line end, or keeps its orientation while
the track reverses (the seed's apparent 180-degree flips) needs no special
case.

Frames that no consecutive registration ties to a set are interpolated from
recovered neighbours when the gap is short and the heading does not turn
across it, and listed; the others are an error unless the caller keeps
their recorded heading (also listed).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lsgis.align.registration import RegistrationOptions, RegistrationReport, register_pairs
from lsgis.core.camera import Camera
from lsgis.core.geometry import frame_homography
from lsgis.core.navigation import Navigation
from lsgis.errors import FrameError, InputError, OptionError
from lsgis.progress import Stages
from lsgis.results import plain

#: How each set's rotation is fitted to the navigation track.
FITS = {
    # Least squares over every frame of the set: the natural generalisation.
    "track": lambda length: length,
    # The seed's rule: the first three frames, where the chained error is least.
    "seed": lambda length: np.minimum(length, 3),
}

STATUS = ("recovered", "interpolated", "unrecovered")


#: Frames per set. The seed used 10; on drifting synthetic navigation (1 m,
#: grid survey, crab 8 deg) 20 brings the worst heading error from 2.8 to
#: 1.0 deg (median 0.43 -> 0.21 deg): a longer set averages the drift.
DEFAULT_WINDOW = 20

@dataclass
class HeadingOptions:
    """How the heading is rebuilt (the window size is an argument of :func:`recover_heading`).

    Attributes
    ----------
    step : int or None
        A set starts every ``step`` frames of a registered run; ``None`` uses
        the window (disjoint sets, as the seed). With a smaller step a frame
        belongs to several sets and gets their circular mean. Default 1:
        measured on a 300-frame grid survey with 1 m of navigation drift,
        window 10, p95/max error 1.6/2.8 deg against 3.2/3.6 deg for
        disjoint sets, and no jump in heading where one set meets the next.
    fit : str
        A key of :data:`FITS`. ``"track"`` (default) beat the seed's
        first-three-frames rule on a 160-frame grid survey with 2 m of drift:
        median/max error 2.0/4.9 deg against 2.2/8.4 (sliding sets), and
        2.4/4.8 against 5.8/13.4 (disjoint sets).
    min_baseline_m : float
        A set whose image-derived trajectory spans less than this (a vehicle
        hovering) has no usable direction and is left out.
    max_gap : int
        Frames without a set are interpolated between recovered frames at
        most this many frames apart...
    max_turn_deg : float
        ...whose headings differ by at most this (not across a turn). The
        others within ``max_gap`` frames of a recovered frame (at the ends of
        the survey, in turns) take its heading turned as the track turns
        (:func:`carry_along_track`); they are ``"interpolated"`` too.
    keep_unrecovered : bool
        Frames neither recovered nor interpolated keep their recorded heading
        (listed); else they are an error.
    registration : RegistrationOptions
        For the consecutive pairs (unguided: the heading is what is unknown).
    """

    step: int | None = 1
    fit: str = "track"
    min_baseline_m: float = 1.0
    max_gap: int = 5
    max_turn_deg: float = 45.0
    keep_unrecovered: bool = False
    registration: RegistrationOptions = field(default_factory=RegistrationOptions)


@dataclass
class HeadingResult:
    """What :func:`recover_heading` found.

    Attributes
    ----------
    nav : Navigation
        The input navigation with the new heading (radians; unit and layout
        of the input kept for writing).
    heading : ndarray (N,)
        Radians clockwise from north, in [0, 2 pi).
    status : ndarray (N,) of str
        ``"recovered"``, ``"interpolated"`` or ``"unrecovered"`` (the
        recorded heading kept).
    set_start, set_length : ndarray (S,) int
        The sets of consecutive frames.
    set_rotation : ndarray (S,)
        Each set's fitted rotation, radians.
    set_residual_m : ndarray (S,)
        RMS distance between the rotated trajectory and the navigation
        positions over the set, metres (NaN for a set left out).
    set_used : ndarray (S,) bool
        False for sets whose trajectory is shorter than ``min_baseline_m``.
    registration : RegistrationReport
        The consecutive pairs ``(i, i + 1)``.
    """

    nav: Navigation
    heading: np.ndarray
    status: np.ndarray
    set_start: np.ndarray
    set_length: np.ndarray
    set_rotation: np.ndarray
    set_residual_m: np.ndarray
    set_used: np.ndarray
    registration: RegistrationReport
    #: Set by :func:`heading_from_files`: the file written, the usable frames' rows
    #: in the input (0-based) and the set size.
    output: Path | None = None
    rows: np.ndarray | None = None
    window: int | None = None

    def to_dict(self) -> dict:
        """``lsgis heading --json``: frames by state, pairs, set residuals (m) (docs/json.md)."""
        counts = self.counts()
        residual = self.set_residual_m[self.set_used]
        reg = self.registration
        return plain({
            "navigation": self.output, "frames": len(self.status),
            **{s: counts.get(s, 0) for s in STATUS},
            "registered": int(reg.accepted.sum()), "pairs": len(reg), "pairs_per_second": reg.pairs_per_second,
            "sets": int(self.set_used.sum()), "window": self.window,
            "residual_median": float(np.median(residual)) if residual.size else None,
            "residual_max": float(residual.max()) if residual.size else None,
            **{f"{s}_images": [self.nav.images[i] for i in self.frames(s)] for s in STATUS if s != "recovered"}})

    def frames(self, status: str) -> np.ndarray:
        """Positions of the frames with ``status``."""
        return np.flatnonzero(self.status == status)

    def counts(self) -> dict:
        """Frames by status."""
        return {s: int(np.sum(self.status == s)) for s in STATUS if np.any(self.status == s)}


def _rotation(angle):
    """``M(a)``: the map rotation of a vehicle turned by ``a`` clockwise, (..., 2, 2).

    It takes level-frame (starboard, forward) vectors to (east, north) when
    ``a`` is the heading: forward (0, 1) goes to (sin a, cos a).
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def level_homographies(camera: Camera, nav: Navigation) -> np.ndarray:
    """Map -> image homographies of each frame at heading 0 with its navigation point at (0, 0).

    Their inverse takes a frame's pixels to its level frame: seafloor metres
    from the navigation point, x starboard, y forward. Pitch, roll, altitude
    and the lever arm are applied as recorded; the heading is what is sought.
    """
    zero = np.zeros(len(nav))
    return frame_homography(camera, zero, zero, nav.altitude, zero, nav.pitch, nav.roll)


def rigid_steps(L_a: np.ndarray, L_b: np.ndarray, H_ab: np.ndarray):
    """Each registered pair as a rigid step between level frames.

    ``T = L_a^-1 H_ab^-1 L_b`` takes frame ``b``'s level frame to frame
    ``a``'s; the step is where ``b``'s navigation point lands (``T`` at the
    origin) and the turn of ``T``'s derivative there.

    Returns
    -------
    (offset, turn) : ndarray (K, 2), ndarray (K,)
        ``offset`` in ``a``'s level frame, metres; ``turn`` = heading of ``b``
        minus heading of ``a``, radians.
    """
    T = np.linalg.inv(L_a) @ np.linalg.inv(H_ab) @ L_b
    w = T[:, 2, 2]
    x, y = T[:, 0, 2] / w, T[:, 1, 2] / w
    J00 = (T[:, 0, 0] - x * T[:, 2, 0]) / w
    J01 = (T[:, 0, 1] - x * T[:, 2, 1]) / w
    J10 = (T[:, 1, 0] - y * T[:, 2, 0]) / w
    J11 = (T[:, 1, 1] - y * T[:, 2, 1]) / w
    # A turn by d maps forward (0, 1) to (sin d, cos d): J ~ M(d) = [[c, s], [-s, c]].
    return np.column_stack([x, y]), np.arctan2(J01 - J10, J00 + J11)


def chain_steps(link: np.ndarray, offset: np.ndarray, turn: np.ndarray):
    """Chain steps into one trajectory: each frame's turn and position in frame 0's level frame.

    Broken links count as no motion: a set never spans one, and a set's fit
    is blind to where its run sits in the common frame.

    Parameters
    ----------
    link : ndarray (N - 1,) bool
        Pair ``(i, i + 1)`` registered.
    offset, turn : steps of the registered pairs, in link order.

    Returns
    -------
    (theta, position) : ndarray (N,), ndarray (N, 2)
    """
    n = len(link) + 1
    d = np.zeros((n - 1, 2))
    a = np.zeros(n - 1)
    d[link], a[link] = offset, turn
    theta = np.concatenate([[0.0], np.cumsum(a)])
    moves = np.einsum("kij,kj->ki", _rotation(theta[:-1]), d)
    return theta, np.vstack([[0.0, 0.0], np.cumsum(moves, axis=0)])


def frame_sets(link: np.ndarray, window: int, step: int):
    """Sets of up to ``window`` consecutive linked frames, starting every ``step``.

    A run of linked frames longer than the window gets sets at ``step``
    intervals, the last one ending at the run's end; a shorter run (of at
    least two frames) is one set.

    Returns
    -------
    (start, length) : ndarray (S,) int each

    Examples
    --------
    >>> link = np.array([1, 1, 1, 1, 0, 1, 0], bool)   # runs 0-4, 5-6, 7
    >>> [a.tolist() for a in frame_sets(link, 3, 3)]
    [[0, 2, 5], [3, 3, 2]]
    """
    n = len(link) + 1
    run = np.concatenate([[0], np.cumsum(~link)])
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], run])))
    lengths = np.diff(np.concatenate([starts, [n]]))
    keep = lengths >= 2
    starts, lengths = starts[keep], lengths[keep]
    width = np.minimum(window, lengths)
    count = np.where(lengths > window, -(-(lengths - window) // step) + 1, 1)
    owner = np.repeat(np.arange(len(starts)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    start = starts[owner] + np.minimum(k * step, lengths[owner] - width[owner])
    return start.astype(np.int64), width[owner].astype(np.int64)


def fit_sets(position: np.ndarray, track: np.ndarray, start: np.ndarray, length: np.ndarray, fit_count):
    """Least-squares 2-D rotation of each set's trajectory onto the track (vectorised).

    Minimises ``sum |t + M(phi) p_k - P_k|^2`` over the first ``fit_count``
    frames of each set (2-D Procrustes, no scale: the altitude sets it).

    Returns
    -------
    (phi, residual, baseline) : ndarray (S,) each
        The rotation; the RMS misfit over the whole set, metres; the largest
        distance of a fitted frame's trajectory point from the set's first.
    """
    W = int(length.max()) if len(length) else 1
    col = np.arange(W)[None, :]
    idx = np.minimum(start[:, None] + col, len(position) - 1)
    member = col < length[:, None]
    used = (col < np.asarray(fit_count)[:, None]).astype(float)
    p, P = position[idx], track[idx]
    n = used.sum(1, keepdims=True)
    pc = p - (p * used[..., None]).sum(1, keepdims=True) / n[..., None]
    Pc = P - (P * used[..., None]).sum(1, keepdims=True) / n[..., None]
    num = np.sum(used * (Pc[..., 0] * pc[..., 1] - Pc[..., 1] * pc[..., 0]), axis=1)
    den = np.sum(used * (Pc[..., 0] * pc[..., 0] + Pc[..., 1] * pc[..., 1]), axis=1)
    phi = np.arctan2(num, den)
    misfit = np.einsum("sij,swj->swi", _rotation(phi), pc) - Pc
    r2 = np.where(member, np.sum(misfit ** 2, axis=-1), 0.0)
    residual = np.sqrt(r2.sum(1) / length)
    reach = np.linalg.norm(p - p[:, :1], axis=-1)
    baseline = np.max(np.where(used > 0, reach, 0.0), axis=1)
    return phi, residual, baseline


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def interpolate_gaps(heading: np.ndarray, known: np.ndarray, max_gap: int, max_turn: float) -> np.ndarray:
    """Headings of unknown frames between known ones, where the gap is short and straight.

    Returns
    -------
    ndarray (N,) bool
        Frames filled in (``heading`` is updated in place for them).

    Examples
    --------
    >>> h = np.array([0.1, 0, 0, 0.3, 0, 3.0])
    >>> interpolate_gaps(h, np.array([1, 0, 0, 1, 0, 1], bool), 2, 1.0).tolist()
    [False, True, True, False, False, False]
    >>> np.round(h[:4], 3).tolist()
    [0.1, 0.167, 0.233, 0.3]
    """
    good = np.flatnonzero(known)
    todo = np.flatnonzero(~known)
    j = np.searchsorted(good, todo)
    inner = (j > 0) & (j < len(good))
    todo, j = todo[inner], j[inner]
    a, b = good[j - 1], good[j]
    turn = _wrap(heading[b] - heading[a])
    ok = (b - a - 1 <= max_gap) & (np.abs(turn) <= max_turn)
    todo, a, b, turn = todo[ok], a[ok], b[ok], turn[ok]
    heading[todo] = (heading[a] + turn * (todo - a) / (b - a)) % (2 * np.pi)
    filled = np.zeros(len(heading), bool)
    filled[todo] = True
    return filled


def track_direction(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Direction of travel at each frame, radians clockwise from north (central differences)."""
    n = len(x)
    if n < 2:
        return np.zeros(n)
    dx, dy = np.gradient(np.asarray(x, float)), np.gradient(np.asarray(y, float))
    return np.arctan2(dx, dy) % (2 * np.pi)


def carry_along_track(heading: np.ndarray, known: np.ndarray, x: np.ndarray, y: np.ndarray,
                      max_gap: int) -> np.ndarray:
    """Headings of unknown frames from the nearest known frame, turned as the track turns.

    For the frames :func:`interpolate_gaps` cannot fill: at the ends of the
    survey (a known frame on one side only) and across turns. A frame ``f``
    at most ``max_gap`` frames from a known frame ``r`` gets ``heading[r]``
    plus the turn from the track's direction at ``r`` to the direction of
    travel between ``r`` and ``f``: its neighbour's crab, kept.

    Returns
    -------
    ndarray (N,) bool
        Frames filled in (``heading`` is updated in place for them).

    Examples
    --------
    >>> h = np.array([0.0, 0.1, 0.1, 0.1, 0.0])
    >>> x, y = np.array([0.0, 0, 0, 0, 1]), np.array([0.0, 1, 2, 3, 3])
    >>> carry_along_track(h, np.array([0, 1, 1, 1, 0], bool), x, y, 1).tolist()
    [True, False, False, False, True]
    >>> np.round(h, 3).tolist()
    [0.1, 0.1, 0.1, 0.1, 0.885]
    """
    good = np.flatnonzero(known)
    todo = np.flatnonzero(~known)
    filled = np.zeros(len(heading), bool)
    if not len(good) or not len(todo):
        return filled
    j = np.searchsorted(good, todo)
    before = good[np.maximum(j - 1, 0)]
    after = good[np.minimum(j, len(good) - 1)]
    nearest = np.where(np.abs(todo - before) <= np.abs(after - todo), before, after)
    ok = np.abs(nearest - todo) <= max_gap
    todo, nearest = todo[ok], nearest[ok]
    lo, hi = np.minimum(todo, nearest), np.maximum(todo, nearest)
    between = np.arctan2(x[hi] - x[lo], y[hi] - y[lo])
    track = track_direction(x, y)[nearest]
    heading[todo] = (heading[nearest] + _wrap(between - track)) % (2 * np.pi)
    filled[todo] = True
    return filled


def _describe(nav: Navigation, frames, limit=5) -> str:
    names = [f"{nav.images[i]} (line {nav.lines[i]})" for i in frames[:limit]]
    more = f" and {len(frames) - limit} more" if len(frames) > limit else ""
    return ", ".join(names) + more


def recover_heading(nav: Navigation, camera: Camera, window: int = DEFAULT_WINDOW,
                    options: HeadingOptions | None = None,
                    threads: int = 1, progress=None, consecutive: RegistrationReport | None = None) -> HeadingResult:
    """Rebuild the heading of every frame from consecutive registrations and the track.

    Parameters
    ----------
    nav : Navigation
        Positions, altitude, pitch and roll as recorded; the heading column is ignored.
    camera : Camera
    window : int
        Frames per set (:data:`DEFAULT_WINDOW`; the seed used 10).
    options : HeadingOptions, optional
    threads : int
        Registration threads.
    progress : callable(fraction, message), optional
    consecutive : RegistrationReport, optional
        A registration of the pairs ``(i, i + 1)`` to reuse (e.g. a previous
        result's ``registration``, to try another window without registering again).

    Returns
    -------
    HeadingResult

    Raises
    ------
    InputError
        No two consecutive frames could be registered (the frames do not overlap).
    FrameError
        Frames whose heading can be neither recovered nor interpolated, unless
        ``options.keep_unrecovered``.
    OptionError
    ImageError
    """
    options = options or HeadingOptions()
    if not (isinstance(window, (int, np.integer)) and window >= 2):
        raise OptionError("window", f"at least 2 frames, got {window!r}")
    step = window if options.step is None else options.step
    if not (isinstance(step, (int, np.integer)) and 1 <= step <= window):
        raise OptionError("step", f"from 1 to the window ({window}), got {step!r}")
    if options.fit not in FITS:
        raise OptionError("fit", f"{options.fit!r} is not one of {', '.join(FITS)}")
    if options.max_gap < 0 or not options.min_baseline_m >= 0:
        raise OptionError("max_gap and min_baseline_m must be >= 0")
    n = len(nav)
    if n < 2:
        raise InputError(nav.source, "heading recovery needs at least two consecutive frames")
    stages = Stages(progress, {"register": 19, "fit": 1})

    pairs = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    if consecutive is None:
        _, report = register_pairs(nav, camera, pairs, options=options.registration, threads=threads,
                                   progress=stages.stage("register"))
    elif np.array_equal(consecutive.pairs, pairs):
        report = consecutive
    else:
        raise OptionError("consecutive", f"a registration of the {n - 1} pairs (i, i + 1) of this navigation")
    link = report.accepted
    if not link.any():
        reasons = ", ".join(f"{v} {k}" for k, v in sorted(report.reasons().items(), key=lambda kv: -kv[1]))
        raise InputError(nav.source, f"no two consecutive frames could be registered ({n - 1} pairs: {reasons}); "
                                     "the heading can only be recovered from overlapping frames")
    stages.report("fit", 0.0, "fitting sets to the track")
    L = level_homographies(camera, nav)
    k = np.flatnonzero(link)
    offset, turn = rigid_steps(L[k], L[k + 1], report.H[k])
    theta, position = chain_steps(link, offset, turn)
    # Navigation positions relative to their mean: the fit is translation-free,
    # and UTM's millions of metres would only cost digits.
    track = np.column_stack([nav.x - nav.x.mean(), nav.y - nav.y.mean()])
    start, length = frame_sets(link, window, step)
    phi, residual, baseline = fit_sets(position, track, start, length, FITS[options.fit](length))
    used = baseline >= options.min_baseline_m

    # Each frame: the circular mean over the used sets holding it of (set rotation + own turn).
    W = int(length.max()) if len(length) else 1
    col = np.arange(W)[None, :]
    member = (col < length[:, None]) & used[:, None]
    frame = (start[:, None] + col)[member]
    estimate = (phi[:, None] + theta[np.minimum(start[:, None] + col, n - 1)])[member]
    C = np.bincount(frame, np.cos(estimate), minlength=n)
    S = np.bincount(frame, np.sin(estimate), minlength=n)
    recovered = np.bincount(frame, minlength=n) > 0
    heading = np.where(recovered, np.arctan2(S, C), 0.0) % (2 * np.pi)
    filled = interpolate_gaps(heading, recovered, options.max_gap, math.radians(options.max_turn_deg))
    # A featureless frame at the survey's ends or in a turn: carried from its
    # nearest recovered neighbour along the track rather than failing.
    filled |= carry_along_track(heading, recovered | filled, nav.x, nav.y, options.max_gap)
    status = np.where(recovered, "recovered", np.where(filled, "interpolated", "unrecovered")).astype(object)
    missing = np.flatnonzero(status == "unrecovered")
    if len(missing):
        if not options.keep_unrecovered:
            raise FrameError(nav.source, f"no heading for {len(missing)} frame(s), {_describe(nav, missing)}: "
                             "no consecutive registration ties them to a set of frames spanning "
                             f"{options.min_baseline_m:g} m, nor do recovered frames within `max_gap` "
                             f"{options.max_gap} lie on both sides (`keep_unrecovered` keeps their recorded heading)",
                             line=int(nav.lines[missing[0]]), field="heading")
        heading[missing] = nav.heading[missing] % (2 * np.pi)
    stages.report("fit", 1.0, "heading recovered")
    out = dataclasses.replace(nav, heading=heading)
    return HeadingResult(out, heading, status, start, length, phi, np.where(used, residual, np.nan), used, report)


