"""Global alignment (lsgis.align.alignment) against known true poses.

Every problem is built by ``synthetic_problem`` from true poses: its
correspondences are exact projections (plus pixel noise), and the checks
compare the solution with those true poses, not with the solver's own output.
"""

import math

import numpy as np
import pytest

from lsgis.align.alignment import (
    LOSSES,
    Fiducials,
    Fixes,
    Priors,
    _Pattern,
    _Problem,
    align_poses,
    ground_points,
    motion_constraints,
    wrap_angle,
)
from lsgis.align.matches import Matches
from lsgis.core.camera import Camera
from lsgis.core.geometry import apply_homography, frame_homography
from lsgis.errors import OptionError
from lsgis.testing.problems import synthetic_problem


def position_error(poses, truth):
    return np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])


def footprint_centre_error(camera, poses, truth):
    """Seafloor distance between where the image centre lands with ``poses`` and with the truth."""
    idx = np.arange(len(truth))
    centre = np.repeat([[camera.cx, camera.cy]], len(truth), axis=0)
    a = ground_points(camera, poses, idx, centre)
    b = ground_points(camera, truth, idx, centre)
    return np.hypot(*(a - b).T)


def numeric_jacobian(prob, theta, step):
    """Central differences of ``prob``'s residuals at ``theta``, one parameter at a time."""
    columns = []
    for c in range(theta.size):
        e = np.zeros_like(theta)
        e[c] = step
        columns.append((prob.residuals(theta + e) - prob.residuals(theta - e)) / (2 * step))
    return np.column_stack(columns)


def solve(problem, **kw):
    return align_poses(problem.camera, problem.priors, problem.matches, problem.fixes, problem.fiducials, **kw)


@pytest.fixture(scope="module")
def problem():
    """200 frames, 10 lines, drift 2 m, heading noise 4 deg, a fix every 25 frames."""
    return synthetic_problem(200, seed=1)


@pytest.fixture(scope="module")
def solved(problem):
    return solve(problem)


# ---------------------------------------------------------------- geometry and derivatives

def test_ground_points_are_the_inverse_homography():
    rng = np.random.default_rng(0)
    camera = Camera(192, 128, 240.0, 236.0, 99.3, 61.7, lever_arm=(0.3, -0.1, 0.2))
    n = 7
    poses = np.column_stack([rng.uniform(-50, 50, n) + 564300, rng.uniform(-50, 50, n) + 4127100,
                             rng.uniform(3, 12, n), rng.uniform(0, 2 * np.pi, n),
                             rng.normal(0, 0.1, n), rng.normal(0, 0.1, n)])
    uv = rng.random((n, 5, 2)) * [192, 128]
    H = frame_homography(camera, *poses.T)
    want = apply_homography(np.linalg.inv(H), uv)
    got = ground_points(camera, poses, np.repeat(np.arange(n), 5), uv.reshape(-1, 2)).reshape(n, 5, 2)
    np.testing.assert_allclose(got, want, atol=1e-7)


@pytest.mark.parametrize("heading_sigma, with_motion, slopes", [
    (math.radians(5), False, False), (None, False, False), (math.radians(5), True, False), (None, True, False),
    (math.radians(5), False, True), (None, True, True)])
