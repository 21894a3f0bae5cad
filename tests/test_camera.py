"""Camera files and shortcuts (spec "Intrinsics", "Camera file")."""

import math

import pytest

from lsgis.core.camera import camera_from_fov
from lsgis.errors import CameraError
from lsgis.io.camera import camera_from_dict, read_camera

from .conftest import write_json


def test_full_spec_example(tmp_path):
    cam = read_camera(write_json(tmp_path / "c.json", {
        "width": 576, "height": 384, "fx": 702.0, "fy": 690.0, "cx": 291.3, "cy": 188.6,
        "lever_arm_m": [0.17, -0.06, 0.25], "distortion": {"k1": 0, "k2": 0, "p1": 0, "p2": 0, "k3": 0}}))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (702.0, 690.0, 291.3, 188.6)
    assert cam.lever_arm == (0.17, -0.06, 0.25)
    assert cam.distortion is None  # all-zero distortion is an ideal lens


def test_default_principal_point_is_exact_centre():
    cam = camera_from_dict({"width": 577, "height": 385, "fx": 700, "fy": 700})
    assert (cam.cx, cam.cy) == (288.5, 192.5)


def test_fov_and_resolution_forms():
    cam = camera_from_dict({"width": 576, "height": 384, "hfov_deg": 45, "vfov_deg": 31})
    assert cam.fx == pytest.approx(288 / math.tan(math.radians(22.5)))
    assert cam.fy == pytest.approx(192 / math.tan(math.radians(15.5)))
    cam = camera_from_dict({"width": 576, "height": 384, "resolution_at_1m": 0.0015})
    assert cam.fx == cam.fy == pytest.approx(1 / 0.0015)
    K = camera_from_dict({"width": 10, "height": 8, "K": [[9, 0, 4], [0, 8, 3], [0, 0, 1]]}).K
    assert K.tolist() == [[9, 0, 4], [0, 8, 3], [0, 0, 1]]


def test_opencv_matrix_is_half_pixel_shifted():
    cam = camera_from_fov(576, 384, 45, 31)
    assert cam.K_opencv[0, 2] == 287.5 and cam.K_opencv[1, 2] == 191.5


BAD = [
    ({"width": 576, "height": 384, "fx": 700, "fy": 700, "fov": 3}, "fov", "unknown key"),
    ({"width": 576, "height": 384, "fx": 700}, "fy", "missing"),
    ({"height": 384, "fx": 700, "fy": 700}, "width", "missing"),
    ({"width": 576, "height": 384, "fx": -700, "fy": 700}, "fx", "positive"),
    ({"width": 576, "height": 384, "fx": 0, "fy": 700}, "fx", "positive"),
    ({"width": 576.5, "height": 384, "fx": 700, "fy": 700}, "width", "whole"),
    ({"width": 576, "height": 384, "fx": "700", "fy": 700}, "fx", "positive"),
    ({"width": 576, "height": 384, "fx": 700, "fy": 700, "hfov_deg": 45}, "hfov_deg", "only one"),
    ({"width": 576, "height": 384, "hfov_deg": 190, "vfov_deg": 31}, "hfov_deg", "0, 180"),
    ({"width": 576, "height": 384, "resolution_at_1m": 0}, "resolution_at_1m", "positive"),
    ({"width": 576, "height": 384, "fx": 1, "fy": 1, "lever_arm_m": [1, 2]}, "lever_arm_m", "forward"),
    ({"width": 576, "height": 384, "fx": 1, "fy": 1, "distortion": {"k9": 1}}, "distortion.k9", "unknown"),
    ({"width": 576, "height": 384, "K": [[1, 0], [0, 1]]}, "K", "3x3"),
    ({"width": 576, "height": 384}, "fx", "give fx/fy"),
]


@pytest.mark.parametrize("spec,field,words", BAD, ids=[f"{b[1]}-{b[2]}" for b in BAD])
def test_bad_camera_names_field(tmp_path, spec, field, words):
    path = write_json(tmp_path / "cam.json", spec)
    with pytest.raises(CameraError) as info:
        read_camera(path)
    assert info.value.field == field
    assert words in str(info.value)
    assert str(info.value).startswith(str(path))


def test_syntax_error_names_line(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text('{\n "width": 576,\n "height": 384\n "fx": 1}\n')
    with pytest.raises(CameraError) as info:
        read_camera(path)
    assert info.value.line == 4
    assert "JSON syntax error" in str(info.value)
