"""Properties (hypothesis) of the geometry and of the parsers.

Geometry, for any camera and any attitude short of the horizon limit:
image -> map -> image is the identity, the footprint holds the principal
point's ground position, the homography is invertible and its footprint a
convex quadrilateral scaling with altitude squared. Parsers: what is written
is read back exactly (navigation, camera, GMML, image headers), and the
navigation reader's block size never changes a result or an error.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import lsgis.io.navigation as navigation
from lsgis.core.camera import Camera
from lsgis.core.geometry import (
    apply_homography,
    camera_centres,
    frame_footprints,
    frame_homography,
    horizon_frames,
    polygon_areas,
    principal_points_on_seafloor,
)
from lsgis.core.navigation import Navigation
from lsgis.core.survey import Survey
from lsgis.errors import NavigationError
from lsgis.io.camera import camera_from_dict, camera_to_dict, read_camera
from lsgis.io.crs import resolve_crs
from lsgis.io.gmml import read_gmml, write_gmml
from lsgis.io.images import frame_header
from lsgis.io.navigation import read_navigation

# `make test-fast` skips these: hypothesis runs hundreds of examples per property.
pytestmark = pytest.mark.slow

GEOMETRY = settings(max_examples=300, deadline=None)
FILES = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def cameras(draw):
    width = draw(st.integers(8, 2000))
    height = draw(st.integers(8, 2000))
    hfov, vfov = draw(st.floats(5, 110)), draw(st.floats(5, 110))
    fx = width / 2 / math.tan(math.radians(hfov) / 2)
    fy = height / 2 / math.tan(math.radians(vfov) / 2)
    cx = draw(st.floats(0.2, 0.8)) * width
    cy = draw(st.floats(0.2, 0.8)) * height
    arm = tuple(draw(st.floats(-1, 1)) for _ in range(3))
    return Camera(width, height, fx, fy, cx, cy, lever_arm=arm)


angles = st.floats(-0.8, 0.8)


@st.composite
def poses(draw):
    return dict(x=draw(st.floats(1e5, 9e5)), y=draw(st.floats(0, 9e6)), altitude=draw(st.floats(1.5, 300)),
                heading=draw(st.floats(0, 2 * math.pi)), pitch=draw(angles), roll=draw(angles))


def homography(camera, pose):
    assume(not horizon_frames(camera, pose["heading"], pose["pitch"], pose["roll"])[0])
    return frame_homography(camera, **pose)


# ----------------------------------------------------------------------------- geometry


@GEOMETRY
@given(cameras(), poses(), st.floats(0, 1), st.floats(0, 1))
def test_image_to_map_to_image_is_the_identity(camera, pose, fu, fv):
    H = homography(camera, pose)
    uv = np.array([[fu * camera.width, fv * camera.height]])
    ground = apply_homography(np.linalg.inv(H), uv)
    back = apply_homography(H, ground[0])
    assert np.all(np.isfinite(ground))
    assert np.abs(back[0] - uv).max() < 1e-6 * max(camera.width, camera.height)


@GEOMETRY
@given(cameras(), poses())
def test_the_footprint_holds_the_principal_points_ground_position(camera, pose):
    H = homography(camera, pose)
    pp = principal_points_on_seafloor(camera, H)[0]
    # Around the principal point: GEOS buffers a 4 cm footprint at x = 5e5 m to nothing (found by hypothesis).
    footprint = shapely.Polygon(frame_footprints(camera, H)[0] - pp)
    size = math.sqrt(footprint.area)
    assert footprint.buffer(1e-9 * size).covers(shapely.Point(0.0, 0.0))


@GEOMETRY
@given(cameras(), poses())
def test_homographies_below_the_horizon_limit_are_invertible(camera, pose):
    H = homography(camera, pose)[0]
    # On map axes moved to the camera, the entries are pixels per metre and pixels: well scaled.
    cx, cy, _ = (v[0] for v in camera_centres(camera, **pose))
    T = np.array([[1.0, 0.0, cx], [0.0, 1.0, cy], [0.0, 0.0, 1.0]])
    local = H @ T
    assert np.isfinite(local).all() and abs(np.linalg.det(local)) > 0
    assert np.linalg.cond(local) < 1e12
    assert np.allclose(local @ np.linalg.inv(local), np.eye(3), atol=1e-9)
    fp = frame_footprints(camera, H[None])[0]
    polygon = shapely.Polygon(fp)
    assert polygon.is_valid and polygon.area > 0
    assert math.isclose(polygon.convex_hull.area, polygon.area, rel_tol=1e-9)


@GEOMETRY
@given(cameras(), poses(), st.floats(1.1, 4.0))
def test_footprint_area_grows_with_altitude_squared(camera, pose, k):
    camera = Camera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)  # no lever arm

    def area(pose):
        fp = frame_footprints(camera, homography(camera, pose))
        # About the centre: the shoelace sum in UTM coordinates keeps only ~7 digits of a small footprint.
        return polygon_areas(fp - fp.mean(axis=1, keepdims=True))[0]

    # The corners themselves come out of UTM-sized homographies: ~1e-10 m absolute.
    assert math.isclose(area(dict(pose, altitude=k * pose["altitude"])), k * k * area(pose), rel_tol=1e-6)


# ----------------------------------------------------------------------------- navigation files

names = st.text("abcdefghijklmnopqrstuvwxyz0123456789_./-", min_size=1, max_size=20).filter(
    lambda s: not s.lower().startswith(navigation._HEADER_WORDS))
finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def navigation_rows(draw):
    n = draw(st.integers(1, 30))
    rows = []
    for _ in range(n):
        rows.append([draw(names), draw(st.floats(-1e8, 1e8)), draw(st.floats(-1e8, 1e8)),
                     draw(st.floats(1e-3, 1e5)), draw(st.floats(-2 * math.pi, 2 * math.pi)),
                     draw(st.floats(-math.pi / 2, math.pi / 2)), draw(st.floats(-math.pi / 2, math.pi / 2))])
    return rows


@FILES
@given(navigation_rows(), st.sampled_from([" ", "\t", ", ", ","]), st.sampled_from(["\n", "\r\n", "\r"]),
       st.booleans(), st.lists(st.sampled_from(["", "# comment", "   ", "\t# x, y"]), max_size=30))
def test_navigation_reads_back_what_was_written(rows, sep, newline, header, noise):
    lines, expected_lines = (["Image Path UTMX UTMY Altitude Heading Pitch Roll"] if header else []), []
    for k, row in enumerate(rows):
        if k < len(noise):
            lines.append(noise[k])
        lines.append(sep.join([row[0]] + [repr(v) for v in row[1:]]) + ("  # trailing" if k % 3 == 1 else ""))
        expected_lines.append(len(lines))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "nav.txt"
        path.write_bytes(newline.join(lines).encode() + newline.encode())
        nav = read_navigation(path)
    assert nav.images == [r[0] for r in rows]
    for k, name in enumerate(("x", "y", "altitude", "heading", "pitch", "roll"), start=1):
        assert getattr(nav, name).tolist() == [r[k] for r in rows]
    assert nav.lines.tolist() == expected_lines and nav.time is None


bad_tokens = st.sampled_from(["nan", "inf", "-inf", "x", "", "1e400", "0", "-3", "400", "1e9", "1e-9", "2,5",
                              "1_0", "١٢", "1996-07-23T01:46:28Z", "yesterday", "#"])


@st.composite
def noisy_navigation(draw):
    """Mostly good rows, some tokens, columns and times gone wrong: a file any reader must agree on."""
    out = ["Image Path UTMX UTMY Altitude Heading Pitch Roll"] if draw(st.booleans()) else []
    timed = draw(st.booleans())
    for k in range(draw(st.integers(0, 40))):
        row = [f"f{k}.png", "564300.5", "4127100.25", "3.5", "0.1", "0.01", "-0.02"]
        if timed or draw(st.integers(0, 30)) == 0:
            row.append(draw(st.sampled_from(["838083600", "1996-07-23T01:46:28Z", "3.5"])))
        if draw(st.integers(0, 25)) == 0:
            row[draw(st.integers(0, len(row) - 1))] = draw(bad_tokens)
        if draw(st.integers(0, 40)) == 0:
            row = row[:draw(st.integers(0, len(row)))] or [""]
        if draw(st.integers(0, 40)) == 0:
            row += ["9", "9"]
        out.append(" ".join(row) if draw(st.integers(0, 5)) else ",".join(row))
    return "\n".join(out) + "\n"


def _outcome(path, degrees):
    try:
        nav = read_navigation(path, degrees=degrees)
    except NavigationError as exc:
        return ("error", str(exc))
    arrays = [nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll, nav.lines]
    return ("ok", nav.images, [a.tolist() for a in arrays], None if nav.time is None else nav.time.tolist())


@FILES
@given(noisy_navigation(), st.integers(1, 9), st.booleans())
def test_the_block_size_changes_no_result_and_no_error(text, block, degrees):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "nav.txt"
        path.write_text(text)
        whole = _outcome(path, degrees)
        original = navigation.BLOCK_ROWS
        navigation.BLOCK_ROWS = block
        try:
            blocked = _outcome(path, degrees)
        finally:
            navigation.BLOCK_ROWS = original
    assert blocked == whole


# ----------------------------------------------------------------------------- camera files


@FILES
@given(cameras(), st.booleans(), st.booleans())
def test_camera_files_read_back_exactly(camera, distortion, bom):
    if distortion:
        camera = Camera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                        lever_arm=camera.lever_arm, distortion=(0.01, -0.002, 0.0001, 0.0, 0.0))
    assert camera_from_dict(camera_to_dict(camera)) == camera
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "camera.json"
        path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + json.dumps(camera_to_dict(camera), indent=1).encode())
        assert read_camera(path) == camera


# ----------------------------------------------------------------------------- GMML files


@st.composite
def surveys(draw):
    camera = draw(cameras())
    n = draw(st.integers(1, 8))
    x0, y0 = draw(st.floats(2e5, 8e5)), draw(st.floats(1e6, 8e6))
    rows = [dict(x=x0 + draw(st.floats(-20, 20)), y=y0 + draw(st.floats(-20, 20)), altitude=draw(st.floats(2, 20)),
                 heading=draw(st.floats(0, 2 * math.pi)), pitch=draw(st.floats(-0.3, 0.3)),
                 roll=draw(st.floats(-0.3, 0.3))) for _ in range(n)]
    cols = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    assume(not horizon_frames(camera, cols["heading"], cols["pitch"], cols["roll"]).any())
    nav = Navigation([f"images/f{i}.png" for i in range(n)], *(cols[k] for k in ("x", "y", "altitude", "heading",
                                                                                  "pitch", "roll")),
                     lines=np.arange(n) + 2)
    H = frame_homography(camera, **cols)
    return Survey(nav, camera, np.arange(n), H, frame_footprints(camera, H),
                  np.column_stack(camera_centres(camera, **cols)))


@FILES
@given(surveys())
def test_gmml_files_read_back_exactly(survey):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.gmml"
        grid = write_gmml(path, survey, resolve_crs("EPSG:32625"), pixel_size=0.05)
        doc = read_gmml(path)
    assert np.array_equal(doc.H, survey.H) and not doc.edited.any()
    assert doc.camera == survey.camera and doc.grid == grid
    for name in ("x", "y", "altitude", "heading", "pitch", "roll"):
        assert np.array_equal(getattr(doc.nav, name), getattr(survey.nav, name))
    assert doc.nav.images == survey.nav.images and doc.ids.tolist() == list(range(len(survey)))


# ----------------------------------------------------------------------------- image headers


@FILES
@given(st.integers(1, 300), st.integers(1, 300), st.sampled_from([".png", ".jpg", ".tif"]),
       st.sampled_from([1, 3]), st.sampled_from([np.uint8, np.uint16]))
def test_image_headers_give_the_encoded_size(width, height, ext, channels, dtype):
    import cv2

    if ext == ".jpg":
        dtype = np.uint8
    shape = (height, width) if channels == 1 else (height, width, channels)
    data = cv2.imencode(ext, np.zeros(shape, dtype))[1].tobytes()
    assert frame_header(data) == ({".png": "PNG", ".jpg": "JPEG", ".tif": "TIFF"}[ext], width, height)
    for cut in (0, 1, 7, 12):  # a cut header is unreadable, never another size
        assert frame_header(data[:cut])[1:] in ((None, None),)


@pytest.mark.parametrize("big_endian", [False, True])
def test_bigtiff_header(big_endian):
    order = ">" if big_endian else "<"
    entries = [(256, 16, 1, 100_000), (257, 4, 1, 70_000)]
    ifd = np.uint64(16)
    data = (b"MM" if big_endian else b"II") + np.array([43, 8, 0], dtype=order + "u2").tobytes()
    data += np.array([ifd], dtype=order + "u8").tobytes() + np.array([len(entries)], dtype=order + "u8").tobytes()
    for tag, kind, count, value in entries:
        data += (np.array([tag, kind], dtype=order + "u2").tobytes() + np.array([count], dtype=order + "u8").tobytes()
                 + (np.array([value], dtype=order + ("u8" if kind == 16 else "u4")).tobytes()).ljust(8, b"\0"))
    assert frame_header(data) == ("TIFF", 100_000, 70_000)
