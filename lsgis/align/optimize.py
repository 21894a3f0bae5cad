"""``lsgis optimize``: the seed's globally aligned mosaic (section 3.2) as one command.

Rounds of (1) predicting which frames overlap from the current poses
(consecutive frames, crossovers, adjacent lines), (2) registering the pairs
not tried yet (:mod:`lsgis.align.registration`), and (3) solving for every frame's
pose from all the correspondences so far, the navigation, the attitude
readings, fixes and fiducials (:mod:`lsgis.align.alignment`) — until a round finds
no new pair (seed section 3.2.4). The result is a navigation file in the
input's layout, so ``lsgis cog NAV_OPT.txt`` builds the optimised mosaic.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from lsgis.align.alignment import (
    PARAMETERS,
    Alignment,
    Fiducials,
    Fixes,
    Priors,
    align_poses,
    ground_points,
    motion_constraints,
)
from lsgis.align.matches import Matches
from lsgis.align.registration import RegistrationOptions, candidate_pairs, register_pairs
from lsgis.core.camera import Camera
from lsgis.core.coverage import footprint_attributes
from lsgis.core.geometry import frame_footprints, frame_homography
from lsgis.core.navigation import Navigation
from lsgis.core.survey import Relief, Survey, prepare_survey, vehicle_elevation
from lsgis.errors import LsgisWarning, OptimizeError, OptionError
from lsgis.progress import Stages
from lsgis.results import plain

#: The first round grows each footprint by this fraction of the navigation's
#: sigma when looking for overlaps between frames far apart in time. A whole
#: sigma doubles the pairs tried for 0.2% more true overlaps (1,000-frame
#: benchmark survey, 2 m drift: 17,114 candidates cover 6,981 of the 6,993
#: pairs overlapping >= 10%; a quarter sigma: 8,574 cover 6,865, and every
#: pair overlapping >= 20%); later rounds find the rest from solved poses.
FIRST_ROUND_GROWTH = 0.25

#: After a solve the poses are good to about this (m), so later rounds look
#: for overlaps within it rather than within the navigation's sigma.
SOLVED_MARGIN_M = 0.2

#: Frames this close in navigation order share its error (drift is slow), so
#: they are paired only where they overlap as the navigation places them;
#: frames further apart in time may be anywhere within the navigation's sigma.
NEAR_FRAMES = 10

#: A pair is tried when its (grown) footprints share this fraction of a frame.
MIN_PREDICTED_OVERLAP = 0.1

#: Prior defaults at the noise of the sensors a survey vehicle carries (see
#: docs/optimize.md): pressure/DVL altitude to ~5 cm, an AHRS's pitch and roll
#: to ~0.5 degrees. Looser priors let relief pass for a wrong altitude and tilt.
ALTITUDE_SIGMA_M = 0.05
ATTITUDE_SIGMA_DEG = 0.5

#: Dead reckoning's error over one step between consecutive frames, m.
MOTION_SIGMA_M = 0.1

#: Each frame's seafloor is a plane of its own (``lsgis.align.alignment.align_poses``'s
#: ``slope_sigma``): its slope held to 0 with this sigma (rise over run; 0.1 is
#: about 6 degrees), and to its neighbour's with :data:`SLOPE_STEP_SIGMA`. With a
#: level plane, relief passes for a wrong camera tilt, which moves the frame's
#: footprint by altitude times the angle (docs/optimize.md, Measured).
SLOPE_SIGMA = 0.1
SLOPE_STEP_SIGMA = 0.05


class OptimizeWarning(LsgisWarning):
    """Something the user should know about an optimisation that still succeeded."""


@dataclass
class OptimizeResult:
    """What :func:`optimize_navigation` found.

    Attributes
    ----------
    survey : Survey
        The input survey (usable frames only; ``survey.index`` maps to rows).
    optimised : Survey
        The same frames at their optimised poses.
    nav : Navigation
        Every input row, with optimised poses where a frame was optimised.
    alignment : Alignment
        The final solve (costs, per-pair residuals and weights).
    links : dict of ndarray
        One entry per accepted pair: ``pairs`` (survey positions), ``kind``
        (``consecutive`` or ``overlap``), ``inliers``, ``points``,
        ``residual_before`` and ``residual_after`` (m), ``weight``.
    tried, accepted : int
        Pairs registered, pairs accepted.
    rejected : dict of str -> int
        Why the others were rejected.
    rounds : list of dict
        Per round: ``tried``, ``accepted``, ``cost``.
    fixes, fiducials : dict or None
        The constraints with ``error_before`` / ``error_after`` (m).
    priors : Priors
        What the solve started from and was held to.
    motion : lsgis.align.alignment.Motion or None
        The relative-motion constraints used.
    matches : Matches
        The accepted pairs' correspondences (``links`` order).
    fix_constraints : Fixes or None
        The fixes as the solve used them (survey positions).
    """

    survey: Survey
    optimised: Survey
    nav: Navigation
    alignment: Alignment
    links: dict
    tried: int
    accepted: int
    rejected: dict
    rounds: list = field(default_factory=list)
    fixes: dict | None = None
    fiducials: dict | None = None
    registration_seconds: float = 0.0
    alignment_seconds: float = 0.0
    priors: Priors | None = None
    motion: object = None
    matches: Matches | None = None
    fix_constraints: Fixes | None = None
    #: Set by :func:`optimize_from_files`: the navigation and report written.
    output: object = None
    report_path: object = None

    def to_dict(self) -> dict:
        """``lsgis optimize --json``: the outputs, :meth:`numbers` and :meth:`summary` (docs/json.md)."""
        return plain({"navigation": self.output, "report": self.report_path,
                      "report_layers": self.report_layers if self.report_path else [],
                      **self.numbers(), "summary": self.summary()})

    @property
    def pairs_per_second(self) -> float:
        """Registration throughput over every round."""
        return self.tried / self.registration_seconds if self.registration_seconds > 0 else float("nan")

    @property
    def shift(self) -> np.ndarray:
        """How far each frame's position moved, m."""
        return np.hypot(self.optimised.nav.x - self.survey.nav.x, self.optimised.nav.y - self.survey.nav.y)

    @property
    def unlinked(self) -> np.ndarray:
        """Survey positions of frames in no accepted pair (their pose follows the navigation)."""
        linked = np.zeros(len(self.survey), bool)
        linked[self.links["pairs"].ravel()] = True
        return np.flatnonzero(~linked)

    def frame_links(self) -> dict:
        """Per frame: ``links`` (accepted registrations), ``link_methods`` (how they were made,
        e.g. ``"sift:3,ecc:1"``), ``nav_only`` (True where no registration reaches the frame:
        its pose follows the navigation, carried by its neighbours' relative motion).
        """
        n = len(self.survey)
        degree = np.zeros(n, np.int64)
        pairs = self.links["pairs"]
        np.add.at(degree, pairs.ravel(), 1)
        method = np.asarray(self.links.get("method", np.full(len(pairs), "", object)), dtype=object)
        per_frame = [dict() for _ in range(n)]
        for (a, b), m in zip(pairs.tolist(), method.tolist()):   # one dict update per link end
            for f in (a, b):
                per_frame[f][m] = per_frame[f].get(m, 0) + 1
        text = np.array([",".join(f"{m}:{c}" for m, c in sorted(d.items())) for d in per_frame], dtype=object)
        return {"links": degree, "link_methods": text, "nav_only": degree == 0}

    def footprint_attributes(self) -> dict:
        """Fields of the report's ``footprints`` layer: the optimised pose, the shift, the links."""
        attrs = footprint_attributes(self.optimised)
        heading_change = np.degrees((self.optimised.nav.heading - self.survey.nav.heading + math.pi)
                                    % (2 * math.pi) - math.pi)
        attrs.update({"shift_m": self.shift, "heading_change_deg": heading_change, **self.frame_links()})
        if self.alignment.slope is not None:    # the solved local seafloor plane
            attrs["seafloor_slope_deg"] = self.consistency()["slope_deg"]
        return attrs

    def consistency(self) -> dict:
        """Whether the solution agrees with what it was given, beyond the pair residuals.

        Returns
        -------
        dict
            ``fix_ratio_max`` and ``fixes_over_3sigma`` (each fix's distance
            after over its sigma); ``link_outliers`` (links the robust loss
            discounted, weight < 0.5); ``altitude_ratio``, ``attitude_ratio``
            (per frame, how far the solve moved it from its reading, in prior
            sigmas); ``nonplanar`` (frames moved beyond
            :data:`NONPLANAR_SIGMAS` in altitude or attitude: where relief or
            a wrong altitude reading bends the seafloor model, level, a
            plane per frame or the terrain model); with slopes solved,
            ``slope_deg`` (each frame's seafloor slope, degrees) and ``sloped`` (frames steeper than
            :data:`SLOPED_DEG`: the relief, named); ``warnings`` (lines for a
            person).
        """
        out, warn = {}, []
        images = self.survey.nav.images
        if self.fixes is not None and len(self.fixes["frame"]):
            ratio = np.asarray(self.fixes["error_after"]) / np.asarray(self.fixes["sigma"])
            over = np.flatnonzero(ratio > 3.0)
            out.update(fix_ratio_max=float(ratio.max()), fixes_over_3sigma=int(len(over)))
            if len(over):
                worst = over[np.argsort(-ratio[over])][:MAX_LISTED]
                warn.append(f"{len(over)} of {len(ratio)} fix(es) end more than 3 sigma from the solution "
                            f"(max {ratio.max():.1f} sigma: " + ", ".join(
                                f"{images[self.fixes['frame'][k]]} {ratio[k]:.1f}" for k in worst) + ")")
        else:
            out.update(fix_ratio_max=None, fixes_over_3sigma=0)
        weight = np.asarray(self.links["weight"], dtype=float)
        outliers = np.flatnonzero(np.nan_to_num(weight, nan=1.0) < 0.5)
        out["link_outliers"] = int(len(outliers))
        if len(outliers):
            pairs = self.links["pairs"][outliers[:MAX_LISTED]]
            warn.append(f"{len(outliers)} link(s) disagree with the solution (robust weight < 0.5): "
                        + ", ".join(f"{images[a]}-{images[b]}" for a, b in pairs)
                        + (" ..." if len(outliers) > MAX_LISTED else ""))
        priors, start, poses = self.priors, self.survey.nav, self.optimised.nav
        nonplanar = np.zeros(len(self.survey), bool)
        if priors is not None:
            alt = np.abs(poses.altitude - start.altitude) / priors.altitude_sigma
            att = np.maximum(np.abs(poses.pitch - start.pitch), np.abs(poses.roll - start.roll)) \
                / priors.attitude_sigma
            out["altitude_ratio"], out["attitude_ratio"] = alt, att
            nonplanar = (alt > NONPLANAR_SIGMAS) | (att > NONPLANAR_SIGMAS)
            if nonplanar.any():
                if self.survey.relief is not None:
                    model, cause = "terrain model", "a terrain model unlike the seafloor, or a wrong depth or altitude"
                elif self.alignment.slope is None:
                    model, cause = "flat-seafloor model", "relief, or a wrong altitude"
                else:
                    model, cause = "seafloor-plane model", "relief no plane fits, or a wrong altitude"
                warn.append(f"the {model} does not fit {int(nonplanar.sum())} frame(s): the solve "
                            f"moved their altitude or attitude beyond {NONPLANAR_SIGMAS:g} sigma of the readings "
                            f"({cause}), at " + _named_runs(images, np.flatnonzero(nonplanar)))
        out["nonplanar"] = np.flatnonzero(nonplanar)
        if self.alignment.slope is not None:
            out["slope_deg"] = np.degrees(np.arctan(np.hypot(*self.alignment.slope.T)))
            out["sloped"] = np.flatnonzero(out["slope_deg"] > SLOPED_DEG)
        out["warnings"] = warn
        return out

    @property
    def report_layers(self) -> list:
        """The layers :func:`lsgis.products.report.write_report` writes for this result."""
        return ["links", "footprints"] + [n for n, t in (("fixes", self.fixes), ("fiducials", self.fiducials))
                                          if t is not None]

    def numbers(self) -> dict:
        """The summary's key figures as plain numbers (None where there is none), for programs."""
        before, after, shift = self.links["residual_before"], self.links["residual_after"], self.shift

        def median(v):
            v = np.asarray(v, dtype=float)
            return float(np.nanmedian(v)) if np.isfinite(v).any() else None

        def rms(v):
            value = _rms(v)
            return value if math.isfinite(value) else None

        check = self.consistency()
        frames = self.frame_links()
        method = np.asarray(self.links.get("method", []), dtype=object)
        return {"tried": int(self.tried), "accepted": int(self.accepted), "rms_before": rms(before),
                "rms_after": rms(after), "median_before": median(before), "median_after": median(after),
                "cost_before": float(self.alignment.cost_before), "cost_after": float(self.alignment.cost_after),
                "shift_median": float(np.median(shift)), "shift_max": float(shift.max()),
                "links_by_method": {str(m): int(np.sum(method == m)) for m in sorted(set(method.tolist()))},
                "nav_only": int(frames["nav_only"].sum()), "fix_ratio_max": check["fix_ratio_max"],
                "fixes_over_3sigma": check["fixes_over_3sigma"], "link_outliers": check["link_outliers"],
                "nonplanar_frames": int(len(check["nonplanar"])), "warnings": list(check["warnings"]),
                "seafloor_slope_max_deg": float(check["slope_deg"].max()) if "slope_deg" in check else None,
                "sloped_frames": int(len(check["sloped"])) if "sloped" in check else None}

    def summary(self) -> list:
        """Lines for a person: pairs, residuals before and after, how far frames moved."""
        a, links = self.alignment, self.links
        before, after = links["residual_before"], links["residual_after"]
        lines = [f"pairs: {self.tried} tried, {self.accepted} accepted "
                 f"({int(np.sum(links['kind'] == 'consecutive'))} consecutive, "
                 f"{int(np.sum(links['kind'] == 'overlap'))} overlap) in {len(self.rounds)} round(s)"]
        if math.isfinite(self.pairs_per_second):
            solves = sum("cost" in r for r in self.rounds)
            lines.append(f"registration: {self.pairs_per_second:.1f} pairs/s ({self.registration_seconds:.1f} s); "
                         f"alignment: {solves} solve(s), {self.alignment_seconds:.1f} s")
        if self.rejected:
            lines.append("rejected: " + ", ".join(f"{n} {r}" for r, n in sorted(self.rejected.items(),
                                                                               key=lambda kv: -kv[1])))
        if len(before):
            lines.append(f"pair residual RMS: before {_rms(before):.4f} m (median {np.nanmedian(before):.4f}), "
                         f"after {_rms(after):.4f} m (median {np.nanmedian(after):.4f})")
        shift = self.shift
        lines.append(f"position change: median {np.median(shift):.3f} m, p90 {np.percentile(shift, 90):.3f} m, "
                     f"max {shift.max():.3f} m")
        lines.append(f"cost: {a.cost_before:.6g} before, {a.cost_after:.6g} after "
                     f"({a.iterations} iterations{'' if a.converged else ', not converged'})")
        for name, table in (("fixes", self.fixes), ("fiducials", self.fiducials)):
            if table is not None:
                lines.append(f"{name}: error median {np.median(table['error_before']):.3f} m before, "
                             f"{np.median(table['error_after']):.3f} m after")
        method = np.asarray(links.get("method", []), dtype=object)
        if len(method):
            lines.append("links by method: " + ", ".join(f"{m} {int(np.sum(method == m))}"
                                                         for m in sorted(set(method.tolist()))))
        unlinked = self.unlinked
        if len(unlinked):
            names = ", ".join(self.survey.nav.images[k] for k in unlinked[:MAX_LISTED])
            more = " ..." if len(unlinked) > MAX_LISTED else ""
            how = ("they move with their neighbours by the navigation's relative motion"
                   if self.motion is not None and len(self.motion) else "they keep their navigation")
            lines.append(f"{len(unlinked)} frame(s) matched no other frame ({names}{more}): {how}")
        check = self.consistency()
        if check["fix_ratio_max"] is not None:
            lines.append(f"fixes: max {check['fix_ratio_max']:.1f} sigma from the solution, "
                         f"{check['fixes_over_3sigma']} over 3 sigma")
        if "slope_deg" in check:
            slope, sloped = check["slope_deg"], check["sloped"]
            lines.append(f"seafloor: slope median {np.median(slope):.1f} deg, max {slope.max():.1f} deg; "
                         + (f"{len(sloped)} frame(s) steeper than {SLOPED_DEG:g} deg, at "
                            + _named_runs(self.survey.nav.images, sloped) if len(sloped) else "level throughout"))
        lines += [f"warning: {w}" for w in check["warnings"]]
        return lines


