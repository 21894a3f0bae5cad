"""Subset selection (seed section 3.1): the greedy overlap rule, against brute force."""

import time

import numpy as np
import pytest
import shapely
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.core.geometry import camera_centres, frame_footprints, frame_homography
from lsgis.core.navigation import Navigation
from lsgis.core.select import restrict_survey, select_frames, subset_survey
from lsgis.core.survey import Survey, prepare_survey
from lsgis.errors import OptionError
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import SynthOptions, lawnmower, make_survey


def memory_survey(frames, camera=None, seed=0, **opts):
    """A Survey computed from a lawnmower navigation in memory: no images, no files."""
    opts = SynthOptions(frames=frames, **opts)
    camera = camera or opts.camera()
    pose = lawnmower(opts, np.random.default_rng(seed))
    args = [pose[k] for k in ("x", "y", "altitude", "heading", "pitch", "roll")]
    nav = Navigation([f"images/frame_{i:05d}.png" for i in range(frames)], *args, lines=np.arange(frames) + 2)
    H = frame_homography(camera, *args)
    return Survey(nav, camera, np.arange(frames), H, frame_footprints(camera, H),
                  np.column_stack(camera_centres(camera, *args)))


def brute_force(footprints, f):
    """The rule as written: intersect each frame with the union of *all* kept earlier frames."""
    polys = [shapely.Polygon(p) for p in footprints]
    kept = []
    for i, p in enumerate(polys):
        if kept:
            union = shapely.unary_union([polys[j] for j in kept])
            if p.intersection(union).area / p.area > f:
                continue
        kept.append(i)
    return np.array(kept)


SURVEY = dict(altitude=6.0, altitude_wobble=1.0, attitude_deg=4.0, crab_deg=15.0, spacing=1.5, line_spacing=3.0)


@pytest.mark.parametrize("f", [0.0, 0.05, 0.2, 0.5, 0.9])
def test_matches_brute_force(f):
    survey = memory_survey(160, **SURVEY)
    got = select_frames(survey, f)
    want = brute_force(survey.footprints, f)
    np.testing.assert_array_equal(got, want)
    # The rule must actually select at these settings, or the comparison proves little.
    if f < 0.9:
        assert 1 < len(got) < len(survey)


def test_kept_frames_obey_rule_and_dropped_break_it():
    survey = memory_survey(120, **SURVEY)
    f = 0.1
    kept = set(select_frames(survey, f).tolist())
    polys = shapely.polygons(survey.footprints)
    for i in range(len(survey)):
        before = [j for j in sorted(kept) if j < i]
        frac = (polys[i].intersection(shapely.union_all(polys[before])).area / polys[i].area) if before else 0.0
        assert (frac <= f) == (i in kept), (i, frac)


def test_hand_case_and_limits():
    sq = lambda x: [[x, 0], [x + 1, 0], [x + 1, 1], [x, 1]]  # noqa: E731
    fp = np.array([sq(0), sq(0.5), sq(0.97), sq(1.9), sq(3.0)], float)
    # sq(0.5) overlaps 0 by 50%: dropped; sq(0.97) by 3%: kept; sq(1.9) overlaps the kept sq(0.97)
    # by 7%: dropped (the dropped sq(0.5) does not count); sq(3.0) touches nothing.
    assert select_frames(fp, 0.05).tolist() == [0, 2, 4]
    assert select_frames(fp, 1.0).tolist() == [0, 1, 2, 3, 4]
    assert select_frames(fp, 0.0).tolist() == [0, 3, 4]  # sq(0.97) now dropped, so sq(1.9) is free
    assert select_frames(fp[:0], 0.05).tolist() == []


@pytest.mark.parametrize("bad", [-0.01, 1.5, float("nan"), True, "0.05"])
def test_bad_fraction(bad):
    with pytest.raises(OptionError, match="`max_overlap`"):
        select_frames(np.zeros((0, 4, 2)), bad)


