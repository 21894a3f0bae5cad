"""``lsgis optimize`` on realistic renders (lamps, water, vignetting, auto-exposure, noise,
JPEG, basalt with sand patches; :func:`lsgis.testing.synth.realistic_options`) with a drifting
navigation: no frame falls out, relief is named, the report says how each frame was linked.

Misalignment and position error are measured against the true poses
(:func:`lsgis.testing.synth.pair_misalignment` over every truly overlapping pair,
:func:`lsgis.testing.synth.position_error`), never against the solver's own residuals.
"""

import dataclasses

import numpy as np
import pyogrio.raw
import pytest

from lsgis.align.alignment import align_poses
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import make_survey, overlapping_pairs, pair_misalignment, position_error, realistic_options
from lsgis.workflows import optimize_from_files

pytestmark = pytest.mark.slow

#: 90 frames of 288 x 192 at 5 m on a crossing grid; seed 6 puts three frames wholly on sand
#: (11, 12, 32). Drift: a random walk of 0.09 m a frame (as a DVL-aided navigation's), heading
#: noise 3 degrees, a fix every 25th frame.
SURVEY = dict(frames=90, width=288, height=192, nav_drift=0.09 * 90 ** 0.5, heading_noise_deg=3.0, fix_every=25,
              fix_sigma=0.1, seed=6)


def run(survey, out, **options):
    return optimize_from_files(survey["navigation"], out / "nav_opt.txt", "EPSG:32625", camera_path=survey["camera"],
                               fixes_path=survey["fixes"], report_path=out / "report.gpkg", nav_sigma=1.5,
                               **options)


@pytest.fixture(scope="module")
def flat(tmp_path_factory):
    survey = make_survey(tmp_path_factory.mktemp("flat"), realistic_options(**SURVEY))
    out = tmp_path_factory.mktemp("flat_opt")
    return survey, run(survey, out), out


@pytest.fixture(scope="module")
def relief(tmp_path_factory):
    # smaller: ray casting onto relief is the slow part of rendering
    survey = make_survey(tmp_path_factory.mktemp("relief"),
                         realistic_options(**dict(SURVEY, frames=60, width=240, height=160), relief=1.0))
    out = tmp_path_factory.mktemp("relief_opt")
    return survey, run(survey, out), out


def read_layer(path, layer) -> dict:
    meta, _, _, columns = pyogrio.raw.read(path, layer=layer, read_geometry=False)
    return dict(zip(meta["fields"], columns))


def solved_nav(result, alignment):
    """The survey's navigation with the poses of ``alignment`` (a re-solve of ``result``'s registrations)."""
    nav = result.survey.nav.subset(np.arange(len(result.survey)))
    for name in ("x", "y", "altitude", "heading", "pitch", "roll"):
        setattr(nav, name, getattr(alignment, name))
    return nav


def errors(survey, nav):
    camera = read_camera(survey["camera"])
    truth = read_navigation(survey["navigation_true"])
    pairs = overlapping_pairs(camera, truth)
    return pair_misalignment(camera, nav, truth, pairs), position_error(camera, nav, truth), pairs


def test_no_frame_falls_out_on_a_flat_realistic_survey(flat):
    survey, result, out = flat
    mis, err, pairs = errors(survey, read_navigation(out / "nav_opt.txt"))
    # Baseline, the former pipeline on the same registrations: SIFT links only (no detector
    # fallback), no relative-motion constraints, independent navigation priors.
    sift = np.asarray(result.links["method"]) == "sift"
    alone = align_poses(result.survey.camera, dataclasses.replace(result.priors, position_sigma=None),
                        result.matches.select(sift), result.fix_constraints)
    nav_alone = solved_nav(result, alone)
    mis_alone, _, _ = errors(survey, nav_alone)
    print(f"\n  {len(pairs)} overlapping pairs; misalignment median {1e3 * np.median(mis):.1f} mm, "
          f"p95 {1e3 * np.percentile(mis, 95):.1f} mm, max {1e3 * mis.max():.0f} mm (without relative motion: "
          f"p95 {1e3 * np.percentile(mis_alone, 95):.0f} mm, max {1e3 * mis_alone.max():.0f} mm); "
          f"position error median {1e3 * np.median(err):.0f} mm, max {1e3 * err.max():.0f} mm; "
          f"links {result.numbers()['links_by_method']}, navigation only {result.numbers()['nav_only']}")
    assert np.percentile(mis, 95) <= 0.010
    assert mis.max() <= 0.10, "a frame fell out"
    assert err.max() <= 0.30
    assert (~sift).any(), "the survey must have pairs only the fallback registers"
    assert mis_alone.max() > 5 * mis.max(), "baseline: frames SIFT cannot link keep their drift"


