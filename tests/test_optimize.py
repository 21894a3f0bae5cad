"""``lsgis optimize`` against ground truth: a crossing-line survey rendered from true
poses, whose recorded navigation drifts; the truth is never shown to the optimiser.

Misalignment and position error are measured with the TRUE poses
(:func:`lsgis.testing.synth.pair_misalignment`, :func:`lsgis.testing.synth.position_error`),
independently of the registration and of the solver's own residuals.
"""

import math

import numpy as np
import pyogrio
import pytest
from click.testing import CliRunner

from lsgis.align.optimize import optimize_navigation
from lsgis.cli.main import cli
from lsgis.errors import FixesError, OptimizeError
from lsgis.io.camera import read_camera
from lsgis.io.fixes import read_fiducials, read_fixes
from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import SynthOptions, make_survey, overlapping_pairs, pair_misalignment, position_error
from lsgis.workflows import optimize_from_files

from .test_cli import assert_clean_failure

# `make test-fast` skips these: the optimiser registers and solves whole synthetic surveys.
pytestmark = pytest.mark.slow

#: 288 x 192 frames at 5 m: 4.1 x 2.8 m footprints, 14 mm pixels; lines 3.2 m
#: apart, then east-west lines across them; drift reaching 1.5 m.
DRIFTING = dict(frames=150, width=288, height=192, altitude=5.0, spacing=1.6, line_spacing=3.2,
                pattern="grid", attitude_deg=1.5, crab_deg=4.0, nav_drift=1.5, heading_noise_deg=3.0,
                fix_every=25, fix_sigma=0.1, seed=3)

#: A quicker survey for the tests of options and failures: 40 frames on 5 lines.
SMALL = dict(frames=40, width=192, height=128, altitude=4.0, spacing=1.0, line_spacing=2.0, nav_drift=1.0,
             heading_noise_deg=2.0, seed=5)


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    return make_survey(tmp_path_factory.mktemp("drift"), SynthOptions(**DRIFTING))


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return make_survey(tmp_path_factory.mktemp("small"), SynthOptions(**SMALL))


@pytest.fixture(scope="module")
def optimised(drifting, tmp_path_factory):
    out = tmp_path_factory.mktemp("opt")
    result = optimize_from_files(drifting["navigation"], out / "nav_opt.txt", "EPSG:32625",
                                 camera_path=drifting["camera"], fixes_path=drifting["fixes"],
                                 report_path=out / "report.gpkg", nav_sigma=1.5)
    return result, out


def test_misalignment_falls_from_metres_to_pixels(drifting, optimised):
    result, out = optimised
    camera = read_camera(drifting["camera"])
    truth = read_navigation(drifting["navigation_true"])
    before = read_navigation(drifting["navigation"])
    after = read_navigation(out / "nav_opt.txt")
    pairs = overlapping_pairs(camera, truth, min_overlap=0.2)
    mis_before = pair_misalignment(camera, before, truth, pairs)
    mis_after = pair_misalignment(camera, after, truth, pairs)
    gsd = 5.0 / math.sqrt(camera.fx * camera.fy)
    far = mis_before >= 0.5
    print(f"\n  {len(pairs)} truly overlapping pairs; misalignment median before {np.nanmedian(mis_before):.3f} m, "
          f"after {np.nanmedian(mis_after):.4f} m = {np.nanmedian(mis_after) / gsd:.2f} px "
          f"(p90 {np.nanpercentile(mis_after, 90) / gsd:.2f} px); {result.accepted} links")
    assert far.sum() >= 20, "the survey must start misaligned for the test to mean anything"
    assert np.nanmedian(mis_after[far]) <= 2 * gsd
    assert np.nanpercentile(mis_after, 90) <= 4 * gsd


