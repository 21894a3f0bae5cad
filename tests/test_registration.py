"""Frame-pair registration against the synthetic ground truth.

The truth is synth's own ray caster (:func:`lsgis.testing.synth.ray_cast_image_to_map`,
independent of :mod:`lsgis.core.geometry`) on the poses the frames were rendered
from; the navigation the registration sees carries drift.
"""

import dataclasses

import cv2
import numpy as np
import pytest
import shapely

from lsgis.align.registration import (
    DETECTORS,
    Features,
    RegistrationOptions,
    candidate_pairs,
    detect_features,
    register_pair,
    register_pairs,
)
from lsgis.core.geometry import apply_homography, frame_footprints, frame_homography, ground_sampling_distance
from lsgis.core.survey import prepare_survey
from lsgis.errors import OptionError
from lsgis.io.camera import read_camera
from lsgis.io.images import read_frame
from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import SynthOptions, make_survey, ray_cast_image_to_map

# `make test-fast` skips these: features are detected and matched on rendered frames.
pytestmark = pytest.mark.slow

W, H = 192, 128
#: Attitude, crab, lever arm and an off-centre principal point, on crossing lines.
GRID = dict(frames=60, width=W, height=H, fx=240.0, fy=236.0, cx=99.3, cy=61.7, altitude=4.0, attitude_deg=3.0,
            crab_deg=10.0, lever_arm=(0.3, -0.1, 0.2), spacing=1.0, line_spacing=1.6, pattern="grid",
            nav_drift=1.0, truth=False)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    s = make_survey(tmp_path_factory.mktemp("grid"), SynthOptions(**GRID))
    s["nav"] = read_navigation(s["navigation"])
    s["cam"] = read_camera(s["camera"])
    return s


def true_homography(camera, pose, a, b):
    """``a -> b`` raster homography from synth's ray caster on the true poses."""
    Ga, ca = ray_cast_image_to_map(camera, pose, a)
    Gb, cb = ray_cast_image_to_map(camera, pose, b)
    shift = np.array([[1, 0, ca[0] - cb[0]], [0, 1, ca[1] - cb[1]], [0, 0, 1.0]])
    return np.linalg.inv(Gb.astype(float)) @ shift @ Ga.astype(float)


def error_over_overlap(H_fit, H_true, camera):
    """Largest distance between the two homographies over the true overlap, pixels."""
    g = np.stack(np.meshgrid(np.linspace(0, camera.width, 25), np.linspace(0, camera.height, 17)), -1).reshape(-1, 2)
    truth = apply_homography(H_true[None], g)[0]
    inside = np.all((truth >= 0) & (truth <= [camera.width, camera.height]), axis=1)
    assert inside.sum() > 20
    return np.linalg.norm(apply_homography(H_fit[None], g[inside])[0] - truth[inside], axis=1).max()


def some_pairs(s):
    """Consecutive pairs, adjacent-line pairs (180 deg) and crossovers (90 deg), by the true footprints."""
    pose = s["pose"]
    Ht = frame_homography(s["cam"], pose["x"], pose["y"], pose["altitude"], pose["heading"], pose["pitch"],
                          pose["roll"])
    polys = shapely.polygons(frame_footprints(s["cam"], Ht))
    pairs = candidate_pairs(frame_footprints(s["cam"], Ht), consecutive=False)
    share = shapely.area(shapely.intersection(polys[pairs[:, 0]], polys[pairs[:, 1]])) / shapely.area(polys[0])
    turn = np.degrees(np.abs((pose["heading"][pairs[:, 1]] - pose["heading"][pairs[:, 0]] + np.pi) % (2 * np.pi)
                             - np.pi))
    good = share > 0.3
    kinds = {"consecutive": good & (pairs[:, 1] == pairs[:, 0] + 1), "reversed": good & (turn > 150),
             "crossing": good & (np.abs(turn - 90) < 30)}
    return {k: pairs[m][:6] for k, m in kinds.items()}


def test_fitted_homography_matches_the_truth(grid):
    kinds = some_pairs(grid)
    pairs = np.concatenate(list(kinds.values()))
    assert all(len(v) >= 3 for v in kinds.values()), {k: len(v) for k, v in kinds.items()}
    matches, report = register_pairs(grid["nav"], grid["cam"], pairs)
    assert report.accepted.all(), report.reason
    errors = np.array([error_over_overlap(report.H[p], true_homography(grid["cam"], grid["pose"], a, b), grid["cam"])
                       for p, (a, b) in enumerate(pairs)])
    # Measured: max 0.12 px (consecutive, 180 and 90 degree pairs alike).
    assert errors.max() < 0.5, errors
    assert np.all(report.rms < 0.5) and np.all(report.overlap > 0.2)


