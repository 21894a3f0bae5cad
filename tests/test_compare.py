"""``lsgis compare``: two mosaics of one synthetic site, the second with shifted navigation and a change.

The truth is known independently: the second survey's navigation is the
first's moved by (DX, DY), so its mosaic shows every feature DX east and DY
north of where the first shows it; the change is a bright patch painted into
the second survey's frames over a known map rectangle.
"""

import shutil

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.core.survey import prepare_survey
from lsgis.io.camera import read_camera
from lsgis.io.images import read_frame
from lsgis.io.navigation import read_navigation, write_navigation
from lsgis.products.compare import compare_mosaics
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import mosaic_from_files

# `make test-fast` skips these: two mosaics are built and compared.
pytestmark = pytest.mark.slow

DX, DY = 0.05, 0.03
OPTS = dict(frames=50, width=192, height=128, altitude=4.0, spacing=0.8, line_spacing=1.2, frames_per_line=10,
            seed=11, truth=False)


def paint_patch(survey_dir, rect, value=255):
    """Paint ``rect`` (map xmin, ymin, xmax, ymax) into every frame that sees it, by the true poses."""
    import cv2

    nav = read_navigation(survey_dir / "navigation.txt")
    survey = prepare_survey(nav, read_camera(survey_dir / "camera.json"))
    W, H = survey.camera.size
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    painted = 0
    for i in range(len(survey)):
        xyw = np.linalg.inv(survey.H[i]) @ pix
        x, y = (xyw[0] / xyw[2]).reshape(H, W), (xyw[1] / xyw[2]).reshape(H, W)
        inside = (x >= rect[0]) & (x < rect[2]) & (y >= rect[1]) & (y < rect[3])
        if inside.any():
            img = read_frame(nav.paths[i])
            img[inside] = value
            cv2.imwrite(str(nav.paths[i]), img)
            painted += 1
    return painted


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    a_dir = make_survey(root / "a", SynthOptions(**OPTS))["dir"]
    b_dir = root / "b"
    shutil.copytree(a_dir, b_dir)
    nav = read_navigation(a_dir / "navigation.txt")
    cx, cy = float(np.median(nav.x)), float(np.median(nav.y))
    rect = (cx - 0.3, cy - 0.2, cx + 0.3, cy + 0.2)
    assert paint_patch(b_dir, rect) >= 2
    nav_b = read_navigation(b_dir / "navigation.txt")
    nav_b.x, nav_b.y = nav_b.x + DX, nav_b.y + DY
    write_navigation(b_dir / "navigation.txt", nav_b)
    kw = dict(crs="EPSG:32625", pixel_size=0.02, workers=2)
    mosaic_from_files(a_dir / "navigation.txt", root / "a.tif", camera_path=a_dir / "camera.json", **kw)
    mosaic_from_files(b_dir / "navigation.txt", root / "b.tif", camera_path=b_dir / "camera.json", **kw)
    return {"root": root, "a": root / "a.tif", "b": root / "b.tif", "rect": rect}


def rect_mask(path, rect):
    with rasterio.open(path) as src:
        t = src.transform
        x = t.c + (np.arange(src.width) + 0.5) * t.a
        y = t.f + (np.arange(src.height) + 0.5) * t.e
    return ((x[None, :] >= rect[0]) & (x[None, :] < rect[2]) & (y[:, None] >= rect[1]) & (y[:, None] < rect[3]))


