"""Seam-free blending (``multiband``) and the lamp correction, on realistic lamp-lit surveys.

Every measure is against the survey's true albedo (``albedo.tif``, written by
the renderer), with :mod:`lsgis.testing.quality`; the earlier default (``nadir``
without correction) is measured on the same survey beside the new one, so
each test can fail both ways.
"""

import dataclasses

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.core.coverage import survey_grid
from lsgis.core.survey import prepare_survey
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.mosaic.blend import BLEND_METHODS, MULTIBAND, BandSplit, upsample
from lsgis.mosaic.engine import Job, job_fingerprint
from lsgis.mosaic.illumination import plan_correction
from lsgis.testing.quality import albedo_on_grid, albedo_rms, mosaic_labels, read_mosaic, seam_excess
from lsgis.testing.quality import composite as quality_composite
from lsgis.testing.synth import make_survey, realistic_options

# `make test-fast` skips these: whole mosaics of realistic lamp-lit surveys.
pytestmark = pytest.mark.slow

CRS = "EPSG:32625"


def _survey(root, **overrides):
    opts = realistic_options(**{"frames": 60, "width": 192, "height": 128, "seed": 11, **overrides})
    paths = make_survey(root, opts)
    survey = prepare_survey(read_navigation(paths["navigation"]), read_camera(paths["camera"]))
    return {"dir": root, "paths": paths, "survey": survey}


@pytest.fixture(scope="module")
def flat(tmp_path_factory):
    return _survey(tmp_path_factory.mktemp("flat"))


@pytest.fixture(scope="module")
def relief(tmp_path_factory):
    return _survey(tmp_path_factory.mktemp("relief"), relief=0.3)


def composite(survey, grid, blend, illumination, workers=2):
    """The mosaic as float64 (bands, rows, cols) and its valid mask, through the Compositor."""
    return quality_composite(survey, grid, blend, illumination, workers)[:2]


def measures(s, settings):
    """{name: (seam excess DN, RMS vs albedo %)} for (name, blend, correction) settings."""
    survey = s["survey"]
    grid = survey_grid(survey)
    albedo = albedo_on_grid(s["paths"]["albedo"], grid.transform, grid.width, grid.height)
    labels = mosaic_labels(survey, grid)
    plans = {}
    out = {}
    for name, blend, correction in settings:
        if correction not in plans:
            plans[correction] = plan_correction(survey, correction, workers=2)
        m, valid = composite(survey, grid, blend, plans[correction])
        out[name] = (seam_excess(m, valid, albedo, labels), albedo_rms(m, valid, albedo))
    return out


def report(capsys, title, result):
    with capsys.disabled():
        for name, (seam, rms) in result.items():
            print(f"\n  {title} {name:22s}: seam excess {seam:6.2f} DN, RMS vs albedo {rms:5.1f} %", end="")


@pytest.mark.slow
def test_default_is_seam_free_and_close_to_the_albedo_on_flat_lamp_lit_imagery(flat, capsys):
    result = measures(flat, [("old default (nadir, raw)", "nadir", "none"), ("nadir + lamp", "nadir", "lamp"),
                             ("default (multiband+lamp)", "multiband", "lamp")])
    report(capsys, "flat", result)
    old, lamp, new = (result[k] for k in ("old default (nadir, raw)", "nadir + lamp", "default (multiband+lamp)"))
    assert old[0] > 2.0 and old[1] > 12.0  # the baseline shows the problem
    assert new[0] <= 0.5
    # Measured 3.4 % (the median frame's flat field without a veil: 4.4 %).
    assert new[1] <= 4.0
    assert lamp[1] < 0.7 * old[1]  # the lamp correction alone fixes most of the brightness error
    assert new[0] < lamp[0]  # and the blend the remaining seams


@pytest.mark.slow
def test_default_is_seam_free_at_30_cm_relief(relief, capsys):
    result = measures(relief, [("old default (nadir, raw)", "nadir", "none"),
                               ("default (multiband+lamp)", "multiband", "lamp")])
    report(capsys, "0.3 m relief", result)
    old, new = result["old default (nadir, raw)"], result["default (multiband+lamp)"]
    assert old[0] > 2.0
    assert new[0] <= 1.0
    assert new[1] < old[1]