#: Frames (or runs of frames) named in a summary line, at most.
MAX_LISTED = 8

#: A frame whose solved altitude or attitude moved this many prior sigmas
#: from its reading is one the seafloor model (level, or a plane) does not fit.
NONPLANAR_SIGMAS = 3.0


#: A frame whose solved seafloor slope exceeds this (degrees) is named as relief in the summary.
SLOPED_DEG = 2.0


def _named_runs(images, frames) -> str:
    """Runs of consecutive frames by image name, at most :data:`MAX_LISTED` of them."""
    runs = _runs(frames)
    return ", ".join(images[a] if a == b else f"{images[a]}..{images[b]}" for a, b in runs[:MAX_LISTED]) \
        + (" ..." if len(runs) > MAX_LISTED else "")


def _runs(frames) -> list:
    """``(first, last)`` of each run of consecutive survey positions."""
    frames = np.asarray(frames, dtype=np.int64)
    if not len(frames):
        return []
    cut = np.flatnonzero(np.diff(frames) > 1)
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut, [len(frames) - 1]])
    return [(int(frames[a]), int(frames[b])) for a, b in zip(starts, ends)]


def _rms(values) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values ** 2))) if values.size else float("nan")


def _constraint_positions(table, survey: Survey, what: str):
    """Map a fixes/fiducials table's navigation rows to survey positions, dropping skipped frames."""
    position = np.full(int(survey.index.max()) + 1 if len(survey.index) else 0, -1, dtype=np.int64)
    position[survey.index] = np.arange(len(survey))
    rows = table["row"]
    pos = np.where(rows < len(position), position[np.minimum(rows, len(position) - 1)], -1)
    lost = np.flatnonzero(pos < 0)
    for k in lost:
        warnings.warn(f"{what} line {int(table['line'][k])}: frame is skipped, its {what[:-1]} is not used",
                      OptimizeWarning, stacklevel=3)
    keep = pos >= 0
    out = {k: (np.asarray(v)[keep] if not isinstance(v, list) else [x for x, f in zip(v, keep) if f])
           for k, v in table.items()}
    out["frame"] = pos[keep]
    return out


