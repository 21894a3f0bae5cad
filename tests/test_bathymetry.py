"""``lsgis bathymetry``: soundings from depth + altitude placed by hand trigonometry, gridded against known truth."""

import json
import math

import numpy as np
import pytest
import rasterio
import rasterio.errors
from click.testing import CliRunner
from rio_cogeo.cogeo import cog_validate

from lsgis.cli.main import cli
from lsgis.core.camera import Camera
from lsgis.core.navigation import Navigation
from lsgis.errors import CancelledError, NavigationError, OptionError, OutputError
from lsgis.io.camera import camera_to_dict
from lsgis.io.navigation import write_navigation
from lsgis.products import bathymetry
from lsgis.products.bathymetry import (
    Soundings,
    default_max_distance,
    grid_elevation,
    pass_spacing,
    soundings_from_navigation,
    write_bathymetry,
)
from lsgis.workflows import bathymetry_from_files

X0, Y0 = 564300.0, 4127100.0  # UTM-sized coordinates: the triangulation must not lose millimetres to them
NOISE = 0.02  # sounding noise (depth), m
CRS = rasterio.crs.CRS.from_epsg(32625)


def surface(x, y):
    """The true seafloor elevation: a plane plus two sines, about 1500 m down."""
    u, v = np.asarray(x) - X0, np.asarray(y) - Y0
    return -1500.0 + 0.03 * u - 0.015 * v + 0.3 * np.sin(2 * np.pi * u / 25) + 0.2 * np.cos(2 * np.pi * v / 30 + 0.4)


def lawnmower(length=60.0, lines=21, spacing=2.0, step=0.4, noise=NOISE, seed=0, keep=None, z=surface):
    """A survey's navigation flying east-west lines over ``z``: depth + altitude consistent with it, depth noisy."""
    rng = np.random.default_rng(seed)
    along = np.arange(0.0, length, step)
    x = np.concatenate([X0 + (along if k % 2 == 0 else along[::-1]) for k in range(lines)])
    y = np.repeat(Y0 + spacing * np.arange(lines), len(along))
    heading = np.repeat(np.where(np.arange(lines) % 2 == 0, math.pi / 2, 3 * math.pi / 2), len(along))
    if keep is not None:
        m = keep(x, y)
        x, y, heading = x[m], y[m], heading[m]
    n = len(x)
    altitude = 3.0 + 0.5 * np.sin(np.arange(n) / 40.0)
    depth = -z(x, y) - altitude + rng.normal(0.0, noise, n)
    return Navigation([f"f{i:05d}.png" for i in range(n)], x, y, altitude, heading, np.zeros(n), np.zeros(n),
                      np.arange(n) + 2, depth=depth, source="nav.txt")


def cell_centres(grid):
    xs = grid.x0 + (np.arange(grid.width) + 0.5) * grid.pixel_size
    ys = grid.y0 - (np.arange(grid.height) + 0.5) * grid.pixel_size
    return np.meshgrid(xs, ys)


def nearest_distance(X, Y, sx, sy):
    """Brute force: each cell centre's distance to the nearest sounding (row by row, no k-d tree)."""
    out = np.empty(X.shape)
    for r in range(X.shape[0]):
        out[r] = np.sqrt(((X[r, :, None] - sx) ** 2 + (Y[r, :, None] - sy) ** 2).min(axis=1))
    return out


def one_pose(heading=0.0, pitch=0.0, roll=0.0, altitude=3.0, depth=100.0):
    return Navigation(["a.png"], np.array([X0]), np.array([Y0]), np.array([altitude]), np.array([heading]),
                      np.array([pitch]), np.array([roll]), np.array([2]), depth=np.array([depth]), source="n.txt")


# -- soundings -------------------------------------------------------------------------------------------------------


def test_sounding_is_minus_depth_plus_altitude_under_the_vehicle():
    nav = one_pose(altitude=3.25, depth=1496.5, pitch=0.2)
    s = soundings_from_navigation(nav)
    assert s.z[0] == pytest.approx(-1499.75)
    assert (s.x[0], s.y[0]) == (X0, Y0)  # no camera: under the reference point, whatever the attitude


