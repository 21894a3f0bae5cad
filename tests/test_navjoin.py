"""Navigation joins: a 1 Hz series of a known smooth trajectory, images every 13 s (as ARGO II's).

Every expected value comes from the analytic trajectory or from pyproj called
here directly, never from lsgis.io.navjoin itself.
"""

import math
import warnings
from datetime import datetime, timedelta, timezone

import numpy as np
import pyproj
import pytest
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.errors import BadFrameWarning, FrameError, NavigationError
from lsgis.io.navigation import read_navigation
from lsgis.io.navjoin import join_navigation, read_nav_series, time_from_name, utm_crs

T0 = datetime(1996, 7, 23, 1, 0, 0, tzinfo=timezone.utc)


def trajectory(t):
    """Position (m), altitude (m), heading/pitch/roll (degrees) at ``t`` seconds after T0."""
    w = 2 * math.pi
    return {"x": 564300 + 0.2 * t + 2.0 * np.sin(w * t / 300), "y": 4127100 + 0.1 * t + 1.5 * np.cos(w * t / 250),
            "altitude": 8 + 0.5 * np.sin(w * t / 200),
            # Wanders 340..20 deg: crosses north (359 -> 1) several times.
            "heading": np.mod(0.0 + 20 * np.sin(w * t / 400), 360), "pitch": 3 * np.sin(w * t / 90),
            "roll": 2 * np.cos(w * t / 70)}


def write_series(path, t, header="time,x,y,altitude,heading,pitch,roll", degrees=True, drop=None, lonlat=None):
    p = trajectory(t)
    conv = (lambda a: a) if degrees else np.radians
    rows = [header]
    for k in range(len(t)):
        if drop is not None and drop[0] <= t[k] <= drop[1]:
            continue
        stamp = (T0 + timedelta(seconds=float(t[k]))).timestamp()
        pos = (f"{lonlat[0][k]:.9f},{lonlat[1][k]:.9f}" if lonlat is not None else f"{p['x'][k]:.6f},{p['y'][k]:.6f}")
        rows.append(f"{stamp:.3f},{pos},{p['altitude'][k]:.6f},{conv(p['heading'][k]):.9f},"
                    f"{conv(p['pitch'][k]):.9f},{conv(p['roll'][k]):.9f}")
    path.write_text("\n".join(rows) + "\n")
    return path


def make_images(folder, seconds):
    folder.mkdir(parents=True, exist_ok=True)
    for s in seconds:
        (folder / f"ESC.{(T0 + timedelta(seconds=float(s))).strftime('%y%m%d_%H%M%S')}.png").write_bytes(b"")
    return folder


def circular_error_deg(a_rad, b_deg):
    return np.abs((np.degrees(a_rad) - b_deg + 180) % 360 - 180)


def test_time_from_seed_style_name():
    assert time_from_name("ESC.960723_014628") == datetime(1996, 7, 23, 1, 46, 28, tzinfo=timezone.utc).timestamp()
    assert time_from_name("cam_2019-06-01T10-00-05.jpg", "%Y-%m-%dT%H-%M-%S") == \
        datetime(2019, 6, 1, 10, 0, 5, tzinfo=timezone.utc).timestamp()
    with pytest.raises(ValueError, match="no time stamp"):
        time_from_name("frame_00001.png")