def predict_pairs(footprints, sigma_m: float, tried=None) -> np.ndarray:
    """Pairs worth registering: consecutive frames, frames the navigation shows overlapping,
    and frames far apart in time (crossovers, adjacent lines) that may overlap within ``sigma_m``.

    Returns
    -------
    ndarray (P, 2) int, ``a < b``, none of ``tried``.
    """
    near = candidate_pairs(footprints, 0.0, tried=tried, min_overlap=MIN_PREDICTED_OVERLAP)
    far = candidate_pairs(footprints, sigma_m, tried=tried, consecutive=False, min_overlap=MIN_PREDICTED_OVERLAP)
    far = far[far[:, 1] - far[:, 0] > NEAR_FRAMES]
    return np.unique(np.concatenate([near, far]), axis=0)


def _poses_to_navigation(nav: Navigation, poses, priors: Priors | None = None, relief=None) -> Navigation:
    """A copy of ``nav`` with the poses (N, 6, :data:`PARAMETERS` order) in place of its own.

    With ``relief`` the poses' third column is the vehicle's elevation: its
    change from ``priors.altitude`` (the elevation the navigation implied)
    moves ``nav``'s altitude up and its depth (when there is one) down.
    """
    out = nav.subset(np.arange(len(nav)))
    for k, name in enumerate(PARAMETERS):
        setattr(out, name, np.asarray(poses[:, k], dtype=float).copy())
    if relief is not None:
        rise = np.asarray(poses[:, 2], dtype=float) - np.asarray(priors.altitude, dtype=float)
        out.altitude = np.asarray(nav.altitude, dtype=float) + rise
        if nav.depth is not None:
            out.depth = np.asarray(nav.depth, dtype=float) - rise
    out.heading %= 2 * math.pi
    return out