def test_pitched_camera_lands_forward_by_h_tan_pitch():
    theta, h = math.radians(12.0), 4.0
    s = soundings_from_navigation(one_pose(pitch=theta, altitude=h), Camera(100, 80, 90.0, 90.0))
    assert s.y[0] - Y0 == pytest.approx(h * math.tan(theta), abs=1e-9)  # heading north: forward is north
    assert s.x[0] == pytest.approx(X0, abs=1e-9)
    assert s.z[0] == pytest.approx(-(100.0 + h))


def test_pitched_camera_with_lever_arm_heading_east():
    # Heading east, bow up by theta: body forward = (east cos t, up sin t), body down = (east sin t, down cos t).
    theta, h, a, c = math.radians(10.0), 3.0, 0.6, 0.25
    cam = Camera(100, 80, 90.0, 90.0, lever_arm=(a, 0.0, c))
    s = soundings_from_navigation(one_pose(heading=math.pi / 2, pitch=theta, altitude=h), cam)
    hc = h + a * math.sin(theta) - c * math.cos(theta)  # the camera's height above the floor
    east = a * math.cos(theta) + c * math.sin(theta) + hc * math.tan(theta)
    assert s.x[0] - X0 == pytest.approx(east, abs=1e-9)
    assert s.y[0] == pytest.approx(Y0, abs=1e-9)
    assert s.z[0] == pytest.approx(-(100.0 + h))


def test_rolled_camera_with_starboard_lever_arm_lands_to_port():
    # Heading north, starboard down by phi: starboard = (east cos p, down sin p), body down = (west sin p, down cos p).
    phi, h, b = math.radians(8.0), 3.0, 0.4
    cam = Camera(100, 80, 90.0, 90.0, cx=20.0, cy=70.0, lever_arm=(0.0, b, 0.0))  # off-centre K: axis unchanged
    s = soundings_from_navigation(one_pose(roll=phi, altitude=h), cam)
    hc = h - b * math.sin(phi)
    assert s.x[0] - X0 == pytest.approx(b * math.cos(phi) - hc * math.tan(phi), abs=1e-9)
    assert s.y[0] == pytest.approx(Y0, abs=1e-9)


def test_camera_below_the_seafloor_is_refused_naming_the_row():
    cam = Camera(100, 80, 90.0, 90.0, lever_arm=(0.0, 0.0, 3.5))  # 3.5 m down, 3 m altitude
    with pytest.raises(NavigationError, match="below the seafloor") as err:
        soundings_from_navigation(one_pose(altitude=3.0), cam)
    assert (err.value.path, err.value.line, err.value.field) == ("n.txt", 2, "altitude")


def test_no_depth_names_the_file_and_depth_column():
    nav = one_pose()
    nav.depth = None
    with pytest.raises(NavigationError) as err:
        soundings_from_navigation(nav)
    assert err.value.path == "n.txt" and err.value.field == "depth"
    assert "`depth_column`" in str(err.value) and "'Depth' column" in str(err.value)


# -- gridding --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method, median_bound, p95_bound", [("linear", 0.02, 0.05), ("cubic", 0.02, 0.05)])
def test_grid_recovers_the_surface_within_the_sounding_noise(method, median_bound, p95_bound):
    # Noise sigma 2 cm: a cell interpolates 3 soundings, so |error| has a median under sigma (measured 0.95 cm
    # linear, 1.1 cm cubic) and a 95th percentile under 2.5 sigma (2.8, 3.4 cm); the sines' curvature between
    # lines 2 m apart adds under 0.5 cm.
    s = soundings_from_navigation(lawnmower())
    grid, z = grid_elevation(s, 0.5, method=method)
    X, Y = cell_centres(grid)
    valid = np.isfinite(z)
    err = np.abs(z - surface(X, Y))[valid]
    assert np.median(err) < median_bound
    assert np.percentile(err, 95) < p95_bound
    assert valid.mean() > 0.98  # the lines are gridded between, not left as strips
    noiseless = grid_elevation(soundings_from_navigation(lawnmower(noise=0.0)), 0.5, method=method)[1]
    assert np.nanmedian(np.abs(noiseless - surface(X, Y))) < 0.005  # the interpolation's own error