def test_absolute_error_near_fixes_and_never_worse(drifting, optimised):
    result, out = optimised
    camera = read_camera(drifting["camera"])
    truth = read_navigation(drifting["navigation_true"])
    err_before = position_error(camera, read_navigation(drifting["navigation"]), truth)
    err_after = position_error(camera, read_navigation(out / "nav_opt.txt"), truth)
    fixed = np.arange(0, DRIFTING["frames"], DRIFTING["fix_every"])
    print(f"\n  absolute error median before {np.median(err_before):.3f} m, after {np.median(err_after):.3f} m; "
          f"at fixes {np.max(err_after[fixed]):.3f} m max")
    assert np.max(err_after[fixed]) <= 3 * DRIFTING["fix_sigma"]
    assert np.median(err_after) <= 0.5 * np.median(err_before)
    # "no worse than the navigation anywhere" (a small allowance for frames the navigation got right by luck)
    assert np.all(err_after <= np.maximum(err_before, 0.3))


def test_output_keeps_the_input_layout(drifting, optimised):
    _, out = optimised
    nav = read_navigation(drifting["navigation"])
    opt = read_navigation(out / "nav_opt.txt")
    # Written in another folder: the image column is rewritten to find the same files.
    assert out != drifting["dir"]
    assert [p.resolve() for p in opt.paths] == [p.resolve() for p in nav.paths]
    assert all(p.is_file() for p in opt.paths)
    assert np.array_equal(opt.lines, nav.lines)
    assert out.joinpath("nav_opt.txt").read_text().splitlines()[0] == \
        drifting["navigation"].read_text().splitlines()[0]


def test_degrees_in_degrees_out(small, tmp_path):
    """The same survey in degrees gives the same solution, written in degrees."""
    rows = small["navigation"].read_text().splitlines()
    converted = [rows[0]] + [" ".join(t[:4] + [f"{math.degrees(float(a)):.9f}" for a in t[4:7]])
                             for t in (r.split() for r in rows[1:])]
    deg = small["dir"] / "nav_deg.txt"
    deg.write_text("\n".join(converted) + "\n")
    outputs = {}
    for name, nav, extra in (("rad", small["navigation"], []), ("deg", deg, ["--degrees"])):
        r = CliRunner().invoke(cli, ["optimize", str(nav), *extra, "--camera", str(small["camera"]),
                                     "--crs", "EPSG:32625", "-o", str(tmp_path / f"{name}.txt"), "--nav-sigma", "1",
                                     "--rounds", "1", "-q"])
        assert r.exit_code == 0, r.output
        assert "pairs:" in r.output and "pair residual RMS" in r.output
        outputs[name] = read_navigation(tmp_path / f"{name}.txt", degrees=bool(extra))
    headings = [float(line.split()[4]) for line in (tmp_path / "deg.txt").read_text().splitlines()[1:]]
    assert max(headings) > 2 * math.pi  # written in degrees
    assert np.abs(outputs["deg"].heading - outputs["rad"].heading).max() < 1e-6
    assert np.abs(outputs["deg"].x - outputs["rad"].x).max() < 1e-3


def test_report_layers(optimised):
    result, out = optimised
    layers = dict(pyogrio.list_layers(out / "report.gpkg"))
    assert layers == {"footprints": "Polygon", "links": "LineString", "fixes": "Point"}
    meta = pyogrio.read_info(out / "report.gpkg", layer="links")
    assert meta["features"] == result.accepted
    for field in ("index_a", "index_b", "inliers", "residual_before_m", "residual_after_m", "kind"):
        assert field in list(meta["fields"])
    _, _, _, columns = pyogrio.raw.read(out / "report.gpkg", layer="links")
    residual = dict(zip(meta["fields"], columns))
    assert np.median(residual["residual_after_m"]) < 0.2 * np.median(residual["residual_before_m"])
    fixes = pyogrio.read_info(out / "report.gpkg", layer="fixes")
    assert fixes["features"] == len(range(0, DRIFTING["frames"], DRIFTING["fix_every"]))


def test_unknown_fix_image_names_the_line(small, tmp_path):
    fixes = tmp_path / "fixes.txt"
    fixes.write_text("# image x y sigma_m\nimages/frame_00000.png 1 2 0.1\nimages/nope.png 1 2 0.1\n")
    nav = read_navigation(small["navigation"])
    with pytest.raises(FixesError, match=r"line 3, field 'image'.*nope.png.*not in the navigation"):
        read_fixes(fixes, nav.images)
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["optimize", str(small["navigation"]), "--camera", str(small["camera"]),
                                 "--crs", "EPSG:32625", "-o", str(out / "o.txt"), "--fixes", str(fixes), "-q"])
    assert_clean_failure(r, out, "fixes.txt", "line 3", "field 'image'")