def test_interpolated_poses_match_the_trajectory(tmp_path, capsys):
    # Samples on half seconds, images on whole seconds: every image halfway between samples,
    # where linear interpolation errs most.
    t = np.arange(0, 1201, 1.0) + 0.5
    nav = write_series(tmp_path / "nav.csv", t)
    shots = np.arange(5, 1190, 13.0)
    make_images(tmp_path / "images", shots)
    res = join_navigation(nav, tmp_path / "images", tmp_path / "out" / "nav.txt", degrees=True)
    out = read_navigation(res.navigation)
    assert res.frames == len(shots) == len(out) and res.crs is None
    want = trajectory(shots)
    errors = {"x": np.abs(out.x - want["x"]).max(), "y": np.abs(out.y - want["y"]).max(),
              "altitude": np.abs(out.altitude - want["altitude"]).max(),
              "heading": circular_error_deg(out.heading, want["heading"]).max(),
              "pitch": np.abs(np.degrees(out.pitch) - want["pitch"]).max(),
              "roll": np.abs(np.degrees(out.roll) - want["roll"]).max()}
    with capsys.disabled():
        print("\n  navjoin max errors vs analytic: " + ", ".join(
            f"{k} {v:.2e} {'deg' if k in ('heading', 'pitch', 'roll') else 'm'}" for k, v in errors.items()), end="")
    # Linear interpolation at 1 Hz errs by at most dt^2/8 |f''| = A w^2 / 8 for a sine of amplitude A,
    # plus the written file's rounding (0.05 mm in x/y, 0.5 um in altitude, 1e-9 rad in angles).
    w = 2 * math.pi
    bound = {"x": 2.0 * (w / 300) ** 2 / 8 + 5e-5, "y": 1.5 * (w / 250) ** 2 / 8 + 5e-5,
             "altitude": 0.5 * (w / 200) ** 2 / 8 + 5e-7, "heading": 20 * (w / 400) ** 2 / 8 + 1e-7,
             "pitch": 3 * (w / 90) ** 2 / 8 + 1e-7, "roll": 2 * (w / 70) ** 2 / 8 + 1e-7}
    for k in bound:
        assert errors[k] <= bound[k] * 1.01, (k, errors[k], bound[k])
        assert errors[k] > 0.2 * bound[k], (k, "images not between samples: the test would not test")
    assert np.all((out.heading >= 0) & (out.heading < 2 * math.pi))
    assert np.allclose(out.time, [(T0 + timedelta(seconds=s)).timestamp() for s in shots], atol=1e-3)
    assert out.images[0] == "../images/" + sorted(p.name for p in (tmp_path / "images").iterdir())[0]
    assert out.paths[0].resolve() == sorted((tmp_path / "images").iterdir())[0].resolve()


def test_heading_wraps_through_north(tmp_path):
    stamp = T0.timestamp()
    (tmp_path / "nav.csv").write_text("Time,Easting,Northing,Alt,Yaw,Pitch,Roll\n"
                                      f"{stamp},0,0,5,359,0,0\n{stamp + 2},2,0,5,1,0,0\n"
                                      f"{stamp + 4},4,0,5,3,0,0\n")
    (tmp_path / "list.txt").write_text(f"a.png {stamp + 1}\nb.png {stamp + 0.5}\nc.png {stamp + 3}\n")
    res = join_navigation(tmp_path / "nav.csv", tmp_path / "list.txt", tmp_path / "nav.txt", degrees=True)
    out = read_navigation(res.navigation)
    # Through north: 0, 359.5 and 2 deg -- a plain average of 359 and 1 would give 180.
    assert circular_error_deg(out.heading, np.array([0.0, 359.5, 2.0])).max() < 1e-6
    assert np.allclose(out.x, [1.0, 0.5, 3.0])


def test_gap_is_refused_or_skipped_with_a_warning(tmp_path):
    t = np.arange(0, 301, 1.0)
    nav = write_series(tmp_path / "nav.csv", t, drop=(100.5, 130.5))  # no samples between 100 and 131 s
    make_images(tmp_path / "images", [20, 115, 200])
    name = f"ESC.{(T0 + timedelta(seconds=115)).strftime('%y%m%d_%H%M%S')}.png"
    with pytest.raises(FrameError, match=rf"{name}.*31 s gap") as info:
        join_navigation(nav, tmp_path / "images", tmp_path / "nav.txt", degrees=True, max_gap=5)
    assert not (tmp_path / "nav.txt").exists()
    assert "lines" in str(info.value)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = join_navigation(nav, tmp_path / "images", tmp_path / "nav.txt", degrees=True, max_gap=5,
                              skip_bad_frames=True)
    assert [w.category for w in caught] == [BadFrameWarning] and name in str(caught[0].message)
    assert res.frames == 2 and len(res.skipped) == 1
    assert name not in (tmp_path / "nav.txt").read_text()
    # A larger limit interpolates across the gap.
    assert join_navigation(nav, tmp_path / "images", tmp_path / "nav2.txt", degrees=True, max_gap=40).frames == 3