def test_cells_far_from_every_sounding_are_nodata():
    hole = lambda x, y: np.hypot(x - X0 - 30, y - Y0 - 20) > 9  # noqa: E731  a 9 m hole mid-survey
    s = soundings_from_navigation(lawnmower(keep=hole))
    grid, z = grid_elevation(s, 0.5, max_distance=1.5)
    X, Y = cell_centres(grid)
    dist = nearest_distance(X, Y, s.x, s.y)
    assert np.isnan(z[dist > 1.5]).all()
    inside = (X > X0) & (X < X0 + 59.6) & (Y > Y0) & (Y < Y0 + 40)  # the survey's hull, a rectangle
    assert np.isfinite(z[(dist < 1.49) & inside]).all()
    assert np.isnan(z[np.hypot(X - X0 - 30, Y - Y0 - 20) < 7]).all()
    assert 0.05 < np.isnan(z).mean() < 0.2


def test_default_max_distance_bridges_neighbouring_lines_only():
    lines = soundings_from_navigation(lawnmower(spacing=2.0))
    assert pass_spacing(lines.x, lines.y) == pytest.approx(2.0, rel=0.02)
    assert default_max_distance(lines) == pytest.approx(0.75 * 2.0, rel=0.02)
    one = soundings_from_navigation(lawnmower(lines=1))
    assert pass_spacing(one.x, one.y) is None
    assert default_max_distance(one) == pytest.approx(3 * 0.4)
    # Two lines 40 m apart at 3 m altitude: not one survey's neighbouring lines, left as strips.
    apart = soundings_from_navigation(lawnmower(lines=2, spacing=40.0))
    spacing = pass_spacing(apart.x, apart.y)
    assert spacing is None or spacing > 30
    assert default_max_distance(apart) == pytest.approx(3 * 0.4)
    z = grid_elevation(apart, 0.5)[1]
    assert np.isnan(z[10:-10]).all()  # nothing invented between