def test_jacobian_matches_finite_differences(heading_sigma, with_motion, slopes):
    p = synthetic_problem(16, 4, lever_arm=(0.3, -0.2, 0.4), n_fiducials=4, n_outliers=1, fix_every=5,
                          heading_sigma=heading_sigma, seed=2)
    # Local coordinates keep central differences precise (UTM values cost 10 digits).
    x0, y0 = p.priors.x.min(), p.priors.y.min()
    priors = Priors(p.priors.x - x0, p.priors.y - y0, p.priors.altitude, p.priors.heading, p.priors.pitch,
                    p.priors.roll, heading_sigma=heading_sigma)
    fixes = Fixes(p.fixes.frame, p.fixes.x - x0, p.fixes.y - y0, p.fixes.sigma)
    f = p.fiducials
    fiducials = Fiducials(f.frame, f.u, f.v, f.x - x0, f.y - y0, f.sigma)
    motion = None
    if with_motion:   # heading increments only where there is a heading prior: both kinds covered
        motion = motion_constraints(priors, 0.05, math.radians(1.0) if heading_sigma else None)
        motion.sigma = motion.sigma * np.linspace(0.5, 2.0, len(motion))
    # With slopes: two more parameters a frame, and steps between consecutive frames' slopes.
    prob = _Problem(p.camera, priors, p.matches, fixes, fiducials, 1.0, motion=motion,
                    slope_sigma=0.1 if slopes else None, slope_step_sigma=0.03 if slopes else None)
    rng = np.random.default_rng(3)
    theta = priors.pose_array() + rng.normal(0, 0.02, (16, 6))
    if slopes:
        theta = np.column_stack([theta, rng.normal(0, 0.05, (16, 2))])
    theta = theta.ravel()
    J = prob.jacobian(theta).toarray()
    numeric = numeric_jacobian(prob, theta, 1e-6)
    assert J.shape == (len(prob.residuals(theta)), (8 if slopes else 6) * 16)
    np.testing.assert_allclose(J, numeric, atol=1e-4 * np.abs(J).max())