def test_image_outside_the_span_is_an_error_naming_it(tmp_path):
    nav = write_series(tmp_path / "nav.csv", np.arange(0, 60, 1.0))
    make_images(tmp_path / "images", [10, 75])
    name = f"ESC.{(T0 + timedelta(seconds=75)).strftime('%y%m%d_%H%M%S')}.png"
    with pytest.raises(FrameError, match=rf"{name}.*outside the navigation's time span"):
        join_navigation(nav, tmp_path / "images", tmp_path / "nav.txt", degrees=True)


@pytest.mark.parametrize("lon, lat, epsg", [(-32.28, 37.29, 32625), (151.2, -33.9, 32756), (5.0, 60.0, 32632)])
def test_lonlat_goes_to_the_median_positions_utm_zone(tmp_path, lon, lat, epsg):
    t = np.arange(0, 60, 1.0)
    lons, lats = lon + 1e-5 * t, lat + 5e-6 * t
    nav = write_series(tmp_path / "nav.csv", t, header="t,Longitude,Latitude,altitude,heading,pitch,roll",
                       lonlat=(lons, lats))
    make_images(tmp_path / "images", [13, 26])
    res = join_navigation(nav, tmp_path / "images", tmp_path / "nav.txt", degrees=True)
    assert res.crs.to_epsg() == epsg and res.projected_from_lonlat
    assert utm_crs([lon], [lat]).to_epsg() == epsg
    tr = pyproj.Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    ex, ey = tr.transform(np.interp([13, 26], t, lons), np.interp([13, 26], t, lats))
    out = read_navigation(res.navigation)
    # 1 mm: lon/lat are linear in t here, and the projection is linear over 1 m.
    assert np.abs(out.x - ex).max() < 1e-3 and np.abs(out.y - ey).max() < 1e-3


def test_explicit_crs_is_used(tmp_path):
    t = np.arange(0, 30, 1.0)
    nav = write_series(tmp_path / "nav.csv", t, header="time,lon,lat,altitude,heading,pitch,roll",
                       lonlat=(np.full(30, -32.28), np.full(30, 37.29)))
    make_images(tmp_path / "images", [13])
    res = join_navigation(nav, tmp_path / "images", tmp_path / "nav.txt", crs="EPSG:32626", degrees=True)
    ex, _ = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32626", always_xy=True).transform(-32.28, 37.29)
    assert res.crs.to_epsg() == 32626 and abs(read_navigation(res.navigation).x[0] - ex) < 1e-3


def test_aliases_units_and_overrides(tmp_path):
    t = np.arange(0, 40, 1.0)
    nav = write_series(tmp_path / "nav.csv", t, header="TIMESTAMP,UTMX,utm_y,Alt [m],Heading (rad),Pitch,ROLL",
                       degrees=False)
    s = read_nav_series(nav)
    assert np.allclose(np.degrees(s.pitch), trajectory(t)["pitch"], atol=1e-6)
    assert s.columns["altitude"] == "Alt [m]"
    # Radian values read with --degrees are fine (small), but degrees without it are refused.
    deg = write_series(tmp_path / "deg.csv", t, degrees=True)
    with pytest.raises(NavigationError, match="pass `degrees`"):
        read_nav_series(deg)
    other = write_series(tmp_path / "o.csv", t, header="time,x,y,dvl_range,heading,pitch,roll")
    assert np.allclose(read_nav_series(other, degrees=True, columns={"altitude": "dvl_range"}).altitude,
                       trajectory(t)["altitude"], atol=1e-6)