def test_nearest_takes_the_nearest_sounding():
    s = soundings_from_navigation(lawnmower(length=20.0, lines=5))
    grid, z = grid_elevation(s, 0.5, method="nearest", max_distance=1.0)
    X, Y = cell_centres(grid)
    for r, c in [(3, 4), (10, 20), (grid.height // 2, grid.width - 3)]:
        d = np.hypot(X[r, c] - s.x, Y[r, c] - s.y)
        assert z[r, c] == np.float32(s.z[np.argmin(d)]) if d.min() <= 1.0 else np.isnan(z[r, c])
    assert grid.x0 <= s.x.min() - 1.0  # nearest reaches max_distance beyond the outer soundings


def test_smoothing_respects_nodata():
    hole = lambda x, y: np.hypot(x - X0 - 30, y - Y0 - 20) > 9  # noqa: E731
    flat = lambda x, y: np.full(np.shape(x), -50.0)  # noqa: E731
    s = soundings_from_navigation(lawnmower(keep=hole, noise=0.0, z=flat))
    _, plain = grid_elevation(s, 0.5, max_distance=1.5)
    _, smooth = grid_elevation(s, 0.5, max_distance=1.5, smooth=2.0)
    assert np.array_equal(np.isnan(plain), np.isnan(smooth))  # nodata stays nodata, none is filled
    # Normalised: a flat floor stays flat up to the hole's edge (a plain Gaussian would pull it toward 0 there).
    assert np.nanmax(np.abs(smooth + 50.0)) < 1e-4


def test_smoothing_averages_noise():
    s = soundings_from_navigation(lawnmower(noise=0.05))
    grid, plain = grid_elevation(s, 0.5)
    _, smooth = grid_elevation(s, 0.5, smooth=0.75)
    truth = surface(*cell_centres(grid))
    assert np.nanmedian(np.abs(smooth - truth)) < 0.7 * np.nanmedian(np.abs(plain - truth))


def test_row_blocks_grid_as_the_whole():
    hole = lambda x, y: np.hypot(x - X0 - 30, y - Y0 - 20) > 9  # noqa: E731
    s = soundings_from_navigation(lawnmower(keep=hole))
    _, whole = grid_elevation(s, 0.5, smooth=1.0)
    _, blocks = grid_elevation(s, 0.5, smooth=1.0, block_cells=3 * 120)  # blocks of 3 rows, a 8-row halo
    np.testing.assert_allclose(blocks, whole, rtol=0, atol=2e-4, equal_nan=True)


def test_soundings_on_one_line_need_nearest():
    s = Soundings(X0 + np.arange(10.0), np.full(10, Y0), np.full(10, -10.0), np.full(10, 3.0))
    with pytest.raises(NavigationError, match="one line"):
        grid_elevation(s, 0.5)
    _, z = grid_elevation(s, 0.5, method="nearest")
    assert np.nanmax(z) == -10.0


@pytest.mark.parametrize("kw, parameter", [({"cell": 0}, "cell"), ({"cell": float("nan")}, "cell"),
                                           ({"max_distance": -1.0}, "max_distance"), ({"smooth": -1}, "smooth"),
                                           ({"method": "spline"}, "method")])
def test_bad_options_name_their_parameter(kw, parameter):
    s = soundings_from_navigation(lawnmower(length=5.0, lines=3))
    with pytest.raises(OptionError) as err:
        grid_elevation(s, **{"cell": 0.5, **kw})
    assert err.value.parameter == parameter


# -- the COG ---------------------------------------------------------------------------------------------------------


def test_writes_a_float32_elevation_cog(tmp_path):
    s = soundings_from_navigation(lawnmower(length=300.0, lines=4))
    out = tmp_path / "seafloor.tif"
    summary = write_bathymetry(out, CRS, s, 0.5)
    assert cog_validate(str(out), strict=True)[0]
    with rasterio.open(out) as src:
        assert src.driver == "GTiff" and src.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert src.overviews(1)  # 600 cells wide: the COG driver made overviews
        assert src.dtypes == ("float32",) and math.isnan(src.nodata)
        assert src.crs.to_epsg() == 32625
        assert src.units == ("m",) and src.descriptions == ("elevation",)
        tags = src.tags()
        assert tags["LSGIS_DEM_CONVENTION"] == "elevation" and tags["LSGIS_VERTICAL_UNITS"] == "metre"
        assert tags["LSGIS_SOUNDINGS"] == str(len(s))
        z = src.read(1)
        assert float(src.tags(1)["STATISTICS_MINIMUM"]) == pytest.approx(np.nanmin(z))
        assert src.transform.a == 0.5 and src.transform.c % 0.5 == 0 and src.transform.f % 0.5 == 0
    assert summary.minimum == pytest.approx(np.nanmin(z)) and summary.maximum == pytest.approx(np.nanmax(z))
    assert summary.nodata_fraction == pytest.approx(np.isnan(z).mean())
    assert np.nanmedian(np.abs(z - surface(*cell_centres(summary.grid)))) < NOISE
    assert [p.name for p in tmp_path.iterdir()] == ["seafloor.tif"]  # the staging file is gone


def test_the_dem_reader_reads_it_as_elevations(tmp_path):
    from lsgis.io import dem  # lsgis cog --dem's reader: it goes by LSGIS_DEM_CONVENTION
    hole = lambda x, y: np.hypot(x - X0 - 15, y - Y0 - 6) > 3  # noqa: E731
    s = soundings_from_navigation(lawnmower(length=30.0, lines=7, keep=hole))
    out = tmp_path / "seafloor.tif"
    summary = write_bathymetry(out, CRS, s, 0.5)
    with rasterio.open(out) as src:
        z = src.read(1)
    terrain = dem.read_dem(out, CRS, summary.grid.bounds)
    inner = (slice(1, -1), slice(1, -1))  # the reader reads one cell more each side
    assert (terrain.x0, terrain.y0, terrain.cell) == (summary.grid.x0 - 0.5, summary.grid.y0 + 0.5, 0.5)
    valid = np.isfinite(z)
    np.testing.assert_allclose(terrain.z[inner][valid], z[valid], atol=1e-4)  # positive up, not negated
    assert np.array_equal(terrain.filled[inner], ~valid)  # NaN read as nodata


def nav_file(tmp_path, nav=None):
    path = tmp_path / "nav.txt"
    write_navigation(path, nav or lawnmower(length=30.0, lines=6))
    return path


def test_failed_write_leaves_the_earlier_output_and_no_temporary(tmp_path, monkeypatch):
    nav = nav_file(tmp_path)
    out = tmp_path / "seafloor.tif"
    out.write_bytes(b"earlier")

    def broken(src, dst, profile, threads=None):
        dst.write_bytes(b"half a COG")
        raise rasterio.errors.RasterioError("write error")

    monkeypatch.setattr(bathymetry, "write_cog", broken)
    with pytest.raises(OutputError):
        bathymetry_from_files(nav, out, "EPSG:32625")
    assert out.read_bytes() == b"earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nav.txt", "seafloor.tif"]


def test_cancelled_run_leaves_nothing(tmp_path):
    nav = nav_file(tmp_path)

    def cancel(fraction, message):
        if message == "gridding":
            raise CancelledError("stop")

    with pytest.raises(CancelledError):
        bathymetry_from_files(nav, tmp_path / "seafloor.tif", "EPSG:32625", progress=cancel)
    assert [p.name for p in tmp_path.iterdir()] == ["nav.txt"]


def test_unwritable_output_folder_is_refused_before_reading(tmp_path):
    nav = nav_file(tmp_path)
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match="file"):
        bathymetry_from_files(nav, tmp_path / "file" / "seafloor.tif", "EPSG:32625")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "nav.txt"]


