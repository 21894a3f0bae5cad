"""Heading recovery (seed section 2, [10]-[11]) on synthetic surveys whose compass record is garbage.

Frames are rendered from the true poses; the navigation the recovery sees has
drifting positions and a uniform-random heading column. The truth is
``navigation_true.txt``.
"""

import dataclasses
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from lsgis.align.heading import HeadingOptions, frame_sets, recover_heading
from lsgis.align.registration import RegistrationOptions
from lsgis.cli.main import cli
from lsgis.core.navigation import Navigation
from lsgis.errors import FrameError, InputError, OptionError
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation, write_navigation
from lsgis.testing.synth import Seafloor, SynthOptions, _render, lawnmower, make_survey, make_texture

# `make test-fast` skips these: headings are recovered from rendered frames by registration.
pytestmark = pytest.mark.slow

#: Small frames are enough for the heading; fewer features keep the test short.
FAST = HeadingOptions(registration=RegistrationOptions(max_features=500))
CAMERA = dict(width=192, height=128, fx=240.0, fy=236.0, altitude=4.0)


def angle_error_deg(a, b):
    return np.degrees(np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi))


def garble(nav: Navigation, seed=5) -> Navigation:
    """The navigation with its heading column replaced by uniform noise (a broken compass)."""
    return dataclasses.replace(nav, heading=np.random.default_rng(seed).uniform(0, 2 * np.pi, len(nav)))


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """Crossing lines, 8 deg crab, 2 deg attitude, 1 m of navigation drift, heading garbled."""
    s = make_survey(tmp_path_factory.mktemp("heading"), SynthOptions(
        frames=300, **CAMERA, attitude_deg=2.0, crab_deg=8.0, spacing=1.2, line_spacing=1.6, pattern="grid",
        nav_drift=1.0, truth=False, seed=3))
    nav = garble(read_navigation(s["navigation"]))
    cam = read_camera(s["camera"])
    result = recover_heading(nav, cam, window=20, options=FAST)
    return {"nav": nav, "cam": cam, "true": read_navigation(s["navigation_true"]), "result": result}


def test_recovers_a_garbage_heading_within_two_degrees(grid):
    result, true = grid["result"], grid["true"]
    assert result.counts() == {"recovered": 300}
    error = angle_error_deg(result.heading, true.heading)
    # Measured: median 0.21, p95 0.92, max 1.02 deg (window 20).
    assert np.median(error) < 0.5 and error.max() < 2.0, (np.median(error), np.percentile(error, 95), error.max())
    # The seed's window of 10 over the same registrations: the navigation's
    # drift over a shorter baseline costs accuracy (measured median 0.43,
    # p95 1.63, max 2.77 deg).
    ten = recover_heading(grid["nav"], grid["cam"], window=10, options=FAST, consecutive=result.registration)
    error = angle_error_deg(ten.heading, true.heading)
    assert np.median(error) < 1.0 and np.percentile(error, 95) < 2.5
    assert np.nanmedian(ten.set_residual_m) < 0.2


def test_line_ends_and_crab_are_right(grid):
    result, true = grid["result"], grid["true"]
    error = angle_error_deg(result.heading, true.heading)
    turn = angle_error_deg(true.heading[1:], true.heading[:-1]) > 150
    ends = np.unique(np.concatenate([np.flatnonzero(turn), np.flatnonzero(turn) + 1]))
    assert len(ends) >= 20
    assert error[ends].max() < 2.0
    # The heading is not the track direction: the crab (up to 8 deg) is recovered.
    d = np.gradient(np.column_stack([true.x, true.y]), axis=0)
    track = np.arctan2(d[:, 0], d[:, 1])
    inner = np.setdiff1d(np.arange(1, len(true) - 1), ends)
    assert angle_error_deg(track[inner], true.heading[inner]).max() > 5.0
    assert error[inner].max() < 2.0


def render_survey(out, opts: SynthOptions, pose: dict, recorded: dict | None = None) -> Navigation:
    """Frames of ``pose`` rendered as :func:`lsgis.testing.synth.make_survey` does, with a navigation file.

    For poses synth's patterns do not make (a vehicle that keeps its
    orientation while the track reverses).
    """
    (out / "images").mkdir(parents=True)
    camera = opts.camera()
    gsd = opts.altitude / math.sqrt(camera.fx * camera.fy)
    seafloor = Seafloor(make_texture(opts.texture_size, opts.seed), gsd / 2.0,
                        (opts.origin[0] - 50.0, opts.origin[1] + 50.0))
    names = [f"images/frame_{k:05d}.png" for k in range(opts.frames)]
    for k, name in enumerate(names):
        cv2.imwrite(str(out / name), _render(camera, seafloor, pose, k, None, 255.0, np.uint8))
    p = recorded or pose
    nav = Navigation(names, p["x"], p["y"], p["altitude"], p["heading"], p["pitch"], p["roll"],
                     np.arange(opts.frames) + 2, base_dir=out)
    write_navigation(out / "navigation.txt", nav)
    return read_navigation(out / "navigation.txt")