def test_correspondences_meet_on_the_seafloor_under_true_poses(grid):
    pairs = np.concatenate(list(some_pairs(grid).values()))
    matches, report = register_pairs(grid["nav"], grid["cam"], pairs, options=RegistrationOptions(keep_points=8))
    np.testing.assert_array_equal(matches.pairs, report.pairs[report.accepted])
    assert np.all(matches.counts == np.minimum(8, report.inliers[report.accepted]))
    pose = grid["pose"]
    Ht = frame_homography(grid["cam"], pose["x"], pose["y"], pose["altitude"], pose["heading"], pose["pitch"],
                          pose["roll"])
    a = matches.pairs[matches.pair_of_point, 0]
    b = matches.pairs[matches.pair_of_point, 1]
    ground_a = apply_homography(np.linalg.inv(Ht[a]), matches.points_a[:, None, :])[:, 0]
    ground_b = apply_homography(np.linalg.inv(Ht[b]), matches.points_b[:, None, :])[:, 0]
    gsd = ground_sampling_distance(grid["cam"], pose["altitude"][a])
    assert np.max(np.linalg.norm(ground_a - ground_b, axis=1) / gsd) < 1.0
    # The kept points are spread: each pair's span is a good part of the frame.
    for p in range(len(matches)):
        pts = matches.points_a[matches.pair_of_point == p]
        assert np.ptp(pts, axis=0).max() > 0.3 * W


def test_distorted_camera_registers_in_ideal_pixels(tmp_path):
    s = make_survey(tmp_path, SynthOptions(frames=5, width=W, height=H, fx=200.0, fy=200.0, altitude=4.0,
                                           distortion=(-0.25, 0.08, 0.001, -0.001, 0.0), spacing=1.0, truth=False))
    nav, cam = read_navigation(s["navigation"]), read_camera(s["camera"])
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 2]])
    _, report = register_pairs(nav, cam, pairs)
    assert report.accepted.all(), report.reason
    errors = [error_over_overlap(report.H[p], true_homography(cam, s["pose"], a, b), cam)
              for p, (a, b) in enumerate(pairs)]
    assert max(errors) < 0.5, errors


def test_crossovers_are_predicted_and_accepted(grid):
    nav, cam = grid["nav"], grid["cam"]
    survey = prepare_survey(nav, cam)
    # The recorded navigation drifts by 1 m (std) over the survey.
    pairs = candidate_pairs(survey, sigma_m=1.0, consecutive=True)
    turn = np.abs((nav.heading[pairs[:, 1]] - nav.heading[pairs[:, 0]] + np.pi) % (2 * np.pi) - np.pi)
    cross = pairs[np.abs(np.degrees(turn) - 90) < 30]
    assert len(cross) >= 100
    cross = cross[::4]  # a sample keeps the test short
    _, report = register_pairs(nav, cam, cross, predicted=nav, sigma_m=1.0)
    pose = grid["pose"]
    truth = np.array([true_homography(cam, pose, a, b) for a, b in cross])
    corners = np.array([[0, 0], [W, 0], [W, H], [0, H]], float)
    mapped = apply_homography(truth, corners)
    share = np.array([shapely.area(shapely.intersection(shapely.Polygon(m), shapely.Polygon(corners))) / (W * H)
                      for m in mapped])
    big = share > 0.25
    assert big.sum() >= 5
    assert report.accepted[big].mean() >= 0.8, report.reason[big]
    assert not report.accepted[share < 0.05].any()
    for p in np.flatnonzero(report.accepted):
        # Small overlaps extrapolate to their far corners: measured 0.52 px at 12%.
        assert error_over_overlap(report.H[p], truth[p], cam) < (0.5 if share[p] > 0.25 else 1.0)


def test_noise_and_uniform_frames_are_rejected_with_reasons(grid, tmp_path):
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "noise.png"), rng.integers(0, 256, (H, W), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "noise2.png"), rng.integers(0, 256, (H, W), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((H, W), 128, np.uint8))
    paths = [grid["nav"].paths[0], tmp_path / "noise.png", tmp_path / "grey.png", tmp_path / "noise2.png"]
    pairs = [[0, 1], [0, 2], [1, 2], [1, 3]]
    matches, report = register_pairs(paths, grid["cam"], pairs)
    assert not report.accepted.any() and len(matches) == 0
    assert report.reason[1].startswith("too few features") and report.reason[2].startswith("too few features")
    assert report.reason[0].startswith(("too few matches", "too few inliers"))
    assert report.reason[3].startswith(("too few matches", "too few inliers"))
    assert np.isnan(report.H[1]).all()


def test_non_overlapping_pair_is_rejected(grid):
    nav = grid["nav"]
    far = int(np.argmax(np.hypot(nav.x - nav.x[0], nav.y - nav.y[0])))
    _, report = register_pairs(nav, grid["cam"], [[0, far]])
    assert not report.accepted[0] and report.reason[0]
    assert report.reasons()


def _akaze_available():
    return hasattr(cv2, "AKAZE_create") or hasattr(getattr(cv2, "xfeatures2d", None), "AKAZE_create")


