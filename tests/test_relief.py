"""Frames over relief (lsgis.core.relief, lsgis.io.dem): projections, ray casting, altimeters, DEM files.

Geometry is checked against hand trigonometry and ray-plane intersections
worked out here; the survey-scale accuracy is in tests/test_relief_survey.py.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import rasterio
from affine import Affine

from lsgis.core.camera import Camera
from lsgis.core.geometry import frame_footprints, frame_homography
from lsgis.core.navigation import Navigation
from lsgis.core.relief import (
    TerrainModel,
    altimeter_reading,
    frame_projections,
    intersect_height_field,
    plane_homography,
    terrain_footprints,
    vehicle_elevations,
)
from lsgis.core.survey import Relief, prepare_survey
from lsgis.errors import DemError, FrameError, OptionError, ReliefWarning
from lsgis.io.dem import CONVENTION_TAG, DemSource, load_relief, read_dem

UTM = rasterio.crs.CRS.from_epsg(32625)
CAM = Camera(640, 480, 500.0, 520.0, 321.0, 238.0)


def _nav(x, y, altitude, heading=0.0, pitch=0.0, roll=0.0, depth=None, images=None):
    x, y, altitude, heading, pitch, roll = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in
                                                                 (x, y, altitude, heading, pitch, roll)))
    n = len(x)
    images = images or [f"f{k}.png" for k in range(n)]
    return Navigation(images, x.copy(), y.copy(), altitude.copy(), heading.copy(), pitch.copy(), roll.copy(),
                      np.arange(n) + 2, source="nav.txt",
                      depth=None if depth is None else np.broadcast_to(np.asarray(depth, float), (n,)).copy())


def _plane(a=0.0, b=0.0, c=0.0, cell=0.25, size=400, x0=-50.0, y0=50.0):
    """A terrain model of the plane z = a x + b y + c sampled at its cell centres (bilinear: exact)."""
    cols, rows = np.meshgrid(np.arange(size), np.arange(size))
    x, y = x0 + (cols + 0.5) * cell, y0 - (rows + 0.5) * cell
    return TerrainModel(a * x + b * y + c, x0, y0, cell)


# ---------------------------------------------------------------- projection


def test_projection_of_a_level_camera_is_hand_trig():
    """Level, heading north, camera at (10, 20, zc): u = cx + fx dx / (zc - z), v = cy - fy dy / (zc - z)."""
    nav = _nav(10.0, 20.0, 1.0, depth=-7.0)  # depth -7 m: the vehicle at elevation 7 m
    P, centres = frame_projections(CAM, nav, np.array([7.0]))
    np.testing.assert_allclose(centres[0], [10.0, 20.0, 7.0])
    pts = np.array([[11.0, 19.5, 2.0], [9.2, 20.7, -1.5], [10.0, 20.0, 0.0]])
    uvw = P[0] @ np.column_stack([pts, np.ones(3)]).T
    u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
    h = 7.0 - pts[:, 2]
    np.testing.assert_allclose(u, CAM.cx + CAM.fx * (pts[:, 0] - 10.0) / h, atol=1e-9)
    np.testing.assert_allclose(v, CAM.cy - CAM.fy * (pts[:, 1] - 20.0) / h, atol=1e-9)


@pytest.mark.parametrize("level", [0.0, -1712.25, 3.5])
def test_projection_on_a_level_plane_is_the_flat_homography(level):
    """P restricted to z = level is the homography of a camera (zc - level) above a flat seafloor."""
    cam = Camera(640, 480, 500.0, 520.0, 321.0, 238.0, lever_arm=(0.4, -0.2, 0.3))
    nav = _nav([5.0, 7.0, -3.0], [1.0, 2.0, 4.0], [3.0, 4.5, 6.0], [0.3, 2.0, -1.0], [0.05, -0.1, 0.0],
               [0.02, 0.08, -0.04])
    P, _ = frame_projections(cam, nav, level + nav.altitude)
    H = frame_homography(cam, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    np.testing.assert_allclose(plane_homography(P, np.full(3, level)), H, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- terrain model


def test_terrain_heights_are_bilinear_between_cell_centres_and_held_at_the_edge():
    z = np.array([[0.0, 1.0, 4.0], [2.0, 3.0, 5.0]])
    t = TerrainModel(z, 100.0, 200.0, 2.0)  # centres at x 101, 103, 105; y 199, 197
    assert t.height(102.0, 198.0) == pytest.approx((0 + 1 + 2 + 3) / 4)
    assert t.height(104.5, 199.0) == pytest.approx(1.0 + 0.75 * 3.0)
    assert t.height(90.0, 250.0) == pytest.approx(0.0)  # beyond the corner: the corner's value
    xs, ys = np.array([100.5, 102.0, 104.0, 110.0]), np.array([199.5, 198.0, 196.0])
    np.testing.assert_allclose(t.grid_heights(xs, ys), t.height(*np.meshgrid(xs, ys)), atol=1e-12)


def test_rays_meet_a_tilted_plane_where_hand_algebra_says():
    t = _plane(a=0.3, b=-0.2, c=-1.0)
    origin = np.array([1.0, 2.0, 6.0])
    d = np.array([[0.2, -0.1, -1.0], [-0.5, 0.3, -0.8], [0.0, 0.0, -1.0]])
    d /= np.linalg.norm(d, axis=1)[:, None]
    got = t.intersect(origin, d)
    # o_z + t d_z = a (o_x + t d_x) + b (o_y + t d_y) + c
    want = (0.3 * origin[0] - 0.2 * origin[1] - 1.0 - origin[2]) / (d[:, 2] - 0.3 * d[:, 0] + 0.2 * d[:, 1])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_rays_find_the_first_of_two_hits():
    """A wall 1 m high at x = 0.25: a ray falling 2 m per m from (-2, 0, 5) meets its face at z = 0.5,
    before the ground beyond it (x = 0.5 at z = 0 if the wall were not there)."""
    def height(x, y):
        return np.where(x < 0.25, 0.0, 1.0)
    origin = np.array([-2.0, 0.0, 5.0])
    d = np.array([[0.5, 0.0, -1.0]]) / math.hypot(0.5, 1.0)
    t = intersect_height_field(height, origin, d, 0.0, 1.0, steps=64)
    hit = origin + t[:, None] * d
    assert hit[0, 0] == pytest.approx(0.25, abs=1e-3) and hit[0, 2] == pytest.approx(0.5, abs=2e-3)


def test_footprints_over_a_tilted_plane_are_the_rays_hits():
    t = _plane(a=0.15, b=0.1, c=-0.5)
    nav = _nav([0.0, 2.0], [0.0, 1.0], 4.0, [0.0, 1.0], [0.0, 0.1], [0.0, -0.05], depth=[-3.0, -3.2])
    P, centres = frame_projections(CAM, nav, -nav.depth)
    fp, levels = terrain_footprints(CAM, nav, centres, t, per_side=2)
    # Every vertex is on the plane and projects back to its border pixel.
    z = 0.15 * fp[..., 0] + 0.1 * fp[..., 1] - 0.5
    for k in range(2):
        uvw = P[k] @ np.column_stack([fp[k], z[k], np.ones(len(z[k]))]).T
        uv = (uvw[:2] / uvw[2]).T
        w, h = CAM.width, CAM.height
        want = np.array([[0, 0], [w / 2, 0], [w, 0], [w, h / 2], [w, h], [w / 2, h], [0, h], [0, h / 2]])
        np.testing.assert_allclose(uv, want, atol=1e-4)
    np.testing.assert_allclose(levels, z.mean(axis=1))


# ---------------------------------------------------------------- altimeters


def test_vertical_altimeter_recovers_the_elevation_exactly():
    t = _plane(a=0.2, c=-1700.0)
    nav = _nav([1.0, -4.0], [2.0, 3.0], [3.0, 5.0], 0.4, 0.1, -0.1)
    z = vehicle_elevations(t, nav, "vertical")
    np.testing.assert_allclose(z, 0.2 * nav.x - 1700.0 + nav.altitude, atol=1e-9)


def test_dvl_reading_over_a_slope_is_its_beams_mean_range():
    """Level vehicle heading north over z = a x: beam k at azimuth az_k, 30 deg off down, hand intersected."""
    a, alt = 0.25, 4.0
    t = _plane(a=a)
    nav = _nav(0.0, 0.0, alt)
    reading = altimeter_reading(t, nav.x, nav.y, np.array([alt]), nav.heading, nav.pitch, nav.roll, "dvl")
    s, c = math.sin(math.radians(30)), math.cos(math.radians(30))
    ranges = []
    for az in (45.0, 135.0, 225.0, 315.0):
        east = s * math.sin(math.radians(az))
        # alt - r c = a r east
        ranges.append(alt / (c + a * east))
    assert reading[0] == pytest.approx(np.mean(ranges) * c, rel=1e-6)
    # and the elevation it implies reproduces the reading
    nav.altitude[:] = reading
    assert vehicle_elevations(t, nav, "dvl")[0] == pytest.approx(alt, abs=1e-5)


# ---------------------------------------------------------------- surveys over a terrain model


def _files(tmp_path, n=2):
    for k in range(n):
        (tmp_path / f"f{k}.png").write_bytes(b"")
    return [str(tmp_path / f"f{k}.png") for k in range(n)]


def test_survey_over_relief_uses_depth_and_checks_it(tmp_path):
    images = _files(tmp_path)
    relief = Relief(_plane(c=-1700.0))
    nav = _nav([0.0, 1.0], [0.0, 0.0], 4.0, depth=[1696.0, 1696.0], images=images)
    survey = prepare_survey(nav, CAM, relief=relief)
    assert survey.P.shape == (2, 3, 4) and survey.footprints.shape == (2, 32, 2)
    np.testing.assert_allclose(survey.centres[:, 2], 4.0)  # height above the ground under the frame
    # A depth below the seafloor: an error naming the line and the field.
    bad = _nav([0.0, 1.0], [0.0, 0.0], 4.0, depth=[1696.0, 1701.0], images=images)
    with pytest.raises(FrameError, match=r"line 3, field 'depth'.*under the seafloor"):
        prepare_survey(bad, CAM, relief=relief)
    # An altitude that disagrees with the DEM under the depth: a warning naming the frames.
    off = _nav([0.0, 1.0], [0.0, 0.0], [4.0, 6.0], depth=[1696.0, 1696.0], images=images)
    with pytest.warns(ReliefWarning, match=r"1 of 2 frames' altitude disagrees.*f1.png \(line 3\)"):
        prepare_survey(off, CAM, relief=relief)


def test_flat_survey_has_no_projection_matrices(tmp_path):
    nav = _nav([0.0, 1.0], [0.0, 0.0], 4.0, images=_files(tmp_path))
    survey = prepare_survey(nav, CAM)
    assert survey.P is None and survey.relief is None
    np.testing.assert_array_equal(survey.projection(1), survey.H[1])
    np.testing.assert_array_equal(survey.footprints, frame_footprints(CAM, survey.H))


# ---------------------------------------------------------------- DEM files


def _write(path, z, transform, crs=UTM, nodata=None, tags=None, count=1):
    with rasterio.open(path, "w", driver="GTiff", width=z.shape[1], height=z.shape[0], count=count,
                       dtype="float32", crs=crs, transform=transform, nodata=nodata) as dst:
        for b in range(count):
            dst.write(z.astype(np.float32) * (b + 1), b + 1)
        if tags:
            dst.update_tags(**tags)
    return path


ELEV = {CONVENTION_TAG: "elevation"}


def test_dem_in_the_survey_crs_is_read_as_it_is(tmp_path):
    z = np.arange(60.0).reshape(6, 10) - 1700.0
    path = _write(tmp_path / "dem.tif", z, Affine(0.5, 0, 1000.0, 0, -0.5, 2000.0), tags=ELEV)
    t = read_dem(path, UTM, (1001.0, 1998.0, 1003.0, 1999.8))
    assert t.cell == 0.5
    # cell centres come back unchanged
    assert t.height(1000.25 + 0.5 * 3, 2000.0 - 0.25 - 0.5 * 2) == pytest.approx(z[2, 3])
    assert t.filled is not None  # one cell of margin beyond the DEM's top edge has no data
    t2 = read_dem(path, UTM, (1001.0, 1998.0, 1003.0, 1999.0), depth_positive=True)
    assert t2.height(1001.75, 1998.75) == pytest.approx(-z[2, 3])


def test_dem_in_a_geographic_crs_is_reprojected(tmp_path):
    """A plane z = 0.01 (x - x_c) written on a lon/lat grid reads back as that plane in UTM."""
    to_ll = rasterio.warp.transform
    xc, yc = 500000.0, 4000000.0
    lon, lat = to_ll(UTM, "EPSG:4326", [xc - 300, xc + 300], [yc - 300, yc + 300])
    w, h = 300, 300
    tr = Affine((lon[1] - lon[0]) / w, 0, lon[0], 0, -(lat[1] - lat[0]) / h, lat[1])
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    lons, lats = tr.c + cols * tr.a, tr.f + rows * tr.e
    x, _ = to_ll("EPSG:4326", UTM, lons.ravel(), lats.ravel())
    z = (0.01 * (np.array(x) - xc) - 1500.0).reshape(h, w)
    path = _write(tmp_path / "ll.tif", z, tr, crs="EPSG:4326", tags=ELEV)
    t = read_dem(path, UTM, (xc - 100, yc - 100, xc + 100, yc + 100))
    px, py = np.array([xc - 80, xc, xc + 90]), np.array([yc + 50, yc, yc - 70])
    np.testing.assert_allclose(t.height(px, py), 0.01 * (px - xc) - 1500.0, atol=0.01)


def test_dem_errors_name_the_file_and_the_parameter(tmp_path):
    z = np.zeros((8, 8)) - 1700.0
    tr = Affine(1.0, 0, 0.0, 0, -1.0, 8.0)
    untagged = _write(tmp_path / "plain.tif", z, tr)
    with pytest.raises(DemError, match=r"plain.tif: .*elevations .*or depths.*`dem_depth_positive`"):
        read_dem(untagged, UTM, (1, 1, 7, 7))
    (tmp_path / "not.tif").write_text("hello")
    with pytest.raises(DemError, match=r"not.tif: not a raster"):
        read_dem(tmp_path / "not.tif", UTM, (1, 1, 7, 7))
    with pytest.raises(DemError, match=r"no data under the survey"):
        read_dem(untagged, UTM, (100, 100, 110, 110), depth_positive=False)
    with pytest.raises(OptionError, match=r"`dem_band`: 2 is not a band"):
        read_dem(untagged, UTM, (1, 1, 7, 7), band=2, depth_positive=False)
    feet = _write(tmp_path / "feet.tif", z * 10.0, tr, tags=ELEV)
    with pytest.raises(DemError, match=r"not a seafloor elevation in metres"):
        read_dem(feet, UTM, (1, 1, 7, 7))
    nocrs = _write(tmp_path / "nocrs.tif", z, tr, crs=None, tags=ELEV)
    with pytest.raises(DemError, match=r"has no CRS"):
        read_dem(nocrs, UTM, (1, 1, 7, 7))
    with pytest.raises(OptionError, match=r"`altimeter`"):
        DemSource(untagged, altimeter="sonar").check()


def test_dem_holes_fall_back_to_the_local_mean_with_a_warning(tmp_path):
    z = np.full((80, 80), -1700.0)
    z[30:50, 30:50] = -9999.0  # nodata under the first frame
    path = _write(tmp_path / "holes.tif", z, Affine(0.25, 0, -10.0, 0, -0.25, 10.0), nodata=-9999.0, tags=ELEV)
    images = _files(tmp_path)
    nav = _nav([0.0, 7.0], [0.0, 7.0], 2.0, depth=1698.0, images=images)
    relief = load_relief(path, UTM, nav, CAM)
    t = relief.terrain
    assert t.filled_in_boxes([-1.0], [-1.0], [1.0], [1.0])[0] and not t.filled_in_boxes([6.0], [6.0], [8.0], [8.0])[0]
    assert t.height(0.0, 0.0) == pytest.approx(-1700.0)
    with pytest.warns(ReliefWarning, match=r"holes.tif: no data under 1 of 2 frames .*f0.png \(line 2\)"):
        prepare_survey(nav, CAM, relief=relief)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prepare_survey(nav.subset([1]), CAM, relief=relief)  # the second frame sees no hole: no warning