def test_vehicle_keeping_its_orientation_through_turns(tmp_path):
    """The seed's apparent 180 deg flips: ARGO II pointed ~100 deg whichever way the track ran."""
    opts = SynthOptions(frames=40, **CAMERA, attitude_deg=1.0, spacing=1.0, line_spacing=1.6, frames_per_line=10)
    pose = lawnmower(opts, np.random.default_rng(0))
    k = np.arange(opts.frames)
    pose["heading"] = np.radians(100.0 + 3.0 * np.sin(k / 4.0))
    drift = np.cumsum(np.random.default_rng(1).normal(0, 0.03, (opts.frames, 2)), axis=0)
    recorded = dict(pose, x=pose["x"] + drift[:, 0], y=pose["y"] + drift[:, 1])
    nav = garble(render_survey(tmp_path, opts, pose, recorded))
    result = recover_heading(nav, opts.camera(), window=10, options=FAST)
    assert result.counts() == {"recovered": 40}
    error = angle_error_deg(result.heading, pose["heading"])
    assert error.max() < 2.0, error.max()
    # The track reverses every 10 frames; the heading does not.
    assert angle_error_deg(result.heading[9], result.heading[10]) < 5.0


@pytest.fixture
def line_survey(tmp_path):
    s = make_survey(tmp_path / "s", SynthOptions(frames=24, **CAMERA, crab_deg=8.0, spacing=1.0, line_spacing=1.6,
                                                 frames_per_line=12, nav_drift=0.2, truth=False, seed=2))
    return s, read_navigation(s["navigation"]), read_camera(s["camera"]), read_navigation(s["navigation_true"])


def test_unregistered_frame_is_interpolated_and_listed(line_survey):
    s, nav, cam, true = line_survey
    cv2.imwrite(str(nav.paths[5]), np.full((128, 192), 128, np.uint8))  # a blank frame mid-line
    result = recover_heading(garble(nav), cam, window=10, options=FAST)
    assert result.frames("interpolated").tolist() == [5]
    assert result.registration.reason[4].startswith("too few features")
    assert angle_error_deg(result.heading, true.heading).max() < 3.0

    strict = dataclasses.replace(FAST, max_gap=0)
    with pytest.raises(FrameError, match=r"frame_00005.png.*`keep_unrecovered`") as info:
        recover_heading(garble(nav), cam, window=10, options=strict, consecutive=result.registration)
    assert info.value.field == "heading" and info.value.line == nav.lines[5]
    kept = recover_heading(garble(nav), cam, window=10, options=dataclasses.replace(strict, keep_unrecovered=True),
                           consecutive=result.registration)
    assert kept.frames("unrecovered").tolist() == [5]
    assert kept.heading[5] == pytest.approx(garble(nav).heading[5])


def test_cli_writes_the_input_layout_in_degrees(tmp_path):
    s = make_survey(tmp_path / "s", SynthOptions(frames=16, **CAMERA, crab_deg=6.0, spacing=1.0, line_spacing=1.6,
                                                 frames_per_line=8, nav_drift=0.1, degrees=True, truth=False))
    nav = garble(read_navigation(s["navigation"], degrees=True))
    src = tmp_path / "s" / "broken.txt"
    write_navigation(src, nav)
    out = tmp_path / "s" / "fixed.txt"
    res = CliRunner().invoke(cli, ["heading", str(src), "--camera", str(s["camera"]), "--degrees", "-o", str(out),
                                   "-q"])
    assert res.exit_code == 0, res.output
    assert f"heading recovered for 16 of 16 frames -> {out}" in res.output
    fixed = read_navigation(out, degrees=True)
    assert fixed.images == nav.images
    for column in ("x", "y", "altitude", "pitch", "roll"):
        np.testing.assert_allclose(getattr(fixed, column), getattr(nav, column), atol=1e-6)
    true = read_navigation(s["navigation_true"], degrees=True)
    assert angle_error_deg(fixed.heading, true.heading).max() < 2.0
    text = out.read_text().splitlines()
    assert text[0] == src.read_text().splitlines()[0]
    # Degrees on disk: southbound lines read ~180, not ~3.14.
    assert max(float(line.split()[4]) for line in text[1:]) > 90


