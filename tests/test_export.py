"""Area export: GeoTIFF/PNG/JPEG with world files, bbox snapping, polygon masks, clean failures."""

import numpy as np
import pyogrio.raw
import pyproj
import pytest
import rasterio
import shapely
from affine import Affine
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.errors import InputError, OptionError
from lsgis.mosaic.cog import cog_profile, write_cog
from lsgis.products.export import export_area, read_world_file, snap_bbox

X0, Y0, S = 564300.0, 4127106.0, 0.02
W, H = 300, 200


@pytest.fixture
def mosaic(tmp_path):
    """A COG of known pixels: value (3 row + col) % 251, mask off in the 40 leftmost columns."""
    rows, cols = np.mgrid[0:H, 0:W]
    data = ((3 * rows + cols) % 251).astype(np.uint8)[None]
    mask = np.where(cols >= 40, 255, 0).astype(np.uint8)
    src = tmp_path / "stage.tif"
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), rasterio.open(
            src, "w", driver="GTiff", width=W, height=H, count=1, dtype="uint8", crs="EPSG:32625",
            transform=Affine(S, 0, X0, 0, -S, Y0), tiled=True, blockxsize=256, blockysize=256) as dst:
        dst.write(data)
        dst.write_mask(mask)
    out = tmp_path / "mosaic.tif"
    write_cog(src, out, cog_profile("DEFLATE"))
    src.unlink()
    return {"path": out, "data": data, "mask": mask}


def hand_world(col, row):
    """World file lines A, D, B, E, C, F for a window at (col, row): C, F the centre of its top-left pixel."""
    return (S, 0.0, 0.0, -S, X0 + (col + 0.5) * S, Y0 - (row + 0.5) * S)


def files_in(folder):
    return sorted(p.name for p in folder.iterdir())


def test_window_to_geotiff(mosaic, tmp_path):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    r = export_area(mosaic["path"], out_dir / "area.tif", window=(50, 30, 120, 70))
    assert files_in(out_dir) == ["area.prj", "area.tfw", "area.tif"]
    np.testing.assert_allclose(read_world_file(out_dir / "area.tfw"), hand_world(50, 30), rtol=0, atol=1e-9)
    with rasterio.open(out_dir / "area.tif") as d:
        assert d.crs.to_epsg() == 32625
        assert d.transform == Affine(S, 0, X0 + 50 * S, 0, -S, Y0 - 30 * S)
        np.testing.assert_array_equal(d.read(), mosaic["data"][:, 30:100, 50:170])
        np.testing.assert_array_equal(d.read_masks(1), np.broadcast_to(mosaic["mask"][30:100, 50:170], (70, 120)))
    prj = pyproj.CRS.from_wkt((out_dir / "area.prj").read_text())
    assert prj.equals(pyproj.CRS.from_epsg(32625), ignore_axis_order=True) or "UTM_Zone_25N" in prj.to_wkt()
    assert r.valid_pixels == 70 * 120


@pytest.mark.parametrize("ext, world", [(".png", ".pgw"), (".jpg", ".jgw"), (".jpeg", ".jgw")])
def test_window_to_png_jpeg_with_world_file(mosaic, tmp_path, ext, world):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    export_area(mosaic["path"], out_dir / f"area{ext}", window=(20, 10, 64, 48))
    # GDAL's WORLDFILE=YES names it .wld; renamed to the ESRI extension, no .wld or .msk left.
    assert files_in(out_dir) == sorted([f"area{ext}", f"area{world}", f"area{ext}.aux.xml"])
    np.testing.assert_allclose(read_world_file(out_dir / f"area{world}"), hand_world(20, 10), rtol=0, atol=1e-9)
    with rasterio.open(out_dir / f"area{ext}") as d:
        # GDAL reads the georeferencing back from the sidecars.
        assert d.crs.to_epsg() == 32625
        assert d.transform.almost_equals(Affine(S, 0, X0 + 20 * S, 0, -S, Y0 - 10 * S), precision=1e-9)
        want_mask = mosaic["mask"][10:58, 20:84]
        want = np.where(want_mask > 0, mosaic["data"][0, 10:58, 20:84], 0)
        if ext == ".png":
            assert d.count == 2 and d.colorinterp[1] == rasterio.enums.ColorInterp.alpha
            np.testing.assert_array_equal(d.read(1), want)
            np.testing.assert_array_equal(d.read(2), want_mask)
        else:
            assert d.count == 1
            assert np.abs(d.read(1).astype(int) - want).mean() < 3  # lossy, but the same picture


