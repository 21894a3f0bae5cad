"""End-to-end: synthetic surveys through the library and ``lsgis cog``, against ground truth."""


import cv2
import numpy as np
import pyogrio
import pytest
import rasterio
from click.testing import CliRunner
from rio_cogeo.cogeo import cog_validate

from lsgis.cli.main import cli
from lsgis.core.coverage import survey_grid
from lsgis.core.survey import prepare_survey
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.mosaic.blend import BLEND_METHODS
from lsgis.testing.synth import SynthOptions, georeferencing_error, load_seafloor, make_survey

pytestmark = pytest.mark.slow


def cog_cli(survey, out, *extra):
    args = ["cog", str(survey["navigation"]), "--camera", str(survey["camera"]), "--crs", "EPSG:32625",
            "-o", str(out), "-q", *extra]
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def test_hard_survey_georeferencing_within_0_1_px(hard_survey, tmp_path):
    out = tmp_path / "mosaic.tif"
    # the nadir rule's geometry, each pixel from one frame
    res = cog_cli(hard_survey, out, "--blend", "nadir", "--no-correction")
    assert res.exit_code == 0, res.output
    errors = georeferencing_error(out, load_seafloor(hard_survey["dir"]))
    assert len(errors) >= 30
    assert np.median(errors) <= 0.1  # the target; measured ~0.01
    assert np.percentile(errors, 90) <= 0.05
    # the default (multiband, lamp correction) keeps the target
    res = cog_cli(hard_survey, tmp_path / "default.tif")
    assert res.exit_code == 0, res.output
    errors = georeferencing_error(tmp_path / "default.tif", load_seafloor(hard_survey["dir"]))
    assert np.median(errors) <= 0.1 and np.percentile(errors, 90) <= 0.1


def test_georeferencing_error_detects_a_shift(hard_survey, tmp_path):
    """The measurement itself can fail: a mosaic shifted by half a pixel reads as ~0.5 px."""
    out = tmp_path / "mosaic.tif"
    assert cog_cli(hard_survey, out, "--compress", "NONE", "--blend", "nadir", "--no-correction").exit_code == 0
    with rasterio.open(out) as src:
        profile = src.profile
        data, mask = src.read(), src.read_masks(1)
        t = src.transform
    shifted = tmp_path / "shifted.tif"
    profile.update(driver="GTiff", transform=rasterio.Affine(t.a, 0, t.c + 0.5 * t.a, 0, t.e, t.f))
    with rasterio.open(shifted, "w", **profile) as dst:
        dst.write(data)
        dst.write_mask(mask)
    errors = georeferencing_error(shifted, load_seafloor(hard_survey["dir"]))
    assert 0.4 < np.median(errors) < 0.6


def test_cog_is_valid_and_gis_ready(hard_survey, tmp_path):
    out = tmp_path / "m.tif"
    assert cog_cli(hard_survey, out, "--pixel-size", "0.004").exit_code == 0
    valid, errors, warnings = cog_validate(str(out), strict=True)
    assert valid, (errors, warnings)
    with rasterio.open(out) as src:
        assert src.crs.to_epsg() == 32625
        assert src.block_shapes[0] == (512, 512)
        assert src.compression.value == "DEFLATE"
        assert src.mask_flag_enums[0] == [rasterio.enums.MaskFlags.per_dataset]
        assert src.overviews(1) and min(src.width, src.height) / src.overviews(1)[-1] < 512
        t = src.transform
        assert t.a == 0.004 and t.e == -0.004
        assert abs(t.c / 0.004 - round(t.c / 0.004)) < 1e-6 and abs(t.f / 0.004 - round(t.f / 0.004)) < 1e-6
        mask = src.read_masks(1)
        assert 0.3 < (mask > 0).mean() < 1.0  # footprints rotate: some of the bbox is unseen


def test_overviews_average_only_valid_pixels(tmp_path):
    """A bright survey over an empty background: overview pixels at the edge stay bright."""
    s = make_survey(tmp_path / "s", SynthOptions(frames=4, width=128, height=96, altitude=3.0, spacing=1.0,
                                                  line_spacing=1.0))
    for p in (s["dir"] / "images").iterdir():
        cv2.imwrite(str(p), np.full((96, 128), 200, np.uint8))
    out = tmp_path / "m.tif"
    assert cog_cli(s, out, "--pixel-size", "0.002").exit_code == 0
    with rasterio.open(out, overview_level=0) as ov:
        data, mask = ov.read(1), ov.read_masks(1)
    assert (mask > 0).any() and (mask == 0).any()
    assert data[mask > 0].min() >= 199


def _flat_survey(tmp_path, n=9):
    """Frames straight down, heading 0, fx = fy: the nadir rule can be brute-forced by hand."""
    return make_survey(tmp_path / "flat", SynthOptions(frames=n, width=80, height=60, fx=100.0, fy=100.0,
                                                       altitude=2.0, altitude_wobble=0.3, spacing=0.7,
                                                       line_spacing=0.9, frames_per_line=3, seed=3))


