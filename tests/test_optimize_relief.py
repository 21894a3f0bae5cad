"""``lsgis optimize --dem``: the alignment's ground points on a terrain model.

The geometry is checked against hand-computed ray-plane intersections and finite
differences; the solve against true poses: correspondences ray-cast onto an analytic
terrain (``tests.test_alignment.relief_problem``), and a rendered relief survey whose
true navigation and DEM :func:`lsgis.testing.synth.make_survey` writes.
"""

import dataclasses
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from lsgis.align.alignment import Priors, _Problem, align_poses, ground_points, motion_constraints
from lsgis.cli.main import cli
from lsgis.core.camera import Camera
from lsgis.core.relief import TerrainModel
from lsgis.errors import OptionError
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.testing.problems import synthetic_problem
from lsgis.testing.synth import (
    SynthOptions,
    make_survey,
    overlapping_pairs,
    pair_misalignment,
    position_error,
    realistic_options,
)
from lsgis.workflows import optimize_from_files

from .test_alignment import _terrain, numeric_jacobian, relief_problem
from .test_cli import assert_clean_failure


def gridded(height, bounds, cell):
    """A :class:`TerrainModel` sampling ``height(e, n)`` at cell centres over ``bounds`` (xmin, ymin, xmax, ymax)."""
    xmin, ymin, xmax, ymax = bounds
    cols, rows = int((xmax - xmin) / cell) + 1, int((ymax - ymin) / cell) + 1
    gx, gy = np.meshgrid(xmin + (np.arange(cols) + 0.5) * cell, ymax - (np.arange(rows) + 0.5) * cell)
    return TerrainModel(height(gx, gy), xmin, ymax, cell)


# ---------------------------------------------------------------- geometry

def test_ground_points_on_a_terrain_are_the_rays_hits():
    """A level camera over a tilted plane (bilinear holds a plane exactly): the hit by hand.

    Heading 0, no tilt: pixel (u, v) looks along east (u - cx)/fx, north -(v - cy)/fy, down 1;
    from the camera at (X, Y, Zc) it meets z = z0 + b e + c n at t = (Zc - z0 - b X - c Y) / (1 + b e + c n).
    """
    camera = Camera(240, 160, 200.0, 190.0, 121.0, 79.0)
    z0, b, c = -1700.0, 0.2, -0.1
    terrain = gridded(lambda e, n: z0 + b * e + c * n, (-20.0, -20.0, 20.0, 20.0), 0.25)
    X, Y, Zc = 1.5, -2.0, -1694.0
    pose = np.array([[X, Y, Zc, 0.0, 0.0, 0.0]])
    uv = np.array([[121.0, 79.0], [0.0, 0.0], [240.0, 160.0], [30.0, 150.0]])
    e, n = (uv[:, 0] - 121.0) / 200.0, -(uv[:, 1] - 79.0) / 190.0
    t = (Zc - z0 - b * X - c * Y) / (1.0 + b * e + c * n)
    got = ground_points(camera, pose, np.zeros(4, np.int64), uv, terrain=terrain)
    np.testing.assert_allclose(got, np.column_stack([X + t * e, Y + t * n]), atol=1e-4)
    # The image centre looks straight down: under the camera, whatever the slope.
    np.testing.assert_allclose(got[0], [X, Y], atol=1e-4)


def _local(p):
    """``p``'s priors, fixes and matches in local coordinates (central differences lose digits at UTM values)."""
    x0, y0 = p.priors.x.min(), p.priors.y.min()
    priors = Priors(p.priors.x - x0, p.priors.y - y0, p.priors.altitude, p.priors.heading, p.priors.pitch,
                    p.priors.roll)
    return priors, dataclasses.replace(p.fixes, x=p.fixes.x - x0, y=p.fixes.y - y0)