@pytest.mark.parametrize("text, where", [
    ("images/frame_00000.png 1 2\n", "field 'sigma_m'"),
    ("images/frame_00000.png 1 two 0.1\n", "field 'y'"),
    ("images/frame_00000.png 1 2 0\n", "field 'sigma_m'"),
    ("images/frame_00000.png 1 2 nan\n", "field 'sigma_m'"),
    ("images/frame_00000.png 1 2 0.1\nimages/frame_00000.png 1 2 0.1\n", "line 2, field 'image'"),
    ("# nothing\n", "no fixes"),
])
def test_bad_fixes_files(small, tmp_path, text, where):
    fixes = tmp_path / "fixes.txt"
    fixes.write_text(text)
    with pytest.raises(FixesError, match=where):
        read_fixes(fixes, read_navigation(small["navigation"]).images)


def test_fiducials_file(small, tmp_path):
    images = read_navigation(small["navigation"]).images
    f = tmp_path / "fid.txt"
    f.write_text("landmark A 1 2 0.05\nseen A images/frame_00001.png 10 20\nseen A images/frame_00002.png 30 40\n")
    table = read_fiducials(f, images)
    assert table["row"].tolist() == [1, 2] and table["x"].tolist() == [1.0, 1.0]
    for text, where in [("seen B images/frame_00001.png 1 2\n", "'B' is not defined"),
                        ("landmark A 1 2 0.05\n", "seen in no frame"),
                        ("landmark A 1 2 0.05\nlandmark A 1 2 0.05\nseen A images/frame_00001.png 1 2\n",
                         "line 2, field 'name'"),
                        ("spotted A x\n", "line 1, field 'column 1'")]:
        f.write_text(text)
        with pytest.raises(FixesError, match=where):
            read_fiducials(f, images)


def test_fiducials_pull_the_survey_into_place(small, tmp_path):
    """Without fixes, three landmarks seen at their true pixels move the survey onto them."""
    from lsgis.core.geometry import apply_homography, frame_homography

    camera = read_camera(small["camera"])
    truth = read_navigation(small["navigation_true"])
    nav = read_navigation(small["navigation"])
    frames = [3, 20, 36]
    H = frame_homography(camera, truth.x, truth.y, truth.altitude, truth.heading, truth.pitch, truth.roll)
    uv = np.array([[camera.width / 2 + 17.0, camera.height / 2 - 9.0]])
    rows = []
    for k, i in enumerate(frames):
        x, y = apply_homography(np.linalg.inv(H[i:i + 1]), uv)[0, 0]
        rows += [f"landmark L{k} {x:.4f} {y:.4f} 0.05", f"seen L{k} {nav.images[i]} {uv[0, 0]} {uv[0, 1]}"]
    f = tmp_path / "fid.txt"
    f.write_text("\n".join(rows) + "\n")
    result = optimize_navigation(nav, camera, fiducials=read_fiducials(f, nav.images), nav_sigma=1.0,
                                 max_rounds=2)
    print(f"\n  fiducial error before {result.fiducials['error_before'].round(3)}, "
          f"after {result.fiducials['error_after'].round(3)} m")
    assert np.all(result.fiducials["error_after"] <= 0.15)
    assert np.median(result.fiducials["error_before"]) >= 0.3


def test_no_overlap_is_a_clear_error(tmp_path):
    survey = make_survey(tmp_path / "apart", SynthOptions(frames=6, width=96, height=64, altitude=2.0,
                                                          spacing=10.0, line_spacing=10.0))
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["optimize", str(survey["navigation"]), "--camera", str(survey["camera"]),
                                 "--crs", "EPSG:32625", "-o", str(out / "o.txt"), "-q"])
    assert_clean_failure(r, out, "navigation.txt", "no frame pair could be registered")