def _label_frames(survey):
    nav = read_navigation(survey["navigation"])
    for i, p in enumerate(nav.paths):
        cv2.imwrite(str(p), np.full((60, 80), 20 * (i + 1), np.uint8))
    return nav


def _brute_force_labels(nav, grid, rule):
    """Which frame each mosaic pixel should come from, from hand geometry (no lsgis code)."""
    cols = grid.x0 + (np.arange(grid.width) + 0.5) * grid.pixel_size
    rows = grid.y0 - (np.arange(grid.height) + 0.5) * grid.pixel_size
    X, Y = np.meshgrid(cols, rows)
    best = np.full(X.shape, np.inf)
    label = np.zeros(X.shape, int)
    for i in range(len(nav)):
        h = nav.altitude[i]
        half_w, half_h = 40 * h / 100.0, 30 * h / 100.0
        inside = (np.abs(X - nav.x[i]) < half_w) & (np.abs(Y - nav.y[i]) < half_h)
        score = np.hypot(X - nav.x[i], Y - nav.y[i]) / h
        if rule == "nadir":
            take = inside & (score < best)
        elif rule == "last":
            take = inside
        else:
            take = inside & ~np.isfinite(best)
        best[take] = score[take] if rule == "nadir" else 0
        label[take] = 20 * (i + 1)
    return label, np.isfinite(best)


@pytest.mark.parametrize("rule", ["nadir", "last", "first"])
def test_blend_rules_against_brute_force(tmp_path, rule):
    survey = _flat_survey(tmp_path)
    nav = _label_frames(survey)
    out = tmp_path / f"{rule}.tif"
    assert cog_cli(survey, out, "--blend", rule, "--no-correction", "--pixel-size", "0.01").exit_code == 0
    with rasterio.open(out) as src:
        data, mask = src.read(1), src.read_masks(1) > 0
        from lsgis.core.grid import MosaicGrid
        grid = MosaicGrid(src.transform.c, src.transform.f, src.transform.a, src.width, src.height)
    expect, seen = _brute_force_labels(nav, grid, rule)
    assert (mask == seen).mean() > 0.995
    both = mask & seen
    assert (data[both] == expect[both]).mean() > 0.99


def test_blend_mean_is_mean_of_covering_frames(tmp_path):
    survey = _flat_survey(tmp_path)
    nav = _label_frames(survey)
    out = tmp_path / "mean.tif"
    assert cog_cli(survey, out, "--blend", "mean", "--no-correction", "--pixel-size", "0.01").exit_code == 0
    with rasterio.open(out) as src:
        data, mask = src.read(1).astype(float), src.read_masks(1) > 0
        t = src.transform
    r, c = np.nonzero(mask)
    pick = np.random.default_rng(0).choice(len(r), 500)
    x = t.c + (c[pick] + 0.5) * t.a
    y = t.f + (r[pick] + 0.5) * t.e
    hits = [(np.abs(x - nav.x[i]) < 40 * nav.altitude[i] / 100) & (np.abs(y - nav.y[i]) < 30 * nav.altitude[i] / 100)
            for i in range(len(nav))]
    hits = np.array(hits)
    values = 20 * (np.arange(len(nav)) + 1)
    expected = (hits * values[:, None]).sum(0) / np.maximum(hits.sum(0), 1)
    ok = hits.any(0)
    assert np.mean(np.abs(data[r[pick], c[pick]][ok] - expected[ok]) <= 1) > 0.98


def test_blend_methods_are_data():
    assert set(BLEND_METHODS) == {"multiband", "nadir", "last", "first", "mean"}
    assert all(callable(f) for f in BLEND_METHODS.values())


@pytest.mark.parametrize("opts,bands,dtype", [
    (dict(colour=True), 3, "uint8"),
    (dict(bits=16, image_format="tif"), 1, "uint16"),
    (dict(image_format="jpg"), 1, "uint8"),
])
def test_colour_16bit_and_formats(tmp_path, opts, bands, dtype):
    s = make_survey(tmp_path / "s", SynthOptions(frames=6, width=96, height=64, altitude=3.0, spacing=0.8,
                                                  line_spacing=1.2, **opts))
    out = tmp_path / "m.tif"
    res = cog_cli(s, out)
    assert res.exit_code == 0, res.output
    with rasterio.open(out) as src:
        assert src.count == bands and src.dtypes[0] == dtype
        assert cog_validate(str(out))[0]
        if bands == 3:
            assert src.colorinterp[:3] == (rasterio.enums.ColorInterp.red, rasterio.enums.ColorInterp.green,
                                           rasterio.enums.ColorInterp.blue)
    if "jpg" not in opts.get("image_format", ""):
        errors = georeferencing_error(out, load_seafloor(s["dir"]), block=32)
        assert np.median(errors) <= 0.1