def _reread_elevations(nav: Navigation, poses, priors: Priors, relief: Relief) -> Priors:
    """``priors`` with the elevations the recorded altitudes imply at the poses' positions and attitude."""
    at = _poses_to_navigation(nav, poses)
    at.altitude = np.asarray(nav.altitude, dtype=float).copy()     # the readings, where the frames now are
    return dataclasses.replace(priors, altitude=vehicle_elevation(at, relief))


def optimize_navigation(nav: Navigation, camera: Camera, fixes: dict | None = None, fiducials: dict | None = None,
                        *, nav_sigma: float = 2.0, heading_sigma: float | None = 5.0,
                        attitude_sigma: float = ATTITUDE_SIGMA_DEG, altitude_sigma: float = ALTITUDE_SIGMA_M,
                        motion_sigma: float | None = MOTION_SIGMA_M, motion_heading_sigma: float | None = None,
                        slope_sigma: float | None = SLOPE_SIGMA, slope_step_sigma: float | None = SLOPE_STEP_SIGMA,
                        detector: str = "sift", fallback: bool = True, ecc: bool = True, max_rounds: int = 4,
                        threads: int | None = None, skip_bad_frames: bool = False, force: bool = False,
                        relief: Relief | None = None, progress=None) -> OptimizeResult:
    """Register overlapping frames and globally align the survey (seed section 3.2).

    Parameters
    ----------
    nav : Navigation
    camera : Camera
    fixes, fiducials : dict, optional
        As :func:`lsgis.io.fixes.read_fixes` / :func:`~lsgis.io.fixes.read_fiducials` return them.
    nav_sigma : float
        Navigation x/y sigma, m.
    heading_sigma : float or None
        Heading sigma, degrees; None when the compass is not to be trusted.
    attitude_sigma : float
        Pitch/roll sigma, degrees.
    altitude_sigma : float
        Altitude sigma (with ``relief``: of the vehicle's elevation), m.
    motion_sigma : float or None
        Sigma of the navigation's position increment between consecutive
        frames (over the median step; longer steps' grow as its square root),
        m; None: no relative-motion constraints.
    motion_heading_sigma : float or None
        Sigma of its heading increment, degrees; None: none (a compass's
        white noise makes increments no better than the readings).
    slope_sigma : float or None
        Solve each frame's seafloor as a plane through the point
        ``altitude`` below its camera (the altimeter's range), with slopes
        held to 0 with this sigma (rise per metre); None: a level seafloor
        under every frame (the former model).
    slope_step_sigma : float or None
        With slopes, how close consecutive frames' slopes are held; None: free.
    detector : str
        A key of :data:`lsgis.align.registration.DETECTORS`.
    fallback : bool
        Try a pair the detector cannot register with the other detector.
    ecc : bool
        Then try it by intensity alignment (ECC) from the predicted poses.
    max_rounds : int
        Rounds of overlap prediction, registration and solving at most.
    threads : int, optional
        Registration threads [all cores].
    force : bool
        Return the solution even when its cost is above the navigation's.
    relief : lsgis.core.survey.Relief, optional
        A terrain model (:func:`lsgis.io.dem.load_relief`): each matched
        pixel's ray from the current camera pose is cast onto it
        (``align_poses``' ``terrain``) instead of onto a plane, and the slopes
        (``slope_sigma``, ``slope_step_sigma``) are not solved for. The camera's
        height is the vehicle's elevation (:func:`lsgis.core.survey.vehicle_elevation`:
        ``-depth`` when the navigation has a depth, else the one the recorded
        altitude implies over the terrain, taken again at each round's solved
        positions), held to it with ``altitude_sigma``. The solved elevation's
        change goes into the output's altitude and depth alike.
    progress : callable, optional

    Raises
    ------
    OptimizeError
        No pair could be registered, or the solution is worse than the
        navigation (unless ``force``).
    OptionError
        A sigma <= 0, an unknown detector.
    """
    # Long: rounds of prediction, registration and alignment share their state
    # (poses, pairs tried, matches, constraints); each step is already a call.
    for name, value in (("nav_sigma", nav_sigma), ("attitude_sigma", attitude_sigma),
                        ("altitude_sigma", altitude_sigma), ("heading_sigma", heading_sigma),
                        ("motion_sigma", motion_sigma), ("motion_heading_sigma", motion_heading_sigma),
                        ("slope_sigma", slope_sigma), ("slope_step_sigma", slope_step_sigma)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise OptionError(name, f"must be a positive number, got {value}")
    if max_rounds < 1:
        raise OptionError("max_rounds", f"must be at least 1, got {max_rounds}")
    stages = Stages(progress, {"registering": 8, "aligning": 2})
    survey = prepare_survey(nav, camera, skip_bad_frames=skip_bad_frames, relief=relief)
    if relief is not None:     # the terrain is the seafloor's shape: no planes of their own
        slope_sigma = slope_step_sigma = None
    terrain = None if relief is None else relief.terrain
    options = RegistrationOptions(detector=detector, nav_sigma_m=nav_sigma, fallback=fallback, ecc=ecc).check()
    priors = Priors.from_navigation(survey.nav, nav_sigma=nav_sigma,
                                    heading_sigma=None if heading_sigma is None else math.radians(heading_sigma),
                                    attitude_sigma=math.radians(attitude_sigma), altitude_sigma=altitude_sigma)
    if relief is not None:     # over a terrain the solver's third parameter is the vehicle's elevation
        priors.altitude = vehicle_elevation(survey.nav, relief)
    motion = None if motion_sigma is None else motion_constraints(
        priors, motion_sigma, None if motion_heading_sigma is None else math.radians(motion_heading_sigma),
        time=survey.nav.time)
    if motion is not None and len(motion):
        # A drifting navigation's errors are one random walk along each chain of steps, not
        # independent per frame: the chain as a whole is known to nav_sigma, so each of its L
        # frames pulls with sigma nav_sigma * sqrt(L). Independent pulls would drag the whole
        # survey toward the drift's mean, away from the fixes (measured: 0.18 m of a 1.8 m
        # mean drift over 267 frames with 11 fixes).
        priors.position_sigma = nav_sigma * np.sqrt(motion.segments(len(survey)))
    fix_table = _constraint_positions(fixes, survey, "fixes") if fixes is not None else None
    fid_table = _constraint_positions(fiducials, survey, "fiducials") if fiducials is not None else None
    fix_arg = None if fix_table is None or not len(fix_table["frame"]) else \
        Fixes(fix_table["frame"], fix_table["x"], fix_table["y"], fix_table["sigma"])
    fid_arg = None if fid_table is None or not len(fid_table["frame"]) else \
        Fiducials(fid_table["frame"], fid_table["u"], fid_table["v"], fid_table["x"], fid_table["y"],
                  fid_table["sigma"])

    poses = priors.pose_array()
    corners = survey.footprints - np.stack([survey.nav.x, survey.nav.y], axis=1)[:, None, :]
    footprint_radius = float(np.median(np.max(np.hypot(corners[..., 0], corners[..., 1]), axis=1)))
    tried = np.zeros((0, 2), np.int64)
    parts, reasons, rounds = [], {}, []
    inliers, methods = [], []
    alignment, seconds, solving = None, 0.0, 0.0
    for round_no in range(max_rounds):
        current = _poses_to_navigation(survey.nav, poses, priors, relief)
        H = frame_homography(camera, current.x, current.y, current.altitude, current.heading, current.pitch,
                             current.roll)
        margin = FIRST_ROUND_GROWTH * nav_sigma if round_no == 0 else SOLVED_MARGIN_M
        candidates = predict_pairs(frame_footprints(camera, H), margin, tried=tried)
        if not len(candidates):
            break
        report_round = lambda f, m, r=round_no: stages.report(  # noqa: E731
            "registering", (r + f) / max_rounds, f"round {r + 1}: {m}")
        # The guided search allows the navigation's whole relative error, whatever the growth.
        search = math.sqrt(2) * (nav_sigma if round_no == 0 else SOLVED_MARGIN_M)
        if round_no == 0 and motion is not None:
            # Frames close in time are placed by dead reckoning, to the motion sigma a step
            # and the heading's turn of the footprint: a far tighter search, which is what
            # keeps a low-texture pair (sand) from agreeing on noise.
            steps = np.abs(candidates[:, 1] - candidates[:, 0]).astype(float)
            turn = math.radians(heading_sigma if heading_sigma is not None else 180.0) * footprint_radius
            near = np.sqrt(2.0 * turn ** 2 + steps * motion_sigma ** 2)
            search = np.where(steps <= NEAR_FRAMES, np.minimum(near, search), search)
        matches, report = register_pairs(survey.nav, camera, candidates, predicted=current, sigma_m=search,
                                         options=options, threads=threads or os.cpu_count() or 1,
                                         progress=report_round)
        seconds += report.seconds
        # Pairs whose fallback waited for a tighter search may be predicted again.
        tried = np.concatenate([tried, report.pairs[~report.deferred]])
        for reason, n in report.reasons().items():
            reasons[reason] = reasons.get(reason, 0) + n
        new = int(np.sum(report.accepted))
        rounds.append({"tried": len(report), "accepted": new})
        if new:
            parts.append(matches)
            inliers.append(report.inliers[report.accepted])
            methods.append(report.method[report.accepted])
        if not parts:
            break
        if not new and alignment is not None:
            break
        started = time.perf_counter()
        if relief is not None and survey.nav.depth is None and alignment is not None:
            # The elevation the altitude implies depends on the ground under the vehicle: take it
            # again where the last solve put the frames (drift moves them over the relief).
            priors = _reread_elevations(survey.nav, poses, priors, relief)
        alignment = align_poses(camera, priors, Matches.concatenate(parts), fix_arg, fid_arg, motion,
                                slope_sigma=slope_sigma, slope_step_sigma=slope_step_sigma, terrain=terrain,
                                progress=lambda f, m: stages.report("aligning", f, m))
        solving += time.perf_counter() - started
        rounds[-1]["cost"] = alignment.cost_after
        poses = alignment.pose_array()
        if not new:
            break

    if alignment is None:
        common = ", ".join(f"{n} {r}" for r, n in sorted(reasons.items(), key=lambda kv: -kv[1])) or "none predicted"
        raise OptimizeError(f"{nav.source}: no frame pair could be registered ({len(tried)} pair(s) tried: "
                            f"{common}); do the frames overlap, and do they show texture?")
    if alignment.cost_after > alignment.cost_before and not force:
        raise OptimizeError(f"the optimised poses fit worse than the navigation (cost {alignment.cost_after:.6g} "
                            f"> {alignment.cost_before:.6g}); nothing written (`force` writes them anyway)")
    matches = Matches.concatenate(parts)
    pairs = matches.pairs
    links = {"pairs": pairs,
             "kind": np.where(np.abs(pairs[:, 1] - pairs[:, 0]) == 1, "consecutive", "overlap").astype(object),
             "inliers": np.concatenate(inliers), "points": matches.counts,
             "method": np.concatenate(methods).astype(object),
             "residual_before": alignment.pair_rms_before, "residual_after": alignment.pair_rms_after,
             "weight": alignment.pair_weight}
    optimised = survey.moved(_poses_to_navigation(survey.nav, poses, priors, relief))
    full = nav.subset(np.arange(len(nav)))
    for name in PARAMETERS + (("depth",) if nav.depth is not None else ()):
        getattr(full, name)[survey.index] = getattr(optimised.nav, name)

    def errors(table, before_xy, after_xy):
        if table is None:
            return None
        table["error_before"] = np.hypot(before_xy[:, 0] - table["x"], before_xy[:, 1] - table["y"])
        table["error_after"] = np.hypot(after_xy[:, 0] - table["x"], after_xy[:, 1] - table["y"])
        return table

    start = priors.pose_array()
    if fix_table is not None:
        f = fix_table["frame"]
        fix_table = errors(fix_table, start[f, :2], poses[f, :2])
    if fid_table is not None:
        uv = np.column_stack([fid_table["u"], fid_table["v"]])
        solved = poses if alignment.slope is None else np.column_stack([poses, alignment.slope])
        fid_table = errors(fid_table, ground_points(camera, start, fid_table["frame"], uv, terrain=terrain),
                           ground_points(camera, solved, fid_table["frame"], uv, terrain=terrain))
    stages.report("aligning", 1.0, "optimised")
    registered = sum(r["tried"] for r in rounds)   # a deferred pair retried counts twice
    return OptimizeResult(survey, optimised, full, alignment, links, registered, len(pairs), reasons, rounds,
                          fix_table, fid_table, seconds, solving, priors=priors, motion=motion,
                          matches=matches, fix_constraints=fix_arg)


