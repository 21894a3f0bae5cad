"""Synthetic alignment problems with known poses: the solver's test data (not used by the solver)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lsgis.align.alignment import PARAMETERS, Fiducials, Fixes, Priors, ground_points
from lsgis.align.matches import Matches
from lsgis.core.camera import Camera
from lsgis.core.geometry import frame_homography
from lsgis.testing.synth import SynthOptions, lawnmower


@dataclass
class SyntheticProblem:
    """An alignment problem built from known true poses (see :func:`synthetic_problem`).

    Attributes
    ----------
    camera : Camera
    truth : ndarray, shape (N, 6)
        The true poses, :data:`PARAMETERS` order.
    priors : Priors
        The corrupted navigation.
    matches : Matches
    fixes : Fixes or None
    fiducials : Fiducials or None
    outlier_pairs : ndarray of int
        Rows of ``matches.pairs`` whose correspondences are random.
    frames_per_line : int
    """

    camera: Camera
    truth: np.ndarray
    priors: Priors
    matches: Matches
    fixes: Fixes | None
    fiducials: Fiducials | None
    outlier_pairs: np.ndarray
    frames_per_line: int


def synthetic_problem(frames: int = 200, frames_per_line: int | None = None, *, width: int = 576,
                      height: int = 384, fx: float = 700.0, fy: float = 700.0, lever_arm=(0.0, 0.0, 0.0),
                      altitude: float = 10.0, spacing: float = 3.0, line_spacing: float = 6.0,
                      attitude_deg: float = 2.0, crab_deg: float = 5.0, cross_fraction: float = 0.4,
                      points_per_pair: int = 8, point_noise_px: float = 0.5, drift: float = 2.0,
                      position_noise: float = 0.3, heading_noise_deg: float = 4.0,
                      attitude_noise_deg: float = 0.5, altitude_noise: float = 0.1, fix_every: int | None = 25,
                      fix_sigma: float = 0.1, n_fiducials: int = 0, fiducial_sigma: float = 0.05,
                      n_outliers: int = 0, seed: int = 0, **prior_sigmas) -> SyntheticProblem:
    """A lawnmower survey with exact correspondences and a corrupted navigation.

    True poses come from :func:`lsgis.testing.synth.lawnmower` (north-south lines,
    smooth crab, attitude and altitude wobble). Pairs are consecutive frames
    plus a random ``cross_fraction`` of the frames facing each other on
    adjacent lines. Each pair's points are random pixels of frame ``a`` inside
    frame ``b``'s view, projected to the seafloor with the true pose of ``a``
    and back into ``b`` with the true pose of ``b``, plus Gaussian noise of
    ``point_noise_px`` per coordinate. The navigation is the truth plus a 2-D
    random walk whose largest excursion is ``drift`` metres, white position
    noise, and heading, attitude and altitude noise; a fix every ``fix_every``
    frames is the true position plus noise of ``fix_sigma``. ``n_outliers``
    pairs get random correspondences. Extra keywords go to :class:`Priors`.
    """
    rng = np.random.default_rng(seed)
    per_line = frames_per_line or max(2, int(round(math.sqrt(frames * line_spacing / spacing))))
    opts = SynthOptions(frames=frames, width=width, height=height, fx=fx, fy=fy, lever_arm=tuple(lever_arm),
                        altitude=altitude, attitude_deg=attitude_deg, crab_deg=crab_deg, spacing=spacing,
                        line_spacing=line_spacing, frames_per_line=per_line, seed=seed)
    camera = opts.camera()
    truth = np.column_stack([lawnmower(opts, rng)[name] for name in PARAMETERS])
    n = frames

    # pairs: consecutive, and frames facing each other on adjacent lines
    i = np.arange(n)
    line, k = i // per_line, i % per_line
    j = (line + 1) * per_line + (per_line - 1 - k)
    cross = (j < n) & (j != i + 1) & (rng.random(n) < cross_fraction)
    pairs = np.concatenate([np.column_stack([i[:-1], i[1:]]), np.column_stack([i[cross], j[cross]])])
    matches, kept = _synthetic_matches(camera, truth, pairs, points_per_pair, point_noise_px, rng)
    outliers = np.sort(rng.choice(len(matches.pairs), size=min(n_outliers, len(matches.pairs)), replace=False))
    if len(outliers):
        bad = np.isin(matches.pair_of_point, outliers)
        matches.points_b[bad] = rng.random((int(bad.sum()), 2)) * [width, height]

    # the navigation: truth + drift + noise
    walk = np.cumsum(rng.standard_normal((n, 2)), axis=0)
    walk -= walk[0]
    peak = np.max(np.hypot(walk[:, 0], walk[:, 1]))
    nav = truth.copy()
    nav[:, :2] += walk * (drift / peak if peak > 0 else 0.0) + rng.normal(0.0, position_noise, (n, 2))
    nav[:, 2] += rng.normal(0.0, altitude_noise, n)
    nav[:, 3] = (nav[:, 3] + rng.normal(0.0, math.radians(heading_noise_deg), n)) % (2 * math.pi)
    nav[:, 4:] += rng.normal(0.0, math.radians(attitude_noise_deg), (n, 2))
    priors = Priors(*nav.T, **prior_sigmas)

    fixes = None
    if fix_every:
        f = np.arange(0, n, fix_every)
        xy = truth[f, :2] + rng.normal(0.0, fix_sigma, (len(f), 2))
        fixes = Fixes(f, xy[:, 0], xy[:, 1], np.full(len(f), fix_sigma))
    fiducials = None
    if n_fiducials:
        f = rng.integers(0, n, n_fiducials)
        uv = rng.random((n_fiducials, 2)) * [width, height]
        xy = ground_points(camera, truth, f, uv) + rng.normal(0.0, fiducial_sigma, (n_fiducials, 2))
        fiducials = Fiducials(f, uv[:, 0], uv[:, 1], xy[:, 0], xy[:, 1], np.full(n_fiducials, fiducial_sigma))
    return SyntheticProblem(camera, truth, priors, matches, fixes, fiducials, outliers, per_line)


def _synthetic_matches(camera, truth, pairs, count, noise_px, rng, rounds=20):
    """``count`` exact correspondences per pair (pairs without enough overlap dropped)."""
    H = frame_homography(camera, *truth.T)
    size = np.array([camera.width, camera.height], dtype=float)
    pa = np.full((len(pairs), count, 2), np.nan)
    pb = np.full((len(pairs), count, 2), np.nan)
    have = np.zeros(len(pairs), dtype=np.int64)
    c = 4 * count
    for _ in range(rounds):
        todo = np.flatnonzero(have < count)
        if not len(todo):
            break
        ua = rng.random((len(todo), c, 2)) * size
        g = ground_points(camera, truth, np.repeat(pairs[todo, 0], c), ua.reshape(-1, 2))
        hom = np.einsum("kij,kj->ki", H[np.repeat(pairs[todo, 1], c)], np.column_stack([g, np.ones(len(g))]))
        ub = (hom[:, :2] / hom[:, 2:]).reshape(len(todo), c, 2)
        # (the sign of hom[:, 2] says nothing: frame_homography scales H by H[2, 2])
        inside = np.all((ub > 1.0) & (ub < size - 1.0), axis=2)
        order = np.argsort(~inside, axis=1, kind="stable")       # valid candidates first
        ua = np.take_along_axis(ua, order[..., None], axis=1)
        ub = np.take_along_axis(ub, order[..., None], axis=1)
        n_valid = inside.sum(axis=1)
        h = have[todo]
        for slot in range(count):   # over the few points of a pair, not over pairs
            t = slot - h
            ok = (t >= 0) & (t < n_valid)
            rows = todo[ok]
            pa[rows, slot] = ua[ok, t[ok]]
            pb[rows, slot] = ub[ok, t[ok]]
        have[todo] = np.minimum(count, h + n_valid)
    keep = have >= count
    kp = int(keep.sum())
    pa, pb = pa[keep].reshape(-1, 2), pb[keep].reshape(-1, 2)
    pb = pb + rng.normal(0.0, noise_px, pb.shape)
    return Matches(pairs[keep], np.repeat(np.arange(kp), count), pa, pb), keep