def test_tile_borders_are_invisible(flat):
    """Tiles share nothing: another tiling gives the same pixels (but for OpenCV's 1/32-pixel rounding of
    warp coordinates, which depends on a window's offset), so tile borders are not seams."""
    survey = flat["survey"]
    grid = survey_grid(survey)
    illum = plan_correction(survey, "lamp", workers=2)
    a, va = composite(survey, grid, "multiband", illum)
    small = dataclasses.replace(grid, tile_size=48)
    assert small.tiles_shape[0] > 2 and small.tiles_shape[1] > 2
    b, vb = composite(survey, small, "multiband", illum)
    assert np.array_equal(va, vb) and va.any()
    differ = a != b
    assert differ.mean() < 1e-3 and np.abs(a - b).max() <= 2, (differ.mean(), np.abs(a - b).max())
    # and measured as a seam: steps across the small tiles' borders are as small as across
    # lines that are no border at all (the same lattice shifted by half a tile): the measure's floor
    albedo = albedo_on_grid(flat["paths"]["albedo"], grid.transform, grid.width, grid.height)
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    borders = seam_excess(b, vb, albedo, (rr // 48) * 1000 + cc // 48)
    inside = seam_excess(b, vb, albedo, ((rr + 24) // 48) * 1000 + (cc + 24) // 48)
    assert abs(borders) < 0.35 and abs(borders - inside) < 0.2


def test_worker_counts_give_identical_multiband_pixels(flat):
    survey = flat["survey"]
    grid = survey_grid(survey)
    illum = plan_correction(survey, "lamp", workers=2)
    a, _ = composite(survey, grid, "multiband", illum, workers=1)
    b, _ = composite(survey, grid, "multiband", illum, workers=3)
    assert np.array_equal(a, b)


def test_multiband_labels_are_the_nadir_labels(flat):
    survey = flat["survey"]
    grid = survey_grid(survey)
    assert np.array_equal(mosaic_labels(survey, grid, "multiband"), mosaic_labels(survey, grid, "nadir"))


def test_one_frame_alone_is_reproduced_exactly(flat):
    """The bands of one frame sum back to the frame: where a single frame is seen, multiband = nadir."""
    survey = flat["survey"].drop(list(range(1, len(flat["survey"]))), [])
    grid = survey_grid(survey)
    a, va = composite(survey, grid, "multiband", None)
    b, vb = composite(survey, grid, "nadir", None)
    assert np.array_equal(va, vb)
    assert np.abs(a - b)[:, va].max() <= 1.0  # float bands rounded once


def test_coarse_band_grids_give_the_full_resolution_bands_pixels(flat, monkeypatch):
    """Bands blended on coarse grids (the default split's) and summed back up are the bands blended at full resolution,
    but for the interpolation of smooth bands (and a few pixels beyond frame edges)."""
    survey = flat["survey"]
    grid = survey_grid(survey)
    illum = plan_correction(survey, "lamp", workers=2)
    assert MULTIBAND.grids != (1, 1, 1)
    a, va = composite(survey, grid, "multiband", illum)
    monkeypatch.setattr(BLEND_METHODS["multiband"], "split", BandSplit(grids=(1, 1, 1)))
    b, vb = composite(survey, grid, "multiband", illum)
    assert np.array_equal(va, vb)
    d = np.abs(a - b)[:, va]
    assert d.mean() < 0.4 and np.percentile(d, 99) <= 3, (d.mean(), np.percentile(d, 99))
    albedo = albedo_on_grid(flat["paths"]["albedo"], grid.transform, grid.width, grid.height)
    labels = mosaic_labels(survey, grid)
    assert seam_excess(a, va, albedo, labels) <= 0.5 and seam_excess(b, vb, albedo, labels) <= 0.6


def test_upsample_is_bilinear_on_the_grids_and_window_independent():
    """A linear ramp on the coarse grid comes back as the ramp at the fine pixels' centres, from any window."""
    rng = np.random.default_rng(3)
    for q in (2, 4):
        row0, col0 = -3, 5
        rr, cc = np.mgrid[row0:row0 + 40, col0:col0 + 50].astype(np.float64)
        coarse = (0.7 * rr - 1.3 * cc + 4.0).astype(np.float32)  # value at coarse pixel centres
        for _ in range(5):
            rows, cols = int(rng.integers(1, 30 * q)), int(rng.integers(1, 40 * q))  # inside the coarse array
            row = int(rng.integers(q * (row0 + 1), q * (row0 + 39) - rows))
            col = int(rng.integers(q * (col0 + 1), q * (col0 + 49) - cols))
            fine = upsample(coarse, row0, col0, q, row, col, rows, cols)
            fr, fc = np.mgrid[row:row + rows, col:col + cols].astype(np.float64)
            want = 0.7 * ((fr + 0.5) / q - 0.5) - 1.3 * ((fc + 0.5) / q - 0.5) + 4.0
            assert fine.shape == (rows, cols) and np.abs(fine - want).max() < 1e-3, q
    with pytest.raises(ValueError):
        BandSplit(grids=(2, 3, 4))


def test_fingerprint_tells_blend_and_correction_apart(flat):
    survey = flat["survey"]
    grid = survey_grid(survey)
    from lsgis.io.crs import resolve_crs

    crs = resolve_crs(CRS)
    lamp = plan_correction(survey, "lamp", workers=2)
    prints = {job_fingerprint(Job(survey, grid, crs, blend, False, "f", illumination=illum), b"nav")
              for blend in ("multiband", "nadir") for illum in (lamp, None)}
    assert len(prints) == 4
    assert "multiband" in BLEND_METHODS and BLEND_METHODS["multiband"].split is MULTIBAND


@pytest.mark.slow
def test_cli_default_is_multiband_with_lamp_correction(flat, tmp_path):
    p = flat["paths"]
    base = ["cog", str(p["navigation"]), "--camera", str(p["camera"]), "--crs", CRS, "-q"]
    runs = {"default": [], "old": ["--blend", "nadir", "--no-correction"],
            "explicit": ["--blend", "multiband"]}
    data = {}
    for name, extra in runs.items():
        out = tmp_path / f"{name}.tif"
        res = CliRunner().invoke(cli, base + ["-o", str(out)] + extra)
        assert res.exit_code == 0, res.output
        data[name] = read_mosaic(out)
    assert np.array_equal(data["default"][0], data["explicit"][0])
    survey = flat["survey"]
    grid = survey_grid(survey)
    with rasterio.open(tmp_path / "old.tif") as src:
        assert (src.width, src.height) == (grid.width, grid.height)
    albedo = albedo_on_grid(p["albedo"], grid.transform, grid.width, grid.height)
    labels = mosaic_labels(survey, grid)
    (new, valid_new, _), (old, valid_old, _) = data["default"], data["old"]
    assert seam_excess(new, valid_new, albedo, labels) <= 0.5 < seam_excess(old, valid_old, albedo, labels)
    assert albedo_rms(new, valid_new, albedo) <= 8.0 < albedo_rms(old, valid_old, albedo)


def test_lamp_correction_leaves_uniformly_lit_frames_alone(tmp_path, capsys):
    """Few, evenly lit frames: the median frame is texture, not a fall-off; fitted to the overlaps, the
    texture moves with the map and the light stays put, so nothing is divided out."""
    s = _survey(tmp_path, frames=24, seed=0, texture_size=1024, lamps=(), attenuation=(0.0, 0.0, 0.0),
                backscatter=0.0, vignetting=0.0,
                auto_exposure=False, noise=0.0, jpeg_quality=None)
    result = measures(s, [("raw", "nadir", "none"), ("lamp", "nadir", "lamp")])
    report(capsys, "uniform", result)
    # Measured: 1.1 % raw, 1.3 % with the lamp correction (7.8 % with the median frame's flat field).
    assert result["lamp"][1] <= result["raw"][1] + 0.5, result


def test_kth_neighbour_distance_by_hand():
    """:meth:`BandSplit.taus`' spacing: the distance to the k-th nearest frame (the frame itself the 0th)."""
    from lsgis.mosaic.blend import _kth_distance

    xy = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [6.0, 0.0], [10.0, 0.0]])
    assert np.allclose(_kth_distance(xy, xy, 1), [1, 1, 2, 3, 4])
    assert np.allclose(_kth_distance(xy, xy, 2), [3, 2, 3, 4, 7])
    # across a chunk boundary, and against points that are not the queries
    grid = np.stack(np.meshgrid(np.arange(12.0), np.arange(12.0)), -1).reshape(-1, 2) * [3.0, 4.0]
    assert np.allclose(_kth_distance(grid, grid, 1, chunk=5), 3.0)  # the along-x neighbour
    assert np.allclose(_kth_distance(np.array([[1.5, 0.0]]), grid, 0), 1.5)