def test_bbox_snapped_outward_to_the_grid(mosaic, tmp_path):
    # Off-grid box: columns from floor((xmin - X0)/S), to ceil((xmax - X0)/S).
    bbox = (X0 + 10.3 * S, Y0 - 60.2 * S, X0 + 99.01 * S, Y0 - 20.5 * S)
    r = export_area(mosaic["path"], tmp_path / "a.tif", bbox=bbox)
    assert r.window == (10, 20, 90, 41)
    np.testing.assert_allclose(read_world_file(tmp_path / "a.tfw"), hand_world(10, 20), atol=1e-9)
    # On-grid box: exactly its pixels, no extra one from float noise.
    on = (X0 + 50 * S, Y0 - 150 * S, X0 + 250 * S, Y0 - 100 * S)
    assert export_area(mosaic["path"], tmp_path / "b.tif", bbox=on).window == (50, 100, 200, 50)
    # Partly outside: clipped to the mosaic.
    part = (X0 - 5.0, Y0 - 10 * S, X0 + 45 * S, Y0 + 3.0)
    assert export_area(mosaic["path"], tmp_path / "c.tif", bbox=part).window == (0, 0, 45, 10)
    assert snap_bbox(Affine(S, 0, X0, 0, -S, Y0), W, H, (X0 - 2, Y0 - 1, X0 - 1, Y0)) is None


def write_polygon(path, geom, crs):
    pyogrio.raw.write(path, np.array([shapely.to_wkb(geom)], dtype=object), [], [], layer="area",
                      driver="GPKG", geometry_type="Polygon", crs=crs)


TRIANGLE = shapely.Polygon([(X0 + 31.7 * S, Y0 - 12.3 * S), (X0 + 250.2 * S, Y0 - 40.9 * S),
                            (X0 + 120.4 * S, Y0 - 187.6 * S)])


@pytest.mark.parametrize("crs", ["EPSG:32625", "EPSG:4326"])
def test_polygon_masks_outside_pixels(mosaic, tmp_path, crs):
    poly = TRIANGLE
    if crs != "EPSG:32625":  # stored in lon/lat: must come back into the mosaic's UTM
        tr = pyproj.Transformer.from_crs("EPSG:32625", crs, always_xy=True)
        poly = shapely.transform(TRIANGLE, lambda xy: np.column_stack(tr.transform(xy[:, 0], xy[:, 1])))
    write_polygon(tmp_path / "area.gpkg", poly, crs)
    r = export_area(mosaic["path"], tmp_path / "out.tif", polygon=f"{tmp_path / 'area.gpkg'}:area")
    assert r.window == (31, 12, 220, 176)  # the triangle's bounds, snapped outward
    col, row, w, h = r.window
    cc, rr = np.meshgrid(np.arange(col, col + w), np.arange(row, row + h))
    inside = shapely.contains_xy(TRIANGLE, X0 + (cc + 0.5) * S, Y0 - (rr + 0.5) * S)
    want_mask = inside & (mosaic["mask"][row:row + h, col:col + w] > 0)
    with rasterio.open(tmp_path / "out.tif") as d:
        got_mask = d.read_masks(1) > 0
        data = d.read(1)
    assert np.array_equal(got_mask, want_mask)
    assert np.array_equal(data[want_mask], mosaic["data"][0, row:row + h, col:col + w][want_mask])
    assert (data[~want_mask] == 0).all()
    assert 0.3 < want_mask.mean() < 0.6


def test_polygon_without_layer_name(mosaic, tmp_path):
    write_polygon(tmp_path / "one.gpkg", TRIANGLE, "EPSG:32625")
    r = export_area(mosaic["path"], tmp_path / "o.png", polygon=str(tmp_path / "one.gpkg"))
    assert r.window == (31, 12, 220, 176)


ERRORS = {
    "bbox outside": (dict(bbox=(X0 - 10, Y0 - 10, X0 - 5, Y0 - 5)), OptionError, "outside the mosaic"),
    "bbox inverted": (dict(bbox=(X0 + 2, Y0 - 1, X0 + 1, Y0)), OptionError, "XMAX > XMIN"),
    "window outside": (dict(window=(250, 10, 100, 10)), OptionError, "not inside the mosaic's 300 x 200"),
    "window negative": (dict(window=(-1, 0, 10, 10)), OptionError, "not inside"),
    "window empty": (dict(window=(0, 0, 0, 10)), OptionError, "must be positive"),
    "no valid pixel": (dict(window=(0, 0, 40, 20)), OptionError, "holds no mosaic pixel"),
    "two areas": (dict(window=(0, 0, 4, 4), bbox=(X0, Y0 - 1, X0 + 1, Y0)), OptionError, "give one of"),
    "no area": (dict(), OptionError, "give one of"),
    "missing polygon": (dict(polygon="nowhere.gpkg"), InputError, "nowhere.gpkg: not found"),
}


