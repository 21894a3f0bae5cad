"""The alignment algorithms (optimize, heading) in a real QGIS: processing.run, both backends.

One small drifting survey (40 frames rendered from the truth, ``navigation.txt``
drifting by about 1 m, ``navigation_true.txt`` the truth), one registration
round: each optimize run takes about 15 s on two cores.
"""

from pathlib import Path

import numpy as np
import processing
import pytest
from qgis.core import QgsApplication, QgsProcessingException, QgsProcessingFeedback, QgsProject

from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import SynthOptions, make_survey
from qgis_plugin import compat
from qgis_plugin.backend import Backend
from qgis_plugin.styles import survey_of

from .test_processing import CancelAtFirstProgress
from .test_toolkit import assert_one_line, survey_params

DRIFTING = dict(frames=40, width=192, height=128, altitude=4.0, spacing=1.0, line_spacing=2.0, nav_drift=1.0,
                heading_noise_deg=2.0, seed=5)
#: Frames given an absolute fix (from the truth) in the optimize test.
FIXED = (0, 13, 26, 39)
#: Quick settings: one round, the navigation trusted to 1 m.
QUICK = {"ROUNDS": 1, "NAV_SIGMA": 1.0}


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    """The drifting survey, and a fixes file of four frames at their true positions; tests must not modify it."""
    survey = make_survey(tmp_path_factory.mktemp("drifting"), SynthOptions(**DRIFTING))
    truth = read_navigation(survey["navigation_true"])
    survey["fixes"] = survey["dir"] / "fixes.txt"
    survey["fixes"].write_text("".join(f"{truth.images[k]} {truth.x[k]:.4f} {truth.y[k]:.4f} 0.1\n" for k in FIXED))
    return survey


class LogFeedback(QgsProcessingFeedback):
    def __init__(self):
        super().__init__()
        self.log = []

    def pushInfo(self, info):  # noqa: N802
        self.log.append(info)


def position_errors(nav, truth):
    """RMS distance to the truth, m: as is, and with the mean offset removed (what matching alone can fix)."""
    dx, dy = nav.x - truth.x, nav.y - truth.y
    rms = float(np.sqrt(np.mean(dx ** 2 + dy ** 2)))
    relative = float(np.sqrt(np.mean((dx - dx.mean()) ** 2 + (dy - dy.mean()) ** 2)))
    return rms, relative


def heading_errors_deg(nav, truth):
    return np.degrees(np.abs((nav.heading - truth.heading + np.pi) % (2 * np.pi) - np.pi))


def test_alignment_algorithms_registered(plugin):
    registry = QgsApplication.processingRegistry()
    optimize, heading = registry.algorithmById("lsgis:optimize"), registry.algorithmById("lsgis:heading")
    assert optimize.displayName() == "Optimise navigation (global alignment)"
    assert heading.displayName() == "Recover heading"
    for algorithm in (optimize, heading):
        assert algorithm.shortHelpString() and algorithm.provider().id() == "lsgis"
    params = {p.name(): p for p in optimize.parameterDefinitions()}
    assert {"NAV", "CAMERA", "HFOV", "VFOV", "CRS", "FIXES", "FIDUCIALS", "DETECTOR", "OUTPUT",
            "OUTPUT_REPORT"} <= set(params)
    advanced = compat.PARAMETER_ADVANCED
    for name in ("NAV_SIGMA", "HEADING_SIGMA", "ATTITUDE_SIGMA", "ALTITUDE_SIGMA", "MOTION_SIGMA", "ROUNDS", "WORKERS",
                 "FORCE"):
        assert params[name].flags() & advanced, name
    assert params["DETECTOR"].options() == ["sift", "orb", "akaze"]
    assert "COVERAGE_CELL" not in params
    outputs = {o.name() for o in optimize.outputDefinitions()}
    assert {"TRIED", "ACCEPTED", "RMS_BEFORE", "RMS_AFTER", "NAV_ONLY", "FIX_RATIO_MAX", "LINKS",
            "OPTIMISED_FOOTPRINTS", "FIX_POINTS"} <= outputs
    params = {p.name() for p in heading.parameterDefinitions()}
    assert {"NAV", "CAMERA", "HFOV", "VFOV", "WINDOW", "DETECTOR", "STEP", "FIT", "MAX_GAP", "KEEP_UNRECOVERED",
            "OUTPUT"} <= params
    assert "CRS" not in params  # the heading needs none
    assert {"FRAMES", "RECOVERED", "INTERPOLATED", "UNRECOVERED"} <= {o.name() for o in heading.outputDefinitions()}


# -- lsgis:optimize --------------------------------------------------------------