def test_shift_and_change_are_found(pair, tmp_path, capsys):
    r = compare_mosaics(pair["a"], pair["b"], tmp_path / "diff.tif")
    err = np.hypot(r.shift[0] - DX, r.shift[1] - DY)
    truth = rect_mask(pair["a"], pair["rect"])
    with rasterio.open(r.changes) as src:
        change = src.read(1)
        valid = src.read_masks(1) > 0
    found = (change == 1) & valid
    iou = (found & truth).sum() / (found | truth).sum()
    import cv2

    near = cv2.dilate(truth.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    false_pos = (found & ~near).sum() / valid.sum()
    with capsys.disabled():
        print(f"\n  compare: shift ({r.shift[0]:+.5f}, {r.shift[1]:+.5f}) m, truth ({DX}, {DY}), error "
              f"{err * 1000:.2f} mm on {r.blocks} blocks; IoU {iou:.3f}; false positives {100 * false_pos:.3f}% "
              f"of valid; sigma {r.sigma:.2f} DN", end="")
    assert err < 0.003, r.shift
    assert iou > 0.7
    assert false_pos < 0.002
    assert r.changed_area == pytest.approx(found.sum() * 0.02 ** 2)


def test_outputs_are_cogs_on_a_grid_with_masks(pair, tmp_path):
    from rio_cogeo.cogeo import cog_validate

    r = compare_mosaics(pair["a"], pair["b"], tmp_path / "d.tif", changes_path=tmp_path / "c.tif")
    with rasterio.open(pair["a"]) as a, rasterio.open(r.difference) as d, rasterio.open(r.changes) as c:
        assert d.transform == a.transform and c.transform == a.transform and d.crs == a.crs
        assert d.dtypes[0] == "float32" and c.dtypes[0] == "uint8"
        diff, dmask = d.read(1), d.read_masks(1) > 0
        amask = a.read_masks(1) > 0
        assert not (dmask & ~amask).any()  # nothing outside a's valid area
        assert np.isnan(diff[~dmask]).all() and np.isfinite(diff[dmask]).all()
        assert set(np.unique(c.read(1)[~dmask])) <= {255}
    for p in (r.difference, r.changes):
        valid, errors, _ = cog_validate(str(p))
        assert valid, errors


def test_difference_is_b_minus_a_with_given_zero_shift(tmp_path):
    """Two rasters on the same grid, no shift: the difference is exactly b - a."""
    rng = np.random.default_rng(3)
    a = (rng.random((300, 300)) * 200).astype(np.uint8)
    b = a.copy()
    b[100:140, 50:90] += 40
    t = rasterio.Affine(0.01, 0, 500000, 0, -0.01, 4100000)
    for name, data in (("a", a), ("b", b)):
        with rasterio.open(tmp_path / f"{name}.tif", "w", driver="GTiff", width=300, height=300, count=1,
                           dtype="uint8", crs="EPSG:32625", transform=t) as dst:
            dst.write(data, 1)
    r = compare_mosaics(tmp_path / "a.tif", tmp_path / "b.tif", tmp_path / "d.tif", shift=(0.0, 0.0),
                        threshold=20)
    with rasterio.open(r.difference) as d, rasterio.open(r.changes) as c:
        diff, m = d.read(1), d.read_masks(1) > 0
        assert np.allclose(diff[m], (b.astype(float) - a)[m], atol=1e-4)
        change = c.read(1)
    assert change[105:135, 55:85].all() and change[m].sum() == pytest.approx(40 * 40, rel=0.1)


def test_cli_reports_shift_and_fails_cleanly(pair, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(cli, ["compare", str(pair["a"]), str(pair["b"]), "-o", str(out / "d.tif"), "-q"])
    assert res.exit_code == 0, res.output
    assert "dx +0.0" in res.output and (out / "d.tif").exists() and (out / "d.changes.tif").exists()
    bad = tmp_path / "bad"
    for args, words in (([str(pair["a"]), str(tmp_path / "missing.tif")], ["missing.tif", "not found"]),
                        ([str(pair["a"]), str(pair["b"]), "--k-sigma", "-1"], ["--k-sigma"])):
        res = CliRunner().invoke(cli, ["compare", *args, "-o", str(bad / "d.tif"), "-q"])
        assert res.exit_code == 1, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lsgis: error: ")
        assert all(w in lines[0] for w in words), lines[0]
        assert not bad.exists() or not list(bad.iterdir())


def test_disjoint_mosaics_are_an_error(tmp_path):
    from lsgis.errors import InputError

    for name, x0 in (("a", 500000), ("b", 600000)):
        with rasterio.open(tmp_path / f"{name}.tif", "w", driver="GTiff", width=64, height=64, count=1,
                           dtype="uint8", crs="EPSG:32625",
                           transform=rasterio.Affine(0.01, 0, x0, 0, -0.01, 4100000)) as dst:
            dst.write(np.ones((64, 64), np.uint8), 1)
    with pytest.raises(InputError, match="does not overlap"):
        compare_mosaics(tmp_path / "a.tif", tmp_path / "b.tif", tmp_path / "d.tif")
    assert not (tmp_path / "d.tif").exists()


def test_a_full_disk_is_an_output_error_from_the_library(pair, tmp_path, monkeypatch):
    """Writing fails in rasterio (a staging file on a full disk): compare_mosaics raises an OutputError naming
    the output (what the plugin shows on one line), not rasterio's own error, and leaves nothing behind."""
    import lsgis.products.compare
    from lsgis.errors import OutputError

    def full(*args, **kw):
        raise rasterio.errors.RasterioIOError("TIFFAppendToStrip:Write error at scanline 0")

    monkeypatch.setattr(lsgis.products.compare, "_write_changes", full)
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(OutputError, match=r"d\.tif.*Write error"):
        compare_mosaics(pair["a"], pair["b"], out / "d.tif", shift=(0.0, 0.0))
    assert list(out.iterdir()) == []


def test_a_shift_that_is_not_two_finite_numbers_is_refused_by_the_library(pair, tmp_path):
    from lsgis.errors import OptionError

    with pytest.raises(OptionError, match="`shift`: give DX DY") as info:
        compare_mosaics(pair["a"], pair["b"], tmp_path / "d.tif", shift=(float("nan"), 0.0))
    assert info.value.parameter == "shift" and not list(tmp_path.iterdir())