def test_report_says_how_each_frame_was_linked(flat):
    survey, result, out = flat
    fp = read_layer(out / "report.gpkg", "footprints")
    links = read_layer(out / "report.gpkg", "links")
    assert {"links", "link_methods", "nav_only"} <= set(fp)
    assert set(links["method"]) <= {"sift", "akaze", "orb", "ecc"}
    degree = np.bincount(np.concatenate([links["index_a"], links["index_b"]]), minlength=len(fp))
    np.testing.assert_array_equal(fp["links"], degree[fp["index"]])
    assert (fp["nav_only"].astype(bool) == (fp["links"] == 0)).all()
    counts = [sum(int(p.split(":")[1]) for p in m.split(",") if p) for m in fp["link_methods"]]
    np.testing.assert_array_equal(counts, fp["links"])
    numbers = result.numbers()
    assert sum(numbers["links_by_method"].values()) == result.accepted
    assert numbers["nav_only"] == int(fp["nav_only"].astype(bool).sum())


def test_flat_survey_gives_no_planar_warning(flat):
    survey, result, out = flat
    numbers = result.numbers()
    assert numbers["nonplanar_frames"] == 0
    assert not any("seafloor" in w for w in numbers["warnings"])
    assert numbers["fix_ratio_max"] is not None
    assert numbers["sloped_frames"] == 0, f"flat ground solved as sloping: {numbers['seafloor_slope_max_deg']} deg"


def test_relief_is_named_in_the_summary(relief, flat):
    survey, result, out = relief
    numbers = result.numbers()
    mis, err, _ = errors(survey, read_navigation(out / "nav_opt.txt"))
    print(f"\n  relief 1 m: position error median {1e3 * np.median(err):.0f} mm; "
          f"{numbers['sloped_frames']} frames sloping (max {numbers['seafloor_slope_max_deg']:.1f} deg), "
          f"{numbers['nonplanar_frames']} frames flagged; warnings {numbers['warnings']}")
    # The relief is in the solved seafloor planes, named as runs of frames.
    assert numbers["sloped_frames"] > 0
    assert any(line.startswith("seafloor: ") and "steeper than" in line for line in result.summary())
    fp = read_layer(out / "report.gpkg", "footprints")
    assert (fp["seafloor_slope_deg"] > 2.0).sum() == numbers["sloped_frames"]


def test_level_seafloor_model_names_relief_as_a_warning(relief):
    """The former model (``slope_sigma=None``): relief shows as altitude and attitude moved."""
    survey, result, out = relief
    # The same registrations solved again with a level seafloor (registration is the slow part).
    alignment = align_poses(result.survey.camera, result.priors, result.matches, result.fix_constraints,
                            motion=result.motion)
    nav = solved_nav(result, alignment)
    level = dataclasses.replace(result, alignment=alignment, optimised=result.survey.moved(nav))
    numbers = level.numbers()
    _, err, _ = errors(survey, nav)
    _, err_planes, _ = errors(survey, result.optimised.nav)
    print(f"\n  relief 1 m, level seafloor: position error median {1e3 * np.median(err):.0f} mm "
          f"(planes: {1e3 * np.median(err_planes):.0f} mm)")
    assert numbers["sloped_frames"] is None and numbers["seafloor_slope_max_deg"] is None
    assert any(line.startswith("warning: the flat-seafloor model") for line in level.summary())


@pytest.fixture(scope="module")
def relief_03(tmp_path_factory):
    survey = make_survey(tmp_path_factory.mktemp("relief03"), realistic_options(**SURVEY, relief=0.3))
    out = tmp_path_factory.mktemp("relief03_opt")
    return survey, run(survey, out), out


def test_absolute_error_within_110_mm_at_0_3_m_relief(relief_03):
    """The issue's target on the flat survey's poses over 0.3 m of relief: absolute error median <= 110 mm.

    The level seafloor, solved again on the same registrations, absorbs the relief as attitude and
    shifts the whole survey (135 mm on the benchmark's 384 x 256 frames of the same poses).
    """
    survey, result, out = relief_03
    mis, err, _ = errors(survey, read_navigation(out / "nav_opt.txt"))
    alignment = align_poses(result.survey.camera, result.priors, result.matches, result.fix_constraints,
                            motion=result.motion)
    nav = solved_nav(result, alignment)
    _, err_level, _ = errors(survey, nav)
    print(f"\n  relief 0.3 m: position error median {1e3 * np.median(err):.0f} mm (level seafloor "
          f"{1e3 * np.median(err_level):.0f} mm), misalignment p95 {1e3 * np.percentile(mis, 95):.1f} mm")
    assert np.median(err) <= 0.110
    assert np.median(err) < np.median(err_level)