def test_depth_alone_cannot_give_altitude(tmp_path):
    nav = write_series(tmp_path / "nav.csv", np.arange(0, 5, 1.0), header="time,x,y,depth,heading,pitch,roll")
    with pytest.raises(NavigationError, match="depth.*cannot give the altitude") as info:
        read_nav_series(nav, degrees=True)
    assert info.value.line == 1 and info.value.field == "altitude"


def test_bad_values_name_file_line_and_column(tmp_path):
    nav = write_series(tmp_path / "nav.csv", np.arange(0, 10, 1.0))
    lines = nav.read_text().splitlines()
    cells = lines[4].split(",")
    cells[5] = "level"
    lines[4] = ",".join(cells)
    nav.write_text("\n".join(lines) + "\n")
    with pytest.raises(NavigationError) as info:
        read_nav_series(nav, degrees=True)
    assert (info.value.line, info.value.field) == (5, "pitch") and str(nav) in str(info.value)
    lines[4] = lines[2]  # a time repeated after a later one
    nav.write_text("\n".join(lines) + "\n")
    with pytest.raises(NavigationError, match="times must increase") as info:
        read_nav_series(nav, degrees=True)
    assert (info.value.line, info.value.field) == (5, "time")
    nav.write_text("time,x,y,altitude,heading,pitch\n1,2,3,4,5,6\n")
    with pytest.raises(NavigationError, match="no roll column") as info:
        read_nav_series(nav, degrees=True)
    assert info.value.line == 1


