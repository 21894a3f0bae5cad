"""Outputs for the GIS people run: statistics inside the files, --mask modes, coverage.tif, STAC."""

import json
import shutil
import struct
import subprocess

import numpy as np
import pyogrio.raw
import pyproj
import pytest
import rasterio
import shapely
from click.testing import CliRunner
from rio_cogeo.cogeo import cog_validate

from lsgis.cli.main import cli
from lsgis.errors import OptionError
from lsgis.mosaic.stats import statistics_tags, tile_histogram
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import mosaic_from_files

pytestmark = pytest.mark.slow

CRS = "EPSG:32625"
#: Crabbed, tilted frames: the footprints' union leaves unseen pixels inside the mosaic's bounds.
SURVEY = dict(frames=24, width=128, height=96, altitude=3.0, attitude_deg=4.0, crab_deg=12.0, spacing=0.9,
              line_spacing=1.4, colour=True, bits=16)
#: Fine enough for overviews (the mosaic is over 512 px across).
PIXEL = 0.006


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    return make_survey(tmp_path_factory.mktemp("arcgis"), SynthOptions(**SURVEY))


@pytest.fixture(scope="module")
def timed_nav(survey, tmp_path_factory):
    """The survey's navigation with an ISO 8601 time column, one frame every 2 s from 2021-06-01 12:00Z."""
    lines = survey["navigation"].read_text().splitlines()
    rows = [lines[0] + " Time"] + [f"{row} 2021-06-01T12:{2 * i // 60:02d}:{2 * i % 60:02d}Z"
                                   for i, row in enumerate(lines[1:])]
    path = survey["dir"] / "timed.txt"
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def mosaics(survey, tmp_path_factory):
    """One mosaic per --mask mode, from the same survey."""
    out = {}
    for mode in ("internal", "alpha", "nodata"):
        folder = tmp_path_factory.mktemp(mode)
        result = mosaic_from_files(survey["navigation"], folder / "m.tif", CRS, camera_path=survey["camera"],
                                   pixel_size=PIXEL, mask=mode)
        out[mode] = result
    return out


def valid_pixels(path):
    """Each data band's values where GDAL (through rasterio) says the pixel is valid, and that mask."""
    with rasterio.open(path) as src:
        bands = [b for b in range(1, src.count + 1) if src.colorinterp[b - 1].name != "alpha"]
        data = src.read(bands)
        mask = src.read_masks(1) > 0
    return data, mask


def test_statistics_are_those_of_the_valid_pixels_in_every_mask_mode(mosaics):
    for mode, result in mosaics.items():
        data, mask = valid_pixels(result.mosaic)
        assert 0.3 < mask.mean() < 0.97, mode  # the survey leaves unseen pixels inside the bounds
        with rasterio.open(result.mosaic) as src:
            tags = [src.tags(b + 1) for b in range(len(data))]
        for b, band in enumerate(data):
            v = band[mask].astype(np.float64)
            t = {k: float(x) for k, x in tags[b].items() if k.startswith("STATISTICS_")}
            assert t["STATISTICS_MINIMUM"] == v.min() and t["STATISTICS_MAXIMUM"] == v.max(), (mode, b)
            assert t["STATISTICS_MEAN"] == pytest.approx(v.mean(), rel=1e-12), (mode, b)
            assert t["STATISTICS_STDDEV"] == pytest.approx(v.std(), rel=1e-10), (mode, b)
            assert t["STATISTICS_VALID_PERCENT"] == pytest.approx(100 * mask.mean(), rel=1e-12)
            # A mask-unaware computation (the unseen pixels' zeros counted) differs from what was written.
            assert abs(band.astype(np.float64).mean() - t["STATISTICS_MEAN"]) > 0.05 * t["STATISTICS_MEAN"]


# statistics() is GDAL's GetStatistics (metadata first); rasterio 1.4 deprecates it for stats(), which computes.
@pytest.mark.filterwarnings("ignore:statistics\\(\\) will be removed")
def test_gdal_reports_the_written_statistics_without_an_aux_xml(mosaics):
    for mode, result in mosaics.items():
        with rasterio.open(result.mosaic) as src:
            for b in range(1, src.count + 1):
                stats = src.statistics(b, approx=False)
                assert stats.mean == pytest.approx(float(src.tags(b)["STATISTICS_MEAN"]), rel=1e-12)
        if shutil.which("gdalinfo"):  # the system GDAL, another build than rasterio's
            out = subprocess.run(["gdalinfo", "-stats", str(result.mosaic)], capture_output=True, text=True,
                                 check=True).stdout
            assert "STATISTICS_MEAN" in out
        assert not result.mosaic.with_name(result.mosaic.name + ".aux.xml").exists(), mode