def test_camera_moves_the_grid_by_h_tan_pitch(tmp_path):
    flat = lambda x, y: np.full(np.shape(x), -80.0)  # noqa: E731
    nav = lawnmower(length=20.0, lines=4, z=flat, noise=0.0)
    nav.altitude[:] = 3.0
    nav.depth[:] = 77.0
    nav.heading[:] = 0.0
    nav.pitch[:] = math.atan(1.0 / 3.0)  # heading north at 3 m: every sounding 1 m north
    path = nav_file(tmp_path, nav)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(camera_to_dict(Camera(100, 80, 90.0, 90.0))))
    under = bathymetry_from_files(path, tmp_path / "a.tif", "EPSG:32625")
    seen = bathymetry_from_files(path, tmp_path / "b.tif", "EPSG:32625", camera_path=camera)
    assert np.subtract(seen.summary.grid.bounds, under.summary.grid.bounds) == pytest.approx([0, 1, 0, 1])
    assert seen.summary.minimum == seen.summary.maximum == -80.0


# -- the command -----------------------------------------------------------------------------------------------------


def test_cli_json_round_trip(tmp_path):
    nav = nav_file(tmp_path)
    out = tmp_path / "seafloor.tif"
    res = CliRunner().invoke(cli, ["bathymetry", str(nav), "--crs", "EPSG:32625", "-o", str(out), "--cell", "0.25",
                                   "--smooth", "0.5", "--json", "-q"])
    assert res.exit_code == 0, res.output
    [line] = res.stdout.strip().splitlines()
    found = json.loads(line)
    with rasterio.open(out) as src:
        z = src.read(1)
        assert found["width"] == src.width and found["height"] == src.height
        assert found["bounds"] == pytest.approx(list(src.bounds))
        assert found["cell"] == 0.25
    assert found["output"] == str(out) and found["soundings"] == 75 * 6
    assert found["elevation_min"] == pytest.approx(float(np.nanmin(z)))
    assert found["elevation_max"] == pytest.approx(float(np.nanmax(z)))
    assert found["nodata_fraction"] == pytest.approx(float(np.isnan(z).mean()))
    assert found["method"] == "linear" and found["smooth"] == 0.5 and found["convention"] == "elevation"
    assert found["max_distance"] == pytest.approx(1.5, rel=0.02)


def test_cli_no_depth_says_depth_column(tmp_path):
    nav = lawnmower(length=10.0, lines=3)
    nav.depth = None
    path = nav_file(tmp_path, nav)
    res = CliRunner().invoke(cli, ["bathymetry", str(path), "--crs", "EPSG:32625", "-o", str(tmp_path / "s.tif"),
                                   "--json"])
    assert res.exit_code == 1
    error = json.loads(res.stdout.strip().splitlines()[-1])["error"]
    assert error["type"] == "NavigationError" and error["file"] == str(path) and error["field"] == "depth"
    assert "--depth-column" in error["message"] and "`" not in error["message"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nav.txt"]


def test_cli_depth_column_reads_a_headerless_file(tmp_path):
    nav = lawnmower(length=10.0, lines=3)
    path = nav_file(tmp_path, nav)
    lines = path.read_text().splitlines()[1:]  # no header: the column says which is the depth
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "s.tif"
    res = CliRunner().invoke(cli, ["bathymetry", str(path), "--crs", "EPSG:32625", "-o", str(out), "--depth-column",
                                   "8", "--json", "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["soundings"] == len(nav)
    with rasterio.open(out) as src:
        grid_min = float(np.nanmin(src.read(1)))
    assert grid_min >= float(np.min(-(nav.depth + nav.altitude))) - 1e-3