@pytest.mark.parametrize("with_motion, slopes", [(False, False), (True, False), (False, True), (True, True)])
def test_normal_equations_are_jt_w_j(with_motion, slopes):
    p = synthetic_problem(20, 5, n_fiducials=3, seed=4)
    motion = motion_constraints(p.priors, 0.05, math.radians(1.0)) if with_motion else None
    prob = _Problem(p.camera, p.priors, p.matches, p.fixes, p.fiducials, 1.0, motion=motion,
                    slope_sigma=0.1 if slopes else None, slope_step_sigma=0.03 if slopes else None)
    poses = p.priors.pose_array() + np.random.default_rng(6).normal(0, 0.01, (20, 6))
    if slopes:
        poses = np.column_stack([poses, np.random.default_rng(7).normal(0, 0.05, (20, 2))])
    w = np.random.default_rng(5).uniform(0.1, 1.0, prob.n_points)
    diag, off, g = prob.normal_blocks(poses, w)
    A = _Pattern(prob.n, prob.block_pairs, prob.k).matrix(diag, off).toarray()
    J = prob.jacobian(poses.ravel()).toarray()
    r = prob.residuals(poses.ravel())
    W = np.ones(len(r))
    W[:2 * prob.n_points] = np.repeat(w, 2)
    np.testing.assert_allclose(A, J.T @ (W[:, None] * J), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(g, J.T @ (W * r), rtol=1e-9, atol=1e-6)


def test_motion_constraints_carry_an_unlinked_frame_with_its_neighbours():
    """A frame without any match keeps its drifted navigation; with the navigation's
    own increments to its neighbours it moves with them (truth: the synthetic poses)."""
    p = synthetic_problem(60, 6, drift=1.0, position_noise=0.0, fix_every=10, seed=7)
    step = np.std(np.diff(p.priors.pose_array()[:, :2] - p.truth[:, :2], axis=0))   # the walk's step, ~0.1 m
    lost = 33
    matches = p.matches.select(np.flatnonzero(~np.any(p.matches.pairs == lost, axis=1)))
    alone = align_poses(p.camera, p.priors, matches, p.fixes)
    carried = align_poses(p.camera, p.priors, matches, p.fixes, motion=motion_constraints(p.priors, step))

    def off_neighbours(a):   # the lost frame's error relative to its neighbours' (what a seam shows)
        e = a.pose_array()[:, :2] - p.truth[:, :2]
        return float(np.hypot(*(e[lost] - 0.5 * (e[lost - 1] + e[lost + 1]))))

    print(f"\n  step {step:.3f} m; frame {lost} off its neighbours: alone {off_neighbours(alone):.3f} m, "
          f"carried {off_neighbours(carried):.3f} m")
    assert off_neighbours(alone) > 3 * step, "baseline: the unlinked frame keeps its drift"
    assert off_neighbours(carried) < 1.5 * step
    assert np.median(position_error(carried.pose_array(), p.truth)) <= \
        1.05 * np.median(position_error(alone.pose_array(), p.truth))


def test_motion_constraints_break_at_gaps():
    x = np.concatenate([np.arange(5.0), 20 + np.arange(5.0)])
    priors = Priors(x, np.zeros(10), np.full(10, 5.0), np.zeros(10), np.zeros(10), np.zeros(10))
    m = motion_constraints(priors, 0.1)
    assert m.pairs.tolist() == [[i, i + 1] for i in range(9) if i != 4]
    timed = motion_constraints(priors, 0.1, time=np.r_[np.arange(5.0), 5.0, 6, 9, 10, 11])
    assert [4, 5] not in timed.pairs.tolist()   # the distance jump breaks it even though the clock ran on
    np.testing.assert_allclose(timed.sigma[timed.pairs[:, 0] == 6], 0.1 * math.sqrt(3))
    with pytest.raises(OptionError, match="sigma_m"):
        motion_constraints(priors, 0.0)


def test_synthetic_correspondences_are_exact_at_the_truth(problem):
    m = problem.matches
    assert np.all(m.counts == 8)
    prob = _Problem(problem.camera, problem.priors, m, None, None, 1.0)
    r = prob.match_residuals(problem.truth) * prob.point_sigma[:, None]
    gsd = 10.0 / 700.0
    # 0.5 px of noise on points_b: about 0.5 px of seafloor per coordinate
    assert np.std(r) == pytest.approx(0.5 * gsd, rel=0.2)


# ---------------------------------------------------------------- solving

def test_solution_against_the_truth(problem, solved):
    r, truth, camera = solved, problem.truth, problem.camera
    assert r.converged and r.iterations < 20
    assert r.cost_after < 0.05 * r.cost_before
    gsd = 10.0 / 700.0
    far = r.pair_rms_before >= 1.0
    assert far.sum() >= 10                                   # pairs the navigation put >= 1 m apart
    assert np.median(r.pair_rms_after[far]) <= 2 * gsd       # now within 2 px
    assert np.median(r.pair_rms_after) <= 1.0 * gsd
    assert np.percentile(r.pair_rms_after, 99) <= 2 * gsd
    before = position_error(problem.priors.pose_array(), truth)
    after = position_error(r.pose_array(), truth)
    sigma = problem.fixes.sigma[0]
    assert np.median(after[problem.fixes.frame]) <= 2 * sigma
    assert np.all(after <= np.maximum(before, 4 * sigma))    # nowhere worse than the navigation
    assert after.max() <= 0.25 * before.max()
    fp = footprint_centre_error(camera, r.pose_array(), truth)
    assert fp.max() <= 0.25 * footprint_centre_error(camera, problem.priors.pose_array(), truth).max()
    assert np.degrees(np.abs(wrap_angle(r.heading - truth[:, 3]))).max() < 1.5
    assert np.all((r.heading >= 0) & (r.heading < 2 * np.pi))
    assert np.all(r.pair_weight > 0.8)
    assert set(r.terms_after) == {"matches", "position", "heading", "attitude", "altitude", "fixes", "fiducials",
                                  "motion"}
    assert sum(r.terms_after.values()) == pytest.approx(r.cost_after)


def test_wrong_pairs_get_low_weight_and_do_not_spoil_the_solution(problem, solved):
    bad = synthetic_problem(200, seed=1, n_outliers=6)
    assert np.array_equal(bad.matches.pairs, problem.matches.pairs)   # same survey, 6 pairs scrambled
    r = solve(bad)
    good = np.setdiff1d(np.arange(len(r.pair_weight)), bad.outlier_pairs)
    assert np.all(r.pair_weight[bad.outlier_pairs] < 0.2)
    assert np.mean(r.pair_weight[good] > 0.8) >= 0.99
    assert set(r.outliers(0.5)) == set(bad.outlier_pairs)
    # against the truth, as good as the solution without them
    fp_bad = footprint_centre_error(bad.camera, r.pose_array(), bad.truth)
    fp_clean = footprint_centre_error(problem.camera, solved.pose_array(), problem.truth)
    assert fp_bad.max() <= fp_clean.max() + 0.03
    assert np.median(r.pair_rms_after[good]) <= 10.0 / 700.0


def test_pair_unit_discounts_wrong_pairs_whole():
    bad = synthetic_problem(200, seed=1, n_outliers=6)
    r = solve(bad, robust_unit="pair")
    assert r.converged
    assert np.all(r.pair_weight[bad.outlier_pairs] < 1e-3)
    good = np.setdiff1d(np.arange(len(r.pair_weight)), bad.outlier_pairs)
    assert np.all(r.pair_weight[good] > 0.8)
    assert np.median(r.pair_rms_after[good]) <= 10.0 / 700.0


def test_point_unit_keeps_a_pair_with_one_wrong_point(problem):
    m = problem.matches
    points_b = m.points_b.copy()
    hit = np.arange(0, len(m.pairs), 10)                    # every 10th pair: its first point is wrong
    points_b[8 * hit, 0] = (points_b[8 * hit, 0] + 150.0) % 576.0   # 150 or 426 px off
    broken = Matches(m.pairs, m.pair_of_point, m.points_a, points_b)
    point = align_poses(problem.camera, problem.priors, broken, problem.fixes)
    pair = align_poses(problem.camera, problem.priors, broken, problem.fixes, robust_unit="pair")
    assert np.all(point.pair_weight[hit] > 0.75)            # 7 of 8 points kept
    assert np.all(pair.pair_weight[hit] < 0.1)              # the whole pair dropped
    assert np.median(point.pair_rms_after) < np.median(pair.pair_rms_after) + 1e-3


def test_plain_least_squares_is_dragged_by_wrong_pairs():
    bad = synthetic_problem(200, seed=1, n_outliers=6)
    r = solve(bad, loss="linear")
    good = np.setdiff1d(np.arange(len(r.pair_weight)), bad.outlier_pairs)
    assert np.percentile(r.pair_rms_after[good], 99) > 3 * 10.0 / 700.0   # why the robust loss exists


@pytest.mark.parametrize("loss", sorted(LOSSES))
def test_every_loss_solves_a_clean_problem(problem, loss):
    r = solve(problem, loss=loss)
    assert r.converged
    assert np.median(r.pair_rms_after) <= 10.0 / 700.0


def test_fixes_pull_the_absolute_position():
    # A navigation 5 m off everywhere, and said to be good to 10 m only (with
    # the default 2 m its 150 frames would outvote the 6 fixes' 0.1 m by 6%).
    p = synthetic_problem(150, seed=6, drift=0.0, position_noise=0.05)
    shifted = Priors(p.priors.x + 4.0, p.priors.y - 3.0, p.priors.altitude, p.priors.heading, p.priors.pitch,
                     p.priors.roll, nav_sigma=10.0)
    with_fixes = align_poses(p.camera, shifted, p.matches, p.fixes)
    without = align_poses(p.camera, shifted, p.matches)
    assert np.median(position_error(without.pose_array(), p.truth)) > 4.5     # matches cannot see it
    assert np.median(position_error(with_fixes.pose_array(), p.truth)) < 0.15
    assert np.median(with_fixes.pair_rms_after) <= 10.0 / 700.0


def test_fiducials_place_the_survey():
    p = synthetic_problem(150, seed=5, fix_every=None, n_fiducials=12, drift=0.0, position_noise=0.05)
    shifted = Priors(p.priors.x + 3.0, p.priors.y, p.priors.altitude, p.priors.heading, p.priors.pitch,
                     p.priors.roll)
    r = align_poses(p.camera, shifted, p.matches, fiducials=p.fiducials)
    fp = footprint_centre_error(p.camera, r.pose_array(), p.truth)
    assert np.median(fp) < 0.15 and fp.max() < 0.4
    assert r.terms_after["fiducials"] < 0.05 * r.terms_before["fiducials"]


def test_broken_compass_heading_from_matches_and_positions():
    p = synthetic_problem(150, seed=4, heading_noise_deg=20.0, heading_sigma=None)
    assert np.degrees(np.abs(wrap_angle(p.priors.heading - p.truth[:, 3]))).max() > 40
    r = solve(p)
    assert r.converged
    assert r.terms_after["heading"] == 0.0
    assert np.degrees(np.abs(wrap_angle(r.heading - p.truth[:, 3]))).max() < 1.5
    assert np.median(r.pair_rms_after) <= 10.0 / 700.0


def test_no_matches_returns_the_priors():
    p = synthetic_problem(40, seed=7)
    r = align_poses(p.camera, p.priors, Matches.empty())
    assert r.cost_before == r.cost_after == 0.0
    np.testing.assert_array_equal(r.pose_array(), p.priors.pose_array())
    assert len(r.pair_rms_before) == len(r.pair_weight) == 0
    r0 = align_poses(p.camera, p.priors, p.matches, p.fixes, max_iterations=0)
    np.testing.assert_array_equal(r0.pose_array(), p.priors.pose_array())
    assert r0.cost_after == r0.cost_before and r0.iterations == 0


def test_frames_without_any_constraint_on_heading_stay_put():
    p = synthetic_problem(40, seed=8, heading_sigma=None)
    keep = ~np.any(p.matches.pairs == 39, axis=1)        # frame 39: no match, no heading prior
    r = align_poses(p.camera, p.priors, p.matches.select(keep), p.fixes)
    assert r.heading[39] == pytest.approx(p.priors.heading[39])
    assert np.all(np.isfinite(r.pose_array()))


def test_progress_reports_fractions():
    p = synthetic_problem(40, seed=9)
    seen = []
    align_poses(p.camera, p.priors, p.matches, p.fixes, progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(0.0 <= f <= 1.0 for f in fractions) and fractions == sorted(fractions)
    assert all(isinstance(m, str) and m.startswith("alignment") for _, m in seen)


# ---------------------------------------------------------------- bad arguments

def _bad(p, what):
    priors, matches, fixes, fiducials, kw = p.priors, p.matches, p.fixes, None, {}
    n = len(priors.x)
    if what == "pair out of range":
        matches = Matches(np.vstack([matches.pairs, [[0, n]]]), matches.pair_of_point, matches.points_a,
                          matches.points_b)
    elif what == "self pair":
        matches = Matches(np.vstack([matches.pairs, [[3, 3]]]), matches.pair_of_point, matches.points_a,
                          matches.points_b)
    elif what == "fix out of range":
        fixes = Fixes([0, n + 2], [1.0, 2.0], [1.0, 2.0], [0.1, 0.1])
    elif what == "fix sigma zero":
        fixes = Fixes([0, 1], [1.0, 2.0], [1.0, 2.0], [0.1, 0.0])
    elif what == "fiducial sigma negative":
        fiducials = Fiducials([0], [1.0], [1.0], [0.0], [0.0], [-1.0])
    elif what == "fiducial lengths":
        fiducials = Fiducials([0, 1], [1.0], [1.0, 2.0], [0.0, 0.0], [0.0, 0.0], 0.1)
    elif what == "nav sigma":
        priors = Priors(priors.x, priors.y, priors.altitude, priors.heading, priors.pitch, priors.roll, nav_sigma=0)
    elif what == "prior lengths":
        priors = Priors(priors.x[:-1], priors.y, priors.altitude, priors.heading, priors.pitch, priors.roll)
    elif what == "prior nan":
        x = priors.x.copy()
        x[2] = np.nan
        priors = Priors(x, priors.y, priors.altitude, priors.heading, priors.pitch, priors.roll)
    elif what == "loss":
        kw = {"loss": "cauchyy"}
    elif what == "match sigma":
        kw = {"match_sigma_px": 0.0}
    elif what == "iterations":
        kw = {"max_iterations": -1}
    elif what == "robust unit":
        kw = {"robust_unit": "frame"}
    return align_poses, (p.camera, priors, matches, fixes, fiducials), kw


@pytest.mark.parametrize("what, message", [
    ("pair out of range", "outside 0..39"), ("self pair", "with itself"), ("fix out of range", "outside 0..39"),
    ("fix sigma zero", "fixes.sigma: must be > 0"), ("fiducial sigma negative", "fiducials.sigma"),
    ("fiducial lengths", "fiducials.u: 1 values for 2"), ("nav sigma", "priors.nav_sigma"),
    ("prior lengths", "priors.y: 40 values for 39 frames"), ("prior nan", "priors.x: must be finite"),
    ("loss", "unknown 'cauchyy'"), ("match sigma", "match_sigma_px"), ("iterations", "max_iterations"),
    ("robust unit", "robust_unit"),
])
def test_bad_arguments_raise_option_error(what, message):
    p = synthetic_problem(40, seed=10)
    fn, args, kw = _bad(p, what)
    with pytest.raises(OptionError, match=message):
        fn(*args, **kw)


# ---------------------------------------------------------------- a seafloor plane per frame (relief)

def test_ground_points_on_a_sloping_plane():
    """With slopes, a pixel lands where its ray (through the level-plane point) meets the tilted plane."""
    camera = Camera(576, 384, 700.0, 700.0)
    pose = np.array([[100.0, 200.0, 8.0, 0.4, 0.03, -0.02]])
    slope = np.array([[0.12, -0.05]])
    uv = np.array([[10.0, 20.0], [288.0, 192.0], [560.0, 370.0]])
    frame = np.zeros(3, np.int64)
    level = ground_points(camera, pose, frame, uv)
    tilted = ground_points(camera, np.column_stack([pose, slope]), frame, uv)
    # The camera centre is 8 m above the plane's anchor, directly below it; the level plane is z = -8.
    centre = np.array([100.0, 200.0, 0.0])
    ray = np.column_stack([level - centre[:2], np.full(3, -8.0)])
    t = 8.0 / (8.0 + ray[:, 0] * slope[0, 0] + ray[:, 1] * slope[0, 1])   # centre + t ray on the plane
    np.testing.assert_allclose(tilted, centre[:2] + t[:, None] * ray[:, :2], atol=1e-9)
    np.testing.assert_allclose(ground_points(camera, np.column_stack([pose, [[0.0, 0.0]]]), frame, uv), level)


def _terrain(relief):
    """Seafloor height (m, up) of a hilly terrain with a scarp, ``relief`` m high; 0: flat."""
    def height(e, n):
        hills = 0.25 * relief * (np.sin(2 * np.pi * e / 9.0) + np.cos(2 * np.pi * n / 7.0 + 1.0))
        return hills + 0.5 * relief * np.tanh((e - n + 4.0) / 0.3)
    return height


def relief_problem(relief, seed=0):
    """A survey over ``_terrain(relief)``, its correspondences by ray casting onto the terrain.

    The vehicle flies at a smooth height; its altimeter gives the range straight down to the
    terrain (plus 2 cm of noise); pitch and roll readings are the truth plus 0.1 degree of noise.
    Nothing here uses the alignment's own projection: each pixel of frame a is cast onto the
    terrain with the true pose and projected into frame b through the pinhole model.
    """
    from lsgis.core.geometry import R_BC, rotation_body_to_ned

    p = synthetic_problem(120, 12, altitude=6.0, spacing=1.5, line_spacing=3.0, cross_fraction=1.0,
                          fix_every=30, fix_sigma=0.02, drift=1.0, position_noise=0.0, seed=seed)
    rng = np.random.default_rng(seed + 100)
    camera, truth, terrain = p.camera, p.truth.copy(), _terrain(relief)
    x0, y0 = truth[:, 0].min(), truth[:, 1].min()
    truth[:, 0] -= x0
    truth[:, 1] -= y0
    height = truth[:, 2].copy()                                  # camera height above the datum
    truth[:, 2] = height - terrain(truth[:, 0], truth[:, 1])     # the altimeter's range
    R = rotation_body_to_ned(truth[:, 3], truth[:, 4], truth[:, 5])
    M = R @ R_BC @ np.linalg.inv(camera.K)                       # pixel -> NED ray
    pairs, pa, pb, pop = [], [], [], []
    for a, b in p.matches.pairs:
        uv = rng.random((40, 2)) * [camera.width, camera.height]
        ray = np.einsum("ij,kj->ki", M[a], np.column_stack([uv, np.ones(len(uv))]))
        t = np.full(len(uv), truth[a, 2] / ray[0, 2])
        for _ in range(30):                                      # fixed point: height along the ray = terrain
            e, n = truth[a, 0] + t * ray[:, 1], truth[a, 1] + t * ray[:, 0]
            t = (height[a] - terrain(e, n)) / ray[:, 2]
        ned = np.column_stack([n - truth[b, 1], e - truth[b, 0], height[b] - terrain(e, n)])
        q = np.einsum("ij,kj->ki", np.linalg.inv(M[b]), ned)
        uvb = q[:, :2] / q[:, 2:]
        inside = np.all((uvb > 0) & (uvb < [camera.width, camera.height]), axis=1)
        if inside.sum() >= 8:
            k = np.flatnonzero(inside)[:8]
            pop.append(np.full(8, len(pairs)))
            pairs.append((a, b))
            pa.append(uv[k])
            pb.append(uvb[k] + rng.normal(0.0, 0.3, (8, 2)))
    matches = Matches(np.array(pairs), np.concatenate(pop), np.concatenate(pa), np.concatenate(pb))
    nav = p.priors.pose_array()
    nav[:, 0] -= x0
    nav[:, 1] -= y0
    nav[:, 2] = truth[:, 2] + rng.normal(0.0, 0.02, len(truth))
    nav[:, 4:] = truth[:, 4:] + rng.normal(0.0, math.radians(0.1), (len(truth), 2))
    priors = Priors(*nav.T, nav_sigma=1.0, attitude_sigma=math.radians(0.5), altitude_sigma=0.05)
    fixes = Fixes(p.fixes.frame, p.fixes.x - x0, p.fixes.y - y0, p.fixes.sigma)
    return camera, truth, priors, matches, fixes, motion_constraints(priors, 0.05)


@pytest.fixture(scope="module")
def relief_solutions():
    out = {}
    for relief in (0.0, 0.6):
        camera, truth, priors, matches, fixes, motion = relief_problem(relief)
        for name, kw in (("level", {}), ("slopes", dict(slope_sigma=0.1, slope_step_sigma=0.05))):
            r = align_poses(camera, priors, matches, fixes, None, motion, **kw)
            out[relief, name] = (r, truth, camera)
    return out


def test_seafloor_slopes_keep_relief_out_of_the_positions(relief_solutions):
    """Over relief the level-plane model turns slopes into camera tilt and moves the frames; a plane
    per frame keeps the attitude with its sensor and the positions near the truth."""
    level, truth, camera = relief_solutions[0.6, "level"]
    slopes = relief_solutions[0.6, "slopes"][0]
    e_level = np.median(position_error(level.pose_array(), truth))
    e_slopes = np.median(position_error(slopes.pose_array(), truth))
    assert e_slopes < 0.6 * e_level, (e_slopes, e_level)
    tilt = [np.median(np.abs(np.degrees(r.pose_array()[:, 4:] - truth[:, 4:]))) for r in (level, slopes)]
    assert tilt[1] < tilt[0]
    assert slopes.slope is not None and level.slope is None
    assert np.median(footprint_centre_error(camera, slopes.pose_array(), truth)) < \
        0.6 * np.median(footprint_centre_error(camera, level.pose_array(), truth))


def test_seafloor_slopes_cost_a_flat_survey_little(relief_solutions):
    """On flat ground the slopes solve near 0; the frame's keystone no longer tells its tilt (the
    slope takes it), so the attitude rests on its sensor: 33 -> 43 mm here, with 0.3 px matches."""
    level, truth, camera = relief_solutions[0.0, "level"]
    slopes = relief_solutions[0.0, "slopes"][0]
    e_level = np.median(position_error(level.pose_array(), truth))
    e_slopes = np.median(position_error(slopes.pose_array(), truth))
    assert e_slopes < 1.4 * e_level and e_slopes < 0.05, (e_slopes, e_level)
    assert np.max(np.hypot(*slopes.slope.T)) < 0.02      # a flat seafloor solves as nearly level