@pytest.mark.parametrize("kind", ["noise", "uniform"])
def test_textureless_frames_are_rejected_with_a_reason(tmp_path, kind):
    import cv2

    survey = make_survey(tmp_path / kind, SynthOptions(frames=8, width=192, height=128, altitude=4.0,
                                                       spacing=0.8, line_spacing=10.0, frames_per_line=8))
    rng = np.random.default_rng(0)
    for p in sorted((survey["dir"] / "images").glob("*.png")):
        img = rng.integers(0, 256, (128, 192), dtype=np.uint8) if kind == "noise" else \
            np.full((128, 192), 117, np.uint8)
        cv2.imwrite(str(p), img)
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["optimize", str(survey["navigation"]), "--camera", str(survey["camera"]),
                                 "--crs", "EPSG:32625", "-o", str(out / "o.txt"), "-q"])
    assert_clean_failure(r, out, "no frame pair could be registered")
    import re

    # every predicted pair was tried and each rejected for want of matching features
    tried = re.search(r"\((\d+) pair\(s\) tried: (\d+) too few (matches|features)\)", r.output)
    assert tried and int(tried.group(1)) == int(tried.group(2)) >= 7, r.output


def test_a_worse_solution_is_refused_unless_forced(small, tmp_path, monkeypatch):
    """Fault injection: a solver returning a higher cost than the navigation's."""
    import lsgis.align.optimize as opt

    real = opt.align_poses

    def worse(*args, **kwargs):
        a = real(*args, **kwargs)
        a.cost_after = a.cost_before * 1.5
        return a

    monkeypatch.setattr(opt, "align_poses", worse)
    out = tmp_path / "out"
    args = ["optimize", str(small["navigation"]), "--camera", str(small["camera"]), "--crs", "EPSG:32625",
            "-o", str(out / "o.txt"), "--rounds", "1", "--nav-sigma", "1", "-q"]
    r = CliRunner().invoke(cli, args)
    assert_clean_failure(r, out, "fit worse than the navigation", "--force")
    r = CliRunner().invoke(cli, args + ["--force"])
    assert r.exit_code == 0, r.output
    assert (out / "o.txt").is_file()


def test_bad_sigma_and_missing_crs(small, tmp_path):
    out = tmp_path / "out"
    base = ["optimize", str(small["navigation"]), "--camera", str(small["camera"]), "-o", str(out / "o.txt"),
            "-q"]
    assert_clean_failure(CliRunner().invoke(cli, base), out, "--crs: missing")
    assert_clean_failure(CliRunner().invoke(cli, base + ["--crs", "EPSG:32625", "--nav-sigma", "0"]), out,
                         "--nav-sigma")
    assert_clean_failure(CliRunner().invoke(cli, base + ["--crs", "EPSG:32625", "--slope-sigma", "-1"]), out,
                         "--slope-sigma")


def test_library_raises_optimize_error_type():
    assert issubclass(OptimizeError, RuntimeError)


def test_json_output_is_the_result_numbers(small, tmp_path):
    """``--json``: one object a program reads (the QGIS plugin does), with the outputs and the summary's numbers."""
    import json

    out = tmp_path / "o.txt"
    r = CliRunner().invoke(cli, ["optimize", str(small["navigation"]), "--camera", str(small["camera"]),
                                 "--crs", "EPSG:32625", "-o", str(out), "--report", str(tmp_path / "r.gpkg"),
                                 "--json", "-q"])
    assert r.exit_code == 0, r.output
    found = json.loads(r.stdout)
    assert found["navigation"] == str(out) and out.exists()
    assert found["report_layers"][:2] == ["links", "footprints"]
    assert 0 < found["accepted"] <= found["tried"]
    assert found["rms_after"] < found["rms_before"]
    assert isinstance(found["warnings"], list) and found["summary"][0].startswith("pairs: ")
    # the seafloor planes (default): this idealised survey is flat, so none is named as relief
    assert found["sloped_frames"] == 0 and 0 <= found["seafloor_slope_max_deg"] < 2.0
    assert any(line.startswith("seafloor: ") and "level throughout" in line for line in found["summary"])