def test_restrict_survey_keeps_rows_and_skipped():
    survey = memory_survey(10)
    survey.skipped = [(99, "bad")]
    sub = restrict_survey(survey, [1, 4, 7])
    assert sub.index.tolist() == [1, 4, 7]
    assert sub.nav.images == [survey.nav.images[i] for i in (1, 4, 7)]
    np.testing.assert_array_equal(sub.H, survey.H[[1, 4, 7]])
    assert sub.skipped == [(99, "bad")]  # chosen-out frames are not bad frames
    assert subset_survey(survey, None) is survey
    assert len(subset_survey(survey, 0.0)) < len(survey)


def test_timing_20k_footprints(capsys):
    # LUSTRE'96-like: 20,823 frames at ~10 m with 3 m along-track spacing.
    survey = memory_survey(20823, altitude=10.0, altitude_wobble=2.5, attitude_deg=3.0, crab_deg=10.0,
                           spacing=3.0, line_spacing=10.0)
    t = time.perf_counter()
    kept = select_frames(survey, 0.05)
    dt = time.perf_counter() - t
    with capsys.disabled():
        print(f"\nselect_frames: {len(kept)} of {len(survey)} frames kept at 5% in {dt:.2f} s")
    assert 0 < len(kept) < len(survey)


@pytest.fixture
def degree_survey(tmp_path):
    return make_survey(tmp_path / "survey", SynthOptions(frames=16, width=96, height=64, altitude=3.0,
                                                         spacing=0.6, line_spacing=1.0, attitude_deg=3,
                                                         degrees=True, truth=False))


def test_cli_select_writes_table_a1_subset(degree_survey, tmp_path):
    nav_path = degree_survey["navigation"]
    out = tmp_path / "elsewhere" / "subset.txt"
    result = CliRunner().invoke(cli, ["select", str(nav_path), "--camera", str(degree_survey["camera"]),
                                      "--degrees", "--max-overlap", "0.05", "-o", str(out)])
    assert result.exit_code == 0, result.output
    full = read_navigation(nav_path, degrees=True)
    want = select_frames(prepare_survey(full, read_camera(degree_survey["camera"])), 0.05)
    assert f"selected {len(want)} of 16 frames" in result.output
    assert 1 < len(want) < 16
    sub = read_navigation(out, degrees=True)
    # Another folder: paths rewritten relative to it, pointing at the same images.
    assert [p.resolve() for p in sub.paths] == [full.paths[i].resolve() for i in want]
    np.testing.assert_allclose(sub.heading, full.heading[want], atol=1e-9)
    # The unit is kept: the written angles are degrees (a 180-degree heading line exists).
    header, *rows = out.read_text().splitlines()
    assert header.split()[:3] == ["Image", "Path", "UTMX"]
    assert any(abs(float(r.split()[4]) - 180.0) < 1e-3 for r in rows)


def test_cli_select_bad_fraction_leaves_nothing(degree_survey, tmp_path):
    out_dir = tmp_path / "out"
    result = CliRunner().invoke(cli, ["select", str(degree_survey["navigation"]), "--camera",
                                      str(degree_survey["camera"]), "--degrees", "--max-overlap", "5",
                                      "-o", str(out_dir / "subset.txt")])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: --max-overlap")
    assert not out_dir.exists() or list(out_dir.iterdir()) == []


def test_mosaic_max_overlap_hook(degree_survey, tmp_path):
    import pyogrio

    from lsgis.workflows import mosaic_from_files

    result = mosaic_from_files(degree_survey["navigation"], tmp_path / "m.tif", "EPSG:32625",
                               camera_path=degree_survey["camera"], degrees=True, max_overlap=0.05, workers=1)
    full = read_navigation(degree_survey["navigation"], degrees=True)
    want = select_frames(prepare_survey(full, read_camera(degree_survey["camera"])), 0.05)
    assert result.frames_used == len(want) and result.skipped == []
    assert pyogrio.read_info(result.gpkg, layer="footprints")["features"] == len(want)