@pytest.mark.parametrize("shape, atol", [("plane", 1e-5), ("hills", 3e-3)])
def test_terrain_jacobian_matches_finite_differences(shape, atol):
    """The implicit derivatives (the terrain's tangent plane at each hit) against central differences of the
    ray-cast residuals: exact on a plane, to the bilinear grid's gradient over hills."""
    p = synthetic_problem(10, 5, lever_arm=(0.3, -0.2, 0.4), fix_every=5, seed=2)
    priors, fixes = _local(p)
    height = {"plane": lambda e, n: -1700.0 + 0.15 * e - 0.1 * n, "hills": lambda e, n: -1700.0 + np.sin(e / 2.0)
              * np.cos(n / 3.0)}[shape]
    terrain = gridded(height, (priors.x.min() - 15, priors.y.min() - 15, priors.x.max() + 15, priors.y.max() + 15),
                      0.05)
    priors.altitude = priors.altitude + height(priors.x, priors.y)      # elevations: altitude above the terrain
    prob = _Problem(p.camera, priors, p.matches, fixes, None, 1.0, motion=motion_constraints(priors, 0.05),
                    terrain=terrain)
    theta = (priors.pose_array() + np.random.default_rng(3).normal(0, 0.02, (10, 6))).ravel()
    J = prob.jacobian(theta).toarray()
    numeric = numeric_jacobian(prob, theta, 1e-4)
    np.testing.assert_allclose(J, numeric, atol=atol * np.abs(J).max())


def test_terrain_and_slopes_are_refused_together():
    p = synthetic_problem(6, 3, seed=1)
    terrain = gridded(lambda e, n: 0.0 * e, (p.priors.x.min() - 9, p.priors.y.min() - 9, p.priors.x.max() + 9,
                                             p.priors.y.max() + 9), 0.5)
    with pytest.raises(OptionError, match="`slope_sigma`: must be None with a `terrain`"):
        align_poses(p.camera, p.priors, p.matches, terrain=terrain, slope_sigma=0.1)


# ---------------------------------------------------------------- the solve, on correspondences ray-cast by hand

@pytest.fixture(scope="module")
def relief_solves():
    """``relief_problem`` (0.6 m hills and a scarp, 120 frames) solved level, with planes, on the terrain model."""
    camera, truth, priors, matches, fixes, motion = relief_problem(0.6)
    height = _terrain(0.6)
    terrain = gridded(lambda e, n: height(e, n) - 1700.0, (truth[:, 0].min() - 8, truth[:, 1].min() - 8,
                                                          truth[:, 0].max() + 8, truth[:, 1].max() + 8), 0.05)
    # A depth sensor's elevation: the true one (range + ground, in a datum 1700 m up) with the altimeter's noise.
    true_elevation = truth[:, 2] + height(truth[:, 0], truth[:, 1]) - 1700.0
    elevation = priors.altitude - truth[:, 2] + true_elevation
    on_terrain = align_poses(camera, dataclasses.replace(priors, altitude=elevation), matches, fixes, None, motion,
                             terrain=terrain)
    planes = align_poses(camera, priors, matches, fixes, None, motion, slope_sigma=0.1, slope_step_sigma=0.05)
    level = align_poses(camera, priors, matches, fixes, None, motion)
    return truth, true_elevation, on_terrain, planes, level


def test_terrain_keeps_relief_out_of_the_poses(relief_solves):
    """Measured: median position error 15 mm on the terrain, 49 mm with planes, 118 mm level."""
    truth, true_elevation, on_terrain, planes, level = relief_solves
    err = {name: np.median(np.hypot(r.x - truth[:, 0], r.y - truth[:, 1]))
           for name, r in (("terrain", on_terrain), ("planes", planes), ("level", level))}
    assert err["terrain"] < 0.6 * err["planes"] < 0.6 * err["level"], err
    assert err["terrain"] < 0.03, err
    tilt = np.degrees(np.median(np.abs(on_terrain.pose_array()[:, 4:] - truth[:, 4:])))
    assert tilt < 0.15, tilt                                 # readings 0.1 deg off: the tilt stays with them
    assert on_terrain.slope is None
    # The third parameter is the elevation: it stays with its sensor (2 cm of noise).
    assert np.median(np.abs(on_terrain.altitude - true_elevation)) < 0.02


# ---------------------------------------------------------------- errors

