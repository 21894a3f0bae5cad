"""Geometry against independent numbers: the worked vectors of docs/geometry.md and hand trigonometry."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lsgis.core.camera import Camera
from lsgis.core.geometry import (
    apply_homography,
    camera_centres,
    frame_footprints,
    frame_homography,
    horizon_frames,
    polygon_areas,
    principal_points_on_seafloor,
    rotation_body_to_ned,
)
from lsgis.io.camera import camera_from_dict

VECTORS = Path(__file__).resolve().parent / "data" / "geometry-vectors.json"
CASES = json.loads(VECTORS.read_text())["cases"]


def _homography(case):
    cam = camera_from_dict(case["camera"])
    n = case["nav"]
    return cam, frame_homography(cam, n["x"], n["y"], n["altitude"], n["heading"], n["pitch"], n["roll"])


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_spec_vector_corners_within_0_1_mm(case):
    cam, H = _homography(case)
    corners = frame_footprints(cam, H)[0]
    expected = np.array(case["corners_TL_TR_BR_BL"])
    assert np.abs(corners - expected).max() < 1e-4


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_spec_vector_principal_point(case):
    cam, H = _homography(case)
    pp = principal_points_on_seafloor(cam, H)[0]
    assert np.abs(pp - np.array(case["principal_point_on_seafloor"])).max() < 1e-4


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_spec_vector_homography_entries(case):
    # The JSON rounds every entry to 1e-9 (H scaled so that H[2, 2] = 1).
    cam, H = _homography(case)
    Hs = np.array(case["H_map_to_image"])
    small = np.abs(Hs) < 1e3
    assert np.abs(H[0] - Hs)[small].max() <= 6e-10
    # the translations are ~1e8: their last digits are rounding, compare relatively
    assert np.allclose(H[0][~small], Hs[~small], rtol=1e-12, atol=1e-6)


def test_homography_maps_corners_to_image_corners():
    cam, H = _homography(CASES[-1])
    corners = frame_footprints(cam, H)[0]
    uv = apply_homography(H, corners)[0]
    assert np.abs(uv - [[0, 0], [576, 0], [576, 384], [0, 384]]).max() < 1e-6


def _nadir_camera(**kw):
    return Camera(576, 384, 700.0, 700.0, **kw)


def test_heading_zero_image_top_is_north_and_right_is_east():
    cam = _nadir_camera()
    H = frame_homography(cam, 1000.0, 2000.0, 10.0, 0.0, 0.0, 0.0)
    top, right = apply_homography(np.linalg.inv(H), [[288, 0], [576, 192]])[0]
    assert top[1] - 2000.0 == pytest.approx(10.0 * 192 / 700.0)
    assert top[0] == pytest.approx(1000.0)
    assert right[0] - 1000.0 == pytest.approx(10.0 * 288 / 700.0)
    assert right[1] == pytest.approx(2000.0)


def test_heading_east_image_top_points_east():
    cam = _nadir_camera()
    H = frame_homography(cam, 0.0, 0.0, 10.0, math.pi / 2, 0.0, 0.0)
    top, right = apply_homography(np.linalg.inv(H), [[288, 0], [576, 192]])[0]
    assert top == pytest.approx([10.0 * 192 / 700.0, 0.0], abs=1e-9)
    # image right is then south
    assert right == pytest.approx([0.0, -10.0 * 288 / 700.0], abs=1e-9)


@pytest.mark.parametrize("heading", [0.0, 0.7, math.pi, 4.0])
def test_pitch_up_moves_footprint_forward_by_h_tan_theta(heading):
    cam, h, theta = _nadir_camera(), 9.0, math.radians(10)
    H = frame_homography(cam, 0.0, 0.0, h, heading, theta, 0.0)
    pp = principal_points_on_seafloor(cam, H)[0]
    forward = np.array([math.sin(heading), math.cos(heading)])  # (east, north)
    assert pp == pytest.approx(h * math.tan(theta) * forward, abs=1e-9)


@pytest.mark.parametrize("heading", [0.0, 2.0])
def test_roll_starboard_down_moves_footprint_to_port_by_h_tan_phi(heading):
    cam, h, phi = _nadir_camera(), 9.0, math.radians(7)
    H = frame_homography(cam, 0.0, 0.0, h, heading, 0.0, phi)
    pp = principal_points_on_seafloor(cam, H)[0]
    starboard = np.array([math.cos(heading), -math.sin(heading)])
    assert pp == pytest.approx(-h * math.tan(phi) * starboard, abs=1e-9)


def test_lever_arm_rotates_with_heading():
    cam = _nadir_camera(lever_arm=(1.0, 0.5, 0.25))
    e, n, a = camera_centres(cam, 100.0, 200.0, 5.0, math.pi / 2, 0.0, 0.0)
    # heading east: forward = east, starboard = south
    assert (e[0], n[0], a[0]) == pytest.approx((101.0, 199.5, 4.75))


def test_nadir_footprint_area_is_hand_computed():
    cam = Camera(600, 400, 800.0, 500.0)
    H = frame_homography(cam, 0.0, 0.0, 8.0, 0.3, 0.0, 0.0)
    area = polygon_areas(frame_footprints(cam, H))[0]
    assert area == pytest.approx((600 * 8.0 / 800.0) * (400 * 8.0 / 500.0))


def test_rotation_is_proper_and_orthonormal(rng):
    angles = rng.uniform(-3, 3, (3, 50))
    R = rotation_body_to_ned(*angles)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_horizon_is_flagged_per_frame():
    cam = camera_from_dict({"width": 576, "height": 384, "hfov_deg": 45, "vfov_deg": 31})
    pitch = np.radians([0.0, 60.0, 74.0, 80.0, -80.0])
    flags = horizon_frames(cam, np.zeros(5), pitch, np.zeros(5))
    # the top corner ray is pitch + ~19.9 deg (half vfov, widened at the corner) from vertical
    assert flags.tolist() == [False, False, True, True, True]


def test_vectorised_matches_one_by_one(rng):
    cam = _nadir_camera(lever_arm=(0.2, 0.1, -0.3))
    n = 20
    args = (rng.uniform(0, 100, n), rng.uniform(0, 100, n), rng.uniform(3, 10, n), rng.uniform(0, 6, n),
            rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n))
    H = frame_homography(cam, *args)
    for i in range(n):
        assert np.allclose(H[i], frame_homography(cam, *(a[i] for a in args))[0])