def test_optimize_brings_the_navigation_to_the_truth(mode, drifting, tmp_path):
    out, report = tmp_path / "nav_opt.txt", tmp_path / "report.gpkg"
    feedback = LogFeedback()
    result = processing.runAndLoadResults("lsgis:optimize", survey_params(
        drifting, FIXES=str(drifting["fixes"]), OUTPUT=str(out), OUTPUT_REPORT=str(report), **QUICK),
        feedback=feedback)
    assert result["OUTPUT"] == str(out) and result["OUTPUT_REPORT"] == str(report)
    assert 0 < result["ACCEPTED"] <= result["TRIED"]
    assert result["RMS_AFTER"] < 0.1 < result["RMS_BEFORE"]
    assert any(line.startswith(f"pairs: {result['TRIED']} tried, {result['ACCEPTED']} accepted")
               for line in feedback.log), feedback.log
    assert any(line.startswith("pair residual RMS: before ") for line in feedback.log), feedback.log
    assert f"navigation: {out}" in feedback.log

    truth, given, optimised = (read_navigation(p) for p in (drifting["navigation_true"], drifting["navigation"], out))
    # written in another folder: the image column is rewritten to find the same files
    assert [p.resolve() for p in optimised.paths] == [p.resolve() for p in given.paths]
    (rms_in, rel_in), (rms_out, rel_out) = position_errors(given, truth), position_errors(optimised, truth)
    assert rms_in > 1.0 and rel_in > 0.4  # the drift is there (measured 1.40 m, 0.61 m)
    assert rms_out < 0.3 and rms_out < 0.25 * rms_in  # the fixes tie it down (0.13 m)
    assert rel_out < 0.1 * rel_in  # the matches straighten it (0.02 m)

    layers = {layer.name(): layer for layer in QgsProject.instance().mapLayers().values()}
    assert set(layers) == {"report links", "report footprints", "report fixes"}
    assert all(layer.isValid() and layer.crs().authid() == "EPSG:32625" for layer in layers.values())
    assert layers["report links"].featureCount() == result["ACCEPTED"]
    assert layers["report footprints"].featureCount() == 40
    assert layers["report fixes"].featureCount() == len(FIXED)
    assert result["LINKS"] == f"{report}|layername=links" and result["FIX_POINTS"] == f"{report}|layername=fixes"
    assert result["FIDUCIAL_POINTS"] is None
    # The optimised footprints remember their navigation: Identify source frames works on them.
    footprints = layers["report footprints"]
    assert survey_of(footprints)["navigation"] == str(out)
    assert {"shift_m", "links", "link_methods", "nav_only"} <= set(footprints.fields().names())
    assert result["NAV_ONLY"] == sum(bool(f["nav_only"]) for f in footprints.getFeatures())
    assert footprints.labelsEnabled()  # styled as they loaded
    centre = next(footprints.getFeatures()).geometry().centroid().asWkt()
    found = Backend("library").find_frames(str(report), centre, base_dir=str(drifting["dir"]))
    assert found and all(Path(f["path"]).is_file() for f in found)


def test_optimize_unknown_fix_image_is_the_one_line_lsgis_message(mode, drifting, tmp_path):
    fixes = tmp_path / "fixes.txt"
    fixes.write_text("images/nope.png 564300 4127100 0.1\n")
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:optimize", survey_params(drifting, FIXES=str(fixes), OUTPUT=str(tmp_path / "o.txt"),
                                                       OUTPUT_REPORT=str(tmp_path / "r.gpkg"), **QUICK))
    message = str(err.value)
    assert message == f"{fixes}, line 1, field 'image': image 'images/nope.png' is not in the navigation file", \
        message
    assert_one_line(message)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixes.txt"]


# -- lsgis:heading ---------------------------------------------------------------


def test_heading_rewrites_only_the_heading(mode, drifting, tmp_path):
    out = tmp_path / "nav_heading.txt"
    feedback = LogFeedback()
    params = survey_params(drifting, WINDOW=20, OUTPUT=str(out))
    del params["CRS"]
    result = processing.run("lsgis:heading", params, feedback=feedback)
    assert result["OUTPUT"] == str(out) and result["FRAMES"] == 40
    assert result["RECOVERED"] + result["INTERPOLATED"] == 40 and result["UNRECOVERED"] == 0
    assert any(line.startswith("heading recovered for ") and line.endswith(str(out)) for line in feedback.log)
    given, written = read_navigation(drifting["navigation"]), read_navigation(out)
    truth = read_navigation(drifting["navigation_true"])
    assert [p.resolve() for p in written.paths] == [p.resolve() for p in given.paths]
    assert list(written.lines) == list(given.lines)
    for name in ("x", "y", "altitude", "pitch", "roll"):
        assert np.allclose(getattr(written, name), getattr(given, name), atol=1e-4), name
    assert not np.allclose(written.heading, given.heading)
    error = heading_errors_deg(written, truth)
    assert np.median(error) < 1.5 and error.max() < 8.0  # measured 0.66, 5.8 deg


# -- Cancel ----------------------------------------------------------------------


def cancel_params(name, drifting, out):
    if name == "optimize":
        return survey_params(drifting, OUTPUT=str(out / "o.txt"), OUTPUT_REPORT=str(out / "r.gpkg"), **QUICK)
    params = survey_params(drifting, OUTPUT=str(out / "h.txt"))
    del params["CRS"]
    return params


@pytest.mark.parametrize("name", ["optimize", "heading"])
def test_cancel_leaves_no_file(mode, name, drifting, tmp_path):
    feedback = QgsProcessingFeedback()
    feedback.cancel()
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        processing.run(f"lsgis:{name}", cancel_params(name, drifting, tmp_path), feedback=feedback)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["optimize", "heading"])
def test_cancel_midway_leaves_no_file(mode, name, drifting, tmp_path):
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        processing.run(f"lsgis:{name}", cancel_params(name, drifting, tmp_path), feedback=CancelAtFirstProgress())
    assert list(tmp_path.iterdir()) == []