@pytest.fixture(scope="module")
def line(tmp_path_factory):
    """Larger frames on two lines: AKAZE finds too few keypoints in 192 x 128."""
    s = make_survey(tmp_path_factory.mktemp("line"), SynthOptions(
        frames=8, width=384, height=256, fx=480.0, fy=472.0, altitude=4.0, attitude_deg=3.0, crab_deg=10.0,
        spacing=1.0, line_spacing=1.4, frames_per_line=4, truth=False))
    s["nav"], s["cam"] = read_navigation(s["navigation"]), read_camera(s["camera"])
    return s


@pytest.mark.parametrize("detector, tolerance", [("sift", 0.5), ("orb", 1.0), ("akaze", 1.0)])
def test_each_detector_registers_consecutive_and_reversed_frames(line, detector, tolerance):
    options = RegistrationOptions(detector=detector)
    if detector == "akaze" and not _akaze_available():
        # OpenCV 5 moved AKAZE to opencv-contrib: a clear error before any work.
        with pytest.raises(OptionError, match="no AKAZE"):
            options.check()
        return
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [2, 5], [1, 6]])
    _, report = register_pairs(line["nav"], line["cam"], pairs, options=options)
    assert report.accepted.all(), report.reason
    errors = [error_over_overlap(report.H[p], true_homography(line["cam"], line["pose"], a, b), line["cam"])
              for p, (a, b) in enumerate(pairs)]
    # Measured max: SIFT 0.03 px, ORB 0.3 px (integer FAST corners), AKAZE 0.34 px (OpenCV 4.14).
    assert max(errors) < tolerance, errors


def test_guided_search_rejects_planted_wrong_matches(grid):
    """A consistent set of wrong matches (what repetitive texture makes) wins unguided, not guided."""
    nav, cam, pose = grid["nav"], grid["cam"], grid["pose"]
    options = RegistrationOptions()
    fa, fb = (detect_features(read_frame(nav.paths[k]), cam, options) for k in (0, 1))
    truth = true_homography(cam, pose, 0, 1)
    # Every keypoint of a also appears in b, identical, 60 px off its true place.
    planted = apply_homography(truth[None], fa.points)[0] + [60.0, 30.0]
    fb2 = Features(np.vstack([fb.points, planted]), np.vstack([fb.descriptors, fa.descriptors]))
    unguided = register_pair(fa, fb2, cam, options)
    assert not unguided.accepted or error_over_overlap(unguided.H, truth, cam) > 20
    guided = register_pair(fa, fb2, cam, options, predicted_H=truth, radius_px=25.0)
    assert guided.accepted, guided.reason
    assert error_over_overlap(guided.H, truth, cam) < 0.5


def test_guided_search_rejects_a_pair_outside_the_navigation_uncertainty(grid):
    nav, cam = grid["nav"], grid["cam"]
    wrong = dataclasses.replace(nav, x=nav.x + np.where(np.arange(len(nav)) == 1, 1.5, 0.0))
    _, report = register_pairs(nav, cam, [[0, 1]], predicted=wrong, sigma_m=0.05)
    assert not report.accepted[0]
    assert "of the navigation's prediction" in report.reason[0]
    _, report = register_pairs(nav, cam, [[0, 1]], predicted=wrong, sigma_m=1.0)
    assert report.accepted[0], report.reason[0]


def test_candidate_pairs_grow_with_uncertainty_and_skip_tried():
    sq = lambda x: [[x, 0], [x + 2, 0], [x + 2, 2], [x, 2]]  # noqa: E731
    fp = np.array([sq(0), sq(3), sq(10)], float)  # 1 m between the first two
    assert candidate_pairs(fp, 0.4, consecutive=False).tolist() == []
    assert candidate_pairs(fp, 0.6, consecutive=False).tolist() == [[0, 1]]
    assert candidate_pairs(fp, [0.9, 0.2, 0.0], consecutive=False).tolist() == [[0, 1]]
    assert candidate_pairs(fp, 0.6, tried=[[1, 0]]).tolist() == [[1, 2]]
    with pytest.raises(OptionError):
        candidate_pairs(fp, -1.0)


def test_feature_cache_stays_bounded_and_results_do_not_depend_on_it(grid):
    nav, cam = grid["nav"], grid["cam"]
    pairs = np.array([[k, k + 1] for k in range(8)] + [[0, 7], [1, 6]])
    _, big = register_pairs(nav, cam, pairs)
    _, small = register_pairs(nav, cam, pairs, options=RegistrationOptions(cache_frames=2), threads=2)
    assert big.features_computed == 8 + 1
    assert small.features_computed > big.features_computed
    np.testing.assert_array_equal(big.accepted, small.accepted)
    ok = big.accepted
    np.testing.assert_allclose(big.H[ok], small.H[ok], atol=1e-6)


def test_options_are_checked():
    with pytest.raises(OptionError, match="detector"):
        RegistrationOptions(detector="surf").check()
    with pytest.raises(OptionError, match="ratio"):
        RegistrationOptions(ratio=1.5).check()
    with pytest.raises(OptionError, match="`min_inliers`"):
        RegistrationOptions(min_inliers=3).check()
    assert set(DETECTORS) == {"sift", "orb", "akaze"}