def test_a_missing_dem_is_one_clean_error(tmp_path):
    survey = make_survey(tmp_path / "s", SynthOptions(frames=6, width=96, height=64, altitude=3.0, spacing=0.6))
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["optimize", str(survey["navigation"]), "--camera", str(survey["camera"]),
                                 "--crs", "EPSG:32625", "--dem", str(tmp_path / "missing.tif"),
                                 "-o", str(out / "o.txt"), "-q"])
    assert_clean_failure(r, out, "missing.tif")
    r = CliRunner().invoke(cli, ["optimize", str(survey["navigation"]), "--camera", str(survey["camera"]),
                                 "--crs", "EPSG:32625", "--dem", str(tmp_path / "missing.tif"), "--dem-band", "0",
                                 "-o", str(out / "o.txt"), "-q"])
    assert_clean_failure(r, out, "--dem-band")


# ---------------------------------------------------------------- a rendered relief survey, end to end

#: The realistic relief survey of tests/test_optimize_realistic.py (60 frames of 240 x 160 at 5 m over 1 m of
#: relief, drift 0.85 m, heading noise 3 degrees, a fix every 25th frame) with a DVL altimeter and a depth column.
RELIEF = dict(frames=60, width=240, height=160, nav_drift=0.09 * 90 ** 0.5, heading_noise_deg=3.0, fix_every=25,
              fix_sigma=0.1, seed=6, relief=1.0, altimeter="dvl")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The survey optimised without a DEM (planes, the default) and with its true dem.tif (by the CLI)."""
    survey = make_survey(tmp_path_factory.mktemp("relief_dem"), realistic_options(**RELIEF))
    out = tmp_path_factory.mktemp("relief_dem_opt")
    common = ["--camera", str(survey["camera"]), "--crs", "EPSG:32625", "--fixes", str(survey["fixes"]),
              "--nav-sigma", "1.5", "-q"]
    planes = optimize_from_files(survey["navigation"], out / "planes.txt", "EPSG:32625", camera_path=survey["camera"],
                                 fixes_path=survey["fixes"], nav_sigma=1.5)
    r = CliRunner().invoke(cli, ["optimize", str(survey["navigation"]), *common, "--dem", str(survey["dem"]),
                                 "-o", str(out / "dem.txt"), "--json"])
    assert r.exit_code == 0, r.output
    return survey, planes, json.loads(r.stdout), out


def _errors(survey, path):
    camera = read_camera(survey["camera"])
    truth = read_navigation(survey["navigation_true"])
    nav = read_navigation(path)
    return position_error(camera, nav, truth), pair_misalignment(camera, nav, truth, overlapping_pairs(camera, truth))


@pytest.mark.slow
def test_dem_beats_the_seafloor_planes(rendered):
    """Measured (seed 6): position error median 201 -> 87 mm, p90 260 -> 123 mm; misalignment p95 160 -> 11 mm."""
    survey, planes, dem, out = rendered
    err_planes, mis_planes = _errors(survey, out / "planes.txt")
    err, mis = _errors(survey, out / "dem.txt")
    print(f"\n  relief 1 m, DVL: position error median {1e3 * np.median(err_planes):.0f} -> "
          f"{1e3 * np.median(err):.0f} mm, p90 {1e3 * np.percentile(err_planes, 90):.0f} -> "
          f"{1e3 * np.percentile(err, 90):.0f} mm; misalignment p95 {1e3 * np.percentile(mis_planes, 95):.1f} -> "
          f"{1e3 * np.percentile(mis, 95):.1f} mm")
    assert np.median(err) <= np.median(err_planes)
    assert np.percentile(err, 90) <= np.percentile(err_planes, 90)
    assert np.median(err) <= 0.12 and np.percentile(err, 90) <= 0.17
    assert np.percentile(mis, 95) <= 0.025
    assert dem["nonplanar_frames"] == 0 and dem["sloped_frames"] is None   # the terrain fits; no planes solved


@pytest.mark.slow
def test_dem_output_moves_depth_and_altitude_together(rendered):
    """The solved elevation change goes into both columns, so ``lsgis cog --dem`` (which reads the depth)
    places the frames where the solve did; the depth stays within centimetres of the truth."""
    survey, _, _, out = rendered
    given, solved = read_navigation(survey["navigation"]), read_navigation(out / "dem.txt")
    truth = read_navigation(survey["navigation_true"])
    assert solved.depth is not None
    np.testing.assert_allclose(solved.altitude - given.altitude, given.depth - solved.depth, atol=2e-3)
    assert np.median(np.abs(solved.depth - truth.depth)) < 0.02
    assert not math.isclose(float(np.abs(solved.x - given.x).max()), 0.0)