def test_cli_without_overlap_fails_on_one_line(tmp_path):
    s = make_survey(tmp_path / "s", SynthOptions(frames=4, **CAMERA, spacing=20.0, truth=False))
    res = CliRunner().invoke(cli, ["heading", str(s["navigation"]), "--camera", str(s["camera"]),
                                   "-o", str(tmp_path / "out.txt"), "-q"])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: ")
    assert "no two consecutive frames could be registered" in lines[0]
    assert not (tmp_path / "out.txt").exists()


def test_frame_sets_and_options():
    link = np.array([1, 1, 1, 1, 1, 1, 0, 1], bool)  # runs 0-6 and 7-8
    start, length = frame_sets(link, 4, 1)
    assert start.tolist() == [0, 1, 2, 3, 7] and length.tolist() == [4, 4, 4, 4, 2]
    start, length = frame_sets(link, 4, 4)
    assert start.tolist() == [0, 3, 7]
    nav = Navigation(["a.png"], np.zeros(1), np.zeros(1), np.ones(1), np.zeros(1), np.zeros(1), np.zeros(1),
                     np.array([2]))
    cam = SynthOptions(**CAMERA).camera()
    with pytest.raises(InputError, match="at least two"):
        recover_heading(nav, cam)
    with pytest.raises(OptionError, match="window"):
        recover_heading(nav, cam, window=1)
    with pytest.raises(OptionError, match="fit"):
        recover_heading(nav, cam, options=HeadingOptions(fit="compass"))


def test_featureless_frames_at_the_start_and_in_a_turn_are_carried_along_the_track(tmp_path, monkeypatch):
    """A 28-frame survey: a blank frame next to the first one, and one at a line end. Interpolation
    between recovered neighbours cannot fill them (one side only; across the turn); they take their
    nearest recovered neighbour's heading turned with the track, and are listed, instead of failing."""
    s = make_survey(tmp_path / "s", SynthOptions(frames=28, **CAMERA, crab_deg=6.0, spacing=1.0, line_spacing=1.6,
                                                 frames_per_line=14, nav_drift=0.1, truth=False, seed=4))
    nav, cam, true = read_navigation(s["navigation"]), read_camera(s["camera"]), read_navigation(s["navigation_true"])
    for k in (1, 13):   # frame 0 is then alone; frame 13 ends the first line
        cv2.imwrite(str(nav.paths[k]), np.full((128, 192), 128, np.uint8))
    result = recover_heading(garble(nav), cam, window=10, options=FAST)
    assert set(result.frames("interpolated").tolist()) >= {0, 1, 13}
    assert not len(result.frames("unrecovered"))
    error = angle_error_deg(result.heading, true.heading)
    assert error.max() < 5.0, error
    out = CliRunner().invoke(cli, ["heading", str(s["navigation"]), "--camera", str(s["camera"]), "-o",
                                   str(tmp_path / "h.txt")])
    assert out.exit_code == 0, out.output
    assert "interpolated from neighbours" in out.output and "frame_00013" in out.output
    # baseline: interpolation between recovered frames alone stops on frame 0
    monkeypatch.setattr("lsgis.align.heading.carry_along_track", lambda heading, *a: np.zeros(len(heading), bool))
    with pytest.raises(FrameError, match="frame_00000"):
        recover_heading(garble(nav), cam, window=10, options=FAST, consecutive=result.registration)


def test_threads_and_the_deprecated_workers_give_the_same_headings(tmp_path):
    """``--threads`` sets the registration threads; ``--workers`` (processes in ``lsgis cog``) still works
    here for one release, with a warning on stderr."""
    s = make_survey(tmp_path / "s", SynthOptions(frames=16, **CAMERA, crab_deg=6.0, spacing=1.0, line_spacing=1.6,
                                                 frames_per_line=8, nav_drift=0.1, truth=False))
    base = ["heading", str(s["navigation"]), "--camera", str(s["camera"]), "-q"]
    new = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "a.txt"), "--threads", "2"])
    old = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "b.txt"), "--workers", "2"])
    assert new.exit_code == 0 and old.exit_code == 0, (new.output, old.output)
    assert "deprecated" not in new.stderr
    assert "--workers is deprecated, use --threads" in old.stderr
    assert (tmp_path / "a.txt").read_text() == (tmp_path / "b.txt").read_text()
    bad = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "c.txt"), "--threads", "0"])
    assert bad.exit_code == 2 and "--threads" in bad.output and not (tmp_path / "c.txt").exists()
    for command in ("heading", "optimize"):
        shown = CliRunner().invoke(cli, [command, "--help"]).output
        assert "--threads" in shown and "--workers" not in shown