def test_distorted_lens_is_undistorted(tmp_path):
    s = make_survey(tmp_path / "s", SynthOptions(frames=12, width=160, height=120, altitude=3.0, spacing=0.8,
                                                  line_spacing=1.2, distortion=(-0.12, 0.03, 0.001, -0.001, 0.0)))
    out = tmp_path / "m.tif"
    # nadir on raw pixels: blending would soften the misplaced edges this test measures
    assert cog_cli(s, out, "--blend", "nadir", "--no-correction").exit_code == 0
    errors = georeferencing_error(out, load_seafloor(s["dir"]), block=32)
    assert np.median(errors) <= 0.1
    # ignoring the distortion misplaces the frame edges by pixels
    cam = s["camera"]
    text = cam.read_text()
    import json
    spec = json.loads(text)
    spec.pop("distortion")
    cam.write_text(json.dumps(spec))
    assert cog_cli(s, tmp_path / "nodist.tif", "--blend", "nadir", "--no-correction").exit_code == 0
    errors_nodist = georeferencing_error(tmp_path / "nodist.tif", load_seafloor(s["dir"]), block=32)
    assert np.percentile(errors_nodist, 90) > max(5 * np.percentile(errors, 90), 0.2)


def test_gpkg_layers(hard_survey, tmp_path):
    out = tmp_path / "m.tif"
    assert cog_cli(hard_survey, out, "--gpkg", str(tmp_path / "survey.gpkg")).exit_code == 0
    gpkg = tmp_path / "survey.gpkg"
    layers = dict(pyogrio.list_layers(gpkg))
    assert layers["footprints"] == "Polygon" and layers["track"] == "LineString"
    assert layers["seamlines"] == "MultiPolygon"
    meta, _, geoms, fields = pyogrio.raw.read(gpkg, layer="footprints")
    assert len(geoms) == 48
    names = dict(zip(meta["fields"], fields))
    assert list(names["image"][:2]) == ["images/frame_00000.png", "images/frame_00001.png"]
    assert meta["crs"] == "EPSG:32625"
    with rasterio.open(gpkg, driver="GPKG", table="coverage") as cov:
        assert cov.dtypes[0] == "uint16" and cov.read(1).max() >= 2


def test_frames_dir_geotiffs_on_the_mosaic_grid(hard_survey, tmp_path):
    out = tmp_path / "m.tif"
    assert cog_cli(hard_survey, out, "--frames-dir", str(tmp_path / "frames")).exit_code == 0
    files = sorted((tmp_path / "frames").glob("*.tif"))
    assert len(files) == 48
    with rasterio.open(out) as m, rasterio.open(files[5]) as f:
        s = m.transform.a
        assert f.transform.a == s and f.crs == m.crs
        dc = (f.transform.c - m.transform.c) / s
        dr = (m.transform.f - f.transform.f) / s
        assert abs(dc - round(dc)) < 1e-6 and abs(dr - round(dr)) < 1e-6
        assert 0.5 < (f.read_masks(1) > 0).mean() < 1.0
    errors = georeferencing_error(files[5], load_seafloor(hard_survey["dir"]), block=32)
    assert np.median(errors) <= 0.1


def test_memory_does_not_hold_the_mosaic(hard_survey, tmp_path):
    """Tiles stream in strip order, and decoded frames are only those of the current strips."""
    nav = read_navigation(hard_survey["navigation"])
    survey = prepare_survey(nav, read_camera(hard_survey["camera"]))
    from lsgis.mosaic.compositor import Compositor
    grid = survey_grid(survey, 0.003)
    comp = Compositor(survey, grid)
    seen_rows = []
    for window, data, mask, _labels in comp.tiles():
        assert data.shape[1:] == (window.height, window.width) and window.width <= 512
        seen_rows.append(window.row_off)
        # only frames of the current and the next strip stay decoded
        first_row = {}
        for (r, _), frames in comp.index.items():
            for i in frames:
                first_row[int(i)] = min(first_row.get(int(i), r), r)
        assert all(first_row[i] <= window.row_off // 512 + 1 for i in comp.cache.images)
        assert len(comp.cache.images) < len(survey)
    assert seen_rows == sorted(seen_rows)


@pytest.mark.parametrize("codec", ["LZW", "ZSTD", "JPEG", "NONE"])
def test_other_codecs_make_valid_cogs(hard_survey, tmp_path, codec):
    out = tmp_path / "m.tif"
    res = cog_cli(hard_survey, out, "--compress", codec)
    assert res.exit_code == 0, res.output
    assert cog_validate(str(out), strict=True)[0]
    with rasterio.open(out) as src:
        assert src.compression.value == codec if codec != "NONE" else src.compression is None


def test_webp_on_greyscale_is_refused_before_writing(hard_survey, tmp_path):
    res = cog_cli(hard_survey, tmp_path / "m.tif", "--compress", "WEBP")
    assert res.exit_code == 1 and "colour" in res.output
    assert list(tmp_path.iterdir()) == []