@pytest.mark.parametrize("case", ERRORS, ids=list(ERRORS))
def test_errors_leave_nothing(mosaic, tmp_path, case):
    kwargs, exc, words = ERRORS[case]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    with pytest.raises(exc, match=words):
        export_area(mosaic["path"], out_dir / "area.png", **kwargs)
    assert files_in(out_dir) == []


def test_unknown_extension(mosaic, tmp_path):
    with pytest.raises(OptionError, match=r"unknown extension '\.bmp'"):
        export_area(mosaic["path"], tmp_path / "area.bmp", window=(50, 0, 5, 5))


def test_sixteen_bit_jpeg_refused(tmp_path):
    path = tmp_path / "m16.tif"
    with rasterio.open(path, "w", driver="GTiff", width=8, height=8, count=1, dtype="uint16", crs="EPSG:32625",
                       transform=Affine(S, 0, X0, 0, -S, Y0)) as dst:
        dst.write(np.full((1, 8, 8), 1000, np.uint16))
    with pytest.raises(OptionError, match="JPEG takes 8-bit"):
        export_area(path, tmp_path / "a.jpg", window=(0, 0, 4, 4))
    export_area(path, tmp_path / "a.png", window=(0, 0, 4, 4))  # 16-bit PNG is fine
    with rasterio.open(tmp_path / "a.png") as d:
        assert d.dtypes[0] == "uint16" and (d.read(1) == 1000).all()


def test_cli_export(mosaic, tmp_path):
    out = tmp_path / "area.jpg"
    result = CliRunner().invoke(cli, ["export", str(mosaic["path"]), "--window", "50", "30", "20", "10",
                                      "-o", str(out), "-q"])
    assert result.exit_code == 0, result.output
    assert "20 x 10 px" in result.output and "area.jgw" in result.output
    assert out.exists()


@pytest.mark.parametrize("args, name, words", [
    (["--bbox", "1", "2", "3", "4"], "area.tif", "--bbox: 1 2 3 4 is outside the mosaic"),
    (["--window", "0", "0", "9999", "5"], "area.tif", "--window: 0 0 9999 5 is not inside"),
    (["--window", "50", "0", "5", "5"], "area.gif", "unknown extension '.gif'"),
    (["--window", "0", "0", "10", "10"], "area.png", "holds no mosaic pixel"),
])
def test_cli_errors_one_line(mosaic, tmp_path, args, name, words):
    out_dir = tmp_path / "out"
    result = CliRunner().invoke(cli, ["export", str(mosaic["path"]), *args, "-o", str(out_dir / name), "-q"])
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: ") and words in lines[0], lines
    assert not out_dir.exists() or files_in(out_dir) == []


def test_window_transform_is_rasterios_without_its_deprecated_product():
    """lsgis.core.grid.window_transform against numbers by hand (a window 10 columns right, 4 rows down of a
    0.5 m north-up raster, and of a rotated one), and against rasterio's own."""
    import warnings

    import rasterio.windows
    from affine import Affine

    from lsgis.core.grid import window_transform

    north_up = Affine(0.5, 0.0, 100.0, 0.0, -0.5, 200.0)
    assert window_transform(north_up, 10, 4) == Affine(0.5, 0.0, 105.0, 0.0, -0.5, 198.0)
    rotated = Affine(1.7, -1.0, 50.0, 1.0, 1.7, 60.0)
    got = window_transform(rotated, 3, 7)
    assert (got.c, got.f) == (50.0 + 1.7 * 3 - 1.0 * 7, 60.0 + 1.0 * 3 + 1.7 * 7)
    assert got[:6][0:2] == rotated[:6][0:2] and got.d == rotated.d and got.e == rotated.e
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = rasterio.windows.transform(rasterio.windows.Window(3, 7, 5, 5), rotated)
    assert got.almost_equals(want)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        window_transform(rotated, 3, 7)  # no warning of its own