def test_cli_end_to_end_and_clean_failure(tmp_path):
    t = np.arange(0, 200, 1.0)
    nav = write_series(tmp_path / "nav.csv", t, header="time,lon,lat,altitude,heading,pitch,roll",
                       lonlat=(-32.28 + 1e-6 * t, 37.29 + 1e-6 * t))
    make_images(tmp_path / "images", [13, 26, 39])
    out = tmp_path / "o" / "nav.txt"
    res = CliRunner().invoke(cli, ["navjoin", str(nav), "--images", str(tmp_path / "images"), "--degrees",
                                   "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    assert "3 frames" in res.output and "EPSG:32625" in res.output
    assert len(read_navigation(out)) == 3
    make_images(tmp_path / "images", [500])
    bad_out = tmp_path / "bad" / "nav.txt"
    res = CliRunner().invoke(cli, ["navjoin", str(nav), "--images", str(tmp_path / "images"), "--degrees",
                                   "-o", str(bad_out), "-q"])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: ") and "outside" in lines[0]
    assert not bad_out.exists() and not list(bad_out.parent.iterdir())
    res = CliRunner().invoke(cli, ["navjoin", str(nav), "--images", str(tmp_path / "images"), "--degrees",
                                   "--column", "nonsense", "-o", str(bad_out), "-q"])
    assert res.exit_code == 1 and "--column" in res.output


def test_a_bad_time_regex_is_an_option_error_from_the_library_before_any_file_is_read(tmp_path):
    """``join_navigation(time_regex="(")`` raises an OptionError naming ``time_regex`` (not a bare re.error),
    before reading the series (which here does not exist) or writing anything."""
    from lsgis.errors import OptionError

    with pytest.raises(OptionError, match=r"^`time_regex`: '\(' is not a regular expression") as info:
        join_navigation(tmp_path / "missing.csv", tmp_path, tmp_path / "nav.txt", time_regex="(")
    assert info.value.parameter == "time_regex"
    assert not list(tmp_path.iterdir())


def depth_of(t):
    """The vehicle's depth (m, positive down) at ``t`` seconds after T0: a slow descent and a swell."""
    return 1700 + 0.3 * t + 4.0 * np.sin(2 * math.pi * t / 120)


def add_depth(path, t, name="depth", values=None):
    """Append a depth column named ``name`` to a series written by :func:`write_series` (no rows dropped)."""
    lines = path.read_text().splitlines()
    values = [f"{d:.6f}" for d in depth_of(t)] if values is None else values
    path.write_text("\n".join([f"{lines[0]},{name}"] + [f"{row},{d}" for row, d in zip(lines[1:], values)]) + "\n")
    return path


def test_depth_is_interpolated_at_the_image_times_and_written(tmp_path):
    t = np.arange(0, 601, 1.0) + 0.5  # images halfway between samples, as above
    nav = add_depth(write_series(tmp_path / "nav.csv", t), t, name="Depth (m)")
    shots = np.arange(5, 590, 13.0)
    make_images(tmp_path / "images", shots)
    res = join_navigation(nav, tmp_path / "images", tmp_path / "out" / "nav.txt", degrees=True)
    assert (tmp_path / "out" / "nav.txt").read_text().splitlines()[0].endswith(" Time Depth")
    out = read_navigation(res.navigation)
    error = np.abs(out.depth - depth_of(shots)).max()
    # dt^2/8 |f''| for the swell (the descent is linear), plus the file's rounding (0.05 mm).
    bound = 4.0 * (2 * math.pi / 120) ** 2 / 8 + 5e-5
    assert 0.2 * bound < error <= bound * 1.01, (error, bound)
    assert np.abs(out.altitude - trajectory(shots)["altitude"]).max() < 1e-3  # the other columns unchanged


def test_depth_aliases_and_the_columns_mapping(tmp_path):
    t = np.arange(0, 40, 1.0)
    s = read_nav_series(add_depth(write_series(tmp_path / "a.csv", t), t, name="Vehicle_Depth"), degrees=True)
    assert s.columns["depth"] == "Vehicle_Depth" and np.allclose(s.depth, depth_of(t), atol=1e-6)
    s = read_nav_series(add_depth(write_series(tmp_path / "b.csv", t), t, name="ctd_p"), degrees=True,
                        columns={"depth": "ctd_p"})
    assert np.allclose(s.depth, depth_of(t), atol=1e-6)
    # `z` may be an elevation (positive up): never read as the depth.
    z = add_depth(write_series(tmp_path / "z.csv", t), t, name="z")
    assert read_nav_series(z, degrees=True).depth is None
    make_images(tmp_path / "images", [13, 26])
    res = join_navigation(z, tmp_path / "images", tmp_path / "nav.txt", degrees=True)
    assert read_navigation(res.navigation).depth is None
    assert "Depth" not in (tmp_path / "nav.txt").read_text().splitlines()[0]
    # Through the CLI's --column.
    out = tmp_path / "cli.txt"
    cli_res = CliRunner().invoke(cli, ["navjoin", str(tmp_path / "b.csv"), "--images", str(tmp_path / "images"),
                                       "--degrees", "--column", "depth=ctd_p", "-o", str(out), "-q"])
    assert cli_res.exit_code == 0, cli_res.output
    assert np.allclose(read_navigation(out).depth, depth_of(np.array([13.0, 26.0])), atol=1e-4)


@pytest.mark.parametrize("token,words", [("20000", "not a vehicle's depth"), ("nan", "not a finite number"),
                                         ("deep", "not a number")])
def test_a_bad_depth_names_file_line_and_column(tmp_path, token, words):
    t = np.arange(0, 10, 1.0)
    values = [f"{d:.3f}" for d in depth_of(t)]
    values[3] = token
    nav = add_depth(write_series(tmp_path / "nav.csv", t), t, name="Depth", values=values)
    with pytest.raises(NavigationError, match=words) as info:
        read_nav_series(nav, degrees=True)
    assert (info.value.line, info.value.field) == (5, "Depth") and str(nav) in str(info.value)
    if token == "20000":
        assert "metres below the sea surface, positive down" in str(info.value)