def tiff_tags(path) -> dict:
    """Tag id -> values of the first IFD of a little-endian classic TIFF: a reader independent of GDAL."""
    raw = path.read_bytes()
    assert raw[:4] == b"II*\x00", "expected a little-endian classic TIFF"
    (offset,) = struct.unpack_from("<I", raw, 4)
    (count,) = struct.unpack_from("<H", raw, offset)
    sizes = {1: "B", 3: "H", 4: "I", 16: "Q"}
    tags = {}
    for i in range(count):
        tag, kind, n, value = struct.unpack_from("<HHII", raw, offset + 2 + 12 * i)
        if kind not in sizes:
            continue
        fmt = f"<{n}{sizes[kind]}"
        where = offset + 2 + 12 * i + 8 if struct.calcsize(fmt) <= 4 else value
        tags[tag] = struct.unpack_from(fmt, raw, where)
    return tags


PHOTOMETRIC, EXTRA_SAMPLES, SAMPLES, NODATA_TAG = 262, 338, 277, 42113


def test_mask_modes_are_cogs_with_the_same_pixels_and_mask(mosaics):
    ref_data, ref_mask = valid_pixels(mosaics["internal"].mosaic)
    for mode, result in mosaics.items():
        valid, errors, warnings = cog_validate(str(result.mosaic), strict=True)
        assert valid, (mode, errors, warnings)
        data, mask = valid_pixels(result.mosaic)
        np.testing.assert_array_equal(mask, ref_mask, err_msg=mode)
        expected = np.where(ref_data == 0, 1, ref_data) if mode == "nodata" else ref_data
        np.testing.assert_array_equal(data[:, mask], expected[:, mask], err_msg=mode)
        with rasterio.open(result.mosaic) as src:
            assert len(src.overviews(1)) >= 1
            flags = {f.name for f in src.mask_flag_enums[0]}
            overview = src.read_masks(1, out_shape=(src.height // 2, src.width // 2))
        assert flags == {"internal": {"per_dataset"}, "alpha": {"per_dataset", "alpha"},
                         "nodata": {"nodata"}}[mode]
        assert 0.3 < (overview > 0).mean() < 0.97  # the overviews are masked too
        if mode == "alpha":  # opaque is the data type's maximum, as TIFF readers expect
            with rasterio.open(result.mosaic) as src, rasterio.open(mosaics["internal"].mosaic) as ref:
                alpha = src.read(src.count)
                half = (src.height // 2, src.width // 2)
                alpha_overview, ref_overview = src.read(src.count, out_shape=half), ref.read_masks(1, out_shape=half)
            assert set(np.unique(alpha)) == {0, np.iinfo(alpha.dtype).max} and alpha.dtype == data.dtype
            np.testing.assert_array_equal(alpha > 0, ref_mask)
            np.testing.assert_array_equal(alpha_overview > 0, ref_overview > 0)  # the alpha band's overviews
        tags = tiff_tags(result.mosaic)
        assert tags[PHOTOMETRIC] == (2,)  # RGB
        assert tags[SAMPLES] == ((4,) if mode == "alpha" else (3,))
        assert tags.get(EXTRA_SAMPLES) == ((2,) if mode == "alpha" else None)  # 2: unassociated alpha
    assert (ref_data[:, ref_mask] == 0).any(), "the survey should have valid zeros for nodata mode to move"


def test_nodata_mode_has_no_valid_zero(mosaics):
    with rasterio.open(mosaics["nodata"].mosaic) as src:
        assert src.nodata == 0
        data, mask = src.read(), src.read_masks(1) > 0
    assert (data[:, ~mask] == 0).all() and (data[:, mask] > 0).all()


def test_an_unknown_mask_mode_fails_before_any_frame_is_read(survey, tmp_path):
    with pytest.raises(OptionError, match="`mask`: .transparent. is not one of"):
        mosaic_from_files(survey["navigation"], tmp_path / "m.tif", CRS, camera_path=survey["camera"],
                          mask="transparent")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("compress", ["JPEG", "webp"])
@pytest.mark.parametrize("mask", ["alpha", "nodata"])
def test_lossy_codecs_keep_the_internal_mask(survey, tmp_path, compress, mask):
    # With JPEG the COG driver turns an alpha band into a mask, and lossy edges move a nodata boundary.
    with pytest.raises(OptionError, match=f"`mask`: {mask} with {compress.upper()}, which is lossy"):
        mosaic_from_files(survey["navigation"], tmp_path / "m.tif", CRS, camera_path=survey["camera"],
                          mask=mask, compress=compress)
    assert not list(tmp_path.iterdir())


def test_statistics_tags_against_numpy():
    rng = np.random.default_rng(4)
    data = rng.integers(0, 65536, (2, 300, 200), dtype=np.uint16)
    valid = rng.random((300, 200)) > 0.4
    tags = statistics_tags(tile_histogram(data, valid), valid.size)
    for b in range(2):
        v = data[b][valid].astype(np.float64)
        assert float(tags[b]["STATISTICS_MEAN"]) == pytest.approx(v.mean(), rel=1e-12)
        assert float(tags[b]["STATISTICS_STDDEV"]) == pytest.approx(v.std(), rel=1e-11)
        assert float(tags[b]["STATISTICS_MINIMUM"]) == v.min() and float(tags[b]["STATISTICS_MAXIMUM"]) == v.max()
    assert statistics_tags(tile_histogram(data, np.zeros_like(valid)), valid.size) == [{}, {}]


def test_coverage_tif_is_a_cog_of_the_gpkg_counts(mosaics):
    result = mosaics["internal"]
    path = result.coverage_tif
    assert path == result.gpkg.with_name("m.coverage.tif") and path.exists()
    valid, errors, warnings = cog_validate(str(path), strict=True)
    assert valid, (errors, warnings)
    with rasterio.open(path) as tif, rasterio.open(f"GPKG:{result.gpkg}:coverage") as gpkg:
        assert (tif.transform, tif.crs, tif.shape) == (gpkg.transform, gpkg.crs, gpkg.shape)
        assert tif.dtypes[0] == "uint16" and tif.nodata == 0 and tif.compression.name == "deflate"
        assert tif.tags(ns="IMAGE_STRUCTURE").get("PREDICTOR") == "2"
        counts, expected = tif.read(1), gpkg.read(1)
        gpkg_tags = gpkg.tags(1)
        tif_tags = tif.tags(1)
    np.testing.assert_array_equal(counts, expected)
    assert expected.max() >= 3  # overlapping frames
    covered = expected[expected > 0].astype(float)
    assert float(tif_tags["STATISTICS_MEAN"]) == pytest.approx(covered.mean(), rel=1e-12)
    assert float(tif_tags["STATISTICS_MINIMUM"]) == 1.0
    assert float(tif_tags["STATISTICS_VALID_PERCENT"]) == pytest.approx(100 * (expected > 0).mean())
    # The GeoPackage has no nodata (0 is a count there): its statistics are over every cell.
    assert float(gpkg_tags["STATISTICS_MEAN"]) == pytest.approx(expected.mean(), rel=1e-12)
    assert float(gpkg_tags["STATISTICS_MAXIMUM"]) == expected.max()
    assert float(gpkg_tags["STATISTICS_STDDEV"]) == pytest.approx(expected.std(), rel=1e-10)


def cog_cli(survey, out, *extra, nav=None):
    args = ["cog", str(nav or survey["navigation"]), "--camera", str(survey["camera"]), "--crs", CRS,
            "-o", str(out), "-q", "--json", *extra]
    res = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


def test_coverage_tif_is_replaced_and_removed_on_rerun(survey, tmp_path):
    out = tmp_path / "m.tif"
    first = cog_cli(survey, out, "--pixel-size", "0.02")
    coverage = tmp_path / "m.coverage.tif"
    assert first["coverage_tif"] == str(coverage) and coverage.exists()
    aux = coverage.with_name(coverage.name + ".aux.xml")
    aux.write_text("<PAMDataset/>")  # what a client leaves
    second = cog_cli(survey, out, "--pixel-size", "0.02", "--coverage-cell", "0.2", "--overwrite")
    assert not aux.exists()
    with rasterio.open(coverage) as src:
        assert src.res == (0.2, 0.2)
    third = cog_cli(survey, out, "--pixel-size", "0.02", "--no-coverage-tif", "--overwrite")
    assert third["coverage_tif"] is None and second["coverage_tif"] == str(coverage)
    assert not coverage.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gpkg", "m.tif"]


def test_footprints_writes_the_coverage_tif_too(survey, tmp_path):
    args = ["footprints", str(survey["navigation"]), "--camera", str(survey["camera"]), "--crs", CRS,
            "-o", str(tmp_path / "s.gpkg"), "--json", "-q"]
    res = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["coverage_tif"] == str(tmp_path / "s.coverage.tif")
    assert cog_validate(str(tmp_path / "s.coverage.tif"), strict=True)[0]
    res = CliRunner().invoke(cli, args + ["--no-coverage-tif", "--overwrite"], catch_exceptions=False)
    assert json.loads(res.output)["coverage_tif"] is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.gpkg"]


def test_stac_item(survey, timed_nav, tmp_path):
    import pystac
    from pystac.extensions.projection import ProjectionExtension

    out = tmp_path / "m.tif"
    result = cog_cli(survey, out, "--pixel-size", "0.02", "--stac", "--mask", "alpha", nav=timed_nav)
    path = tmp_path / "m.stac.json"
    assert result["stac"] == str(path) and result["mask"] == "alpha"
    raw = json.loads(path.read_text())
    item = pystac.Item.from_dict(raw)
    assert item.to_dict(include_self_link=False)["properties"] == raw["properties"]  # a lossless round trip
    assert item.id == "m" and item.datetime is None
    assert item.common_metadata.start_datetime.isoformat() == "2021-06-01T12:00:00+00:00"
    assert item.common_metadata.end_datetime.isoformat() == f"2021-06-01T12:00:{2 * (SURVEY['frames'] - 1)}+00:00"
    assets = {k: (a.href, a.media_type, a.roles) for k, a in item.assets.items()}
    cog_type = pystac.MediaType.COG
    assert assets == {"mosaic": ("m.tif", cog_type, ["data", "visual"]),
                      "gpkg": ("m.gpkg", pystac.MediaType.GEOPACKAGE, ["metadata"]),
                      "coverage": ("m.coverage.tif", cog_type, ["metadata", "coverage"])}
    proj = ProjectionExtension.ext(item)
    with rasterio.open(out) as src:
        assert proj.code == CRS and tuple(proj.shape) == src.shape
        assert proj.transform == pytest.approx(list(src.transform)[:6])
        mask = src.read_masks(1)
        rows, cols = np.nonzero(mask)
        xs, ys = rasterio.transform.xy(src.transform, rows[::97], cols[::97])
    # Valid mosaic pixels, projected independently, lie in the footprint union (within ~1 cm rounding).
    lon, lat = pyproj.Transformer.from_crs(CRS, "EPSG:4326", always_xy=True).transform(xs, ys)
    geometry = shapely.geometry.shape(item.geometry)
    assert shapely.contains_xy(geometry.buffer(2e-7), lon, lat).all()
    west, south, east, north = item.bbox
    assert west < min(lon) and east > max(lon) and south < min(lat) and north > max(lat)
    # the geometry is the footprints' union: its area matches the GeoPackage's footprints
    footprints = shapely.from_wkb(pyogrio.raw.read(str(tmp_path / "m.gpkg"), layer="footprints")[2])
    area_utm = shapely.union_all(footprints).area
    to_utm = pyproj.Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    back = shapely.transform(geometry, lambda xy: np.column_stack(to_utm.transform(xy[:, 0], xy[:, 1])))
    assert back.area == pytest.approx(area_utm, rel=1e-3)
    assert item.stac_extensions == [ProjectionExtension.get_schema_uri()]


def test_stac_item_without_navigation_times_says_so(survey, tmp_path):
    cog_cli(survey, tmp_path / "m.tif", "--pixel-size", "0.02", "--stac", "--no-coverage-tif")
    import pystac

    item = pystac.Item.from_file(str(tmp_path / "m.stac.json"))
    assert item.datetime is not None and item.properties["lsgis:datetime"] == "written"
    assert "start_datetime" not in item.properties and set(item.assets) == {"mosaic", "gpkg"}
