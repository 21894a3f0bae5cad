"""MosaicOptions: one typed, checked bag of lsgis cog's options."""

import dataclasses

import pytest

from lsgis.errors import OptionError
from lsgis.mosaic.options import OPTION_NAMES, MosaicOptions, mosaic_options
from lsgis.workflows import mosaic_from_files


def test_keywords_go_over_an_options_object_and_the_object_is_not_changed():
    base = MosaicOptions(blend="nadir", workers=2)
    got = mosaic_options(base, workers=1, correction="none")
    assert (got.blend, got.workers, got.correction) == ("nadir", 1, "none")
    assert (base.workers, base.correction) == (2, "lamp")
    with pytest.raises(dataclasses.FrozenInstanceError):
        base.blend = "mean"


@pytest.mark.parametrize("field, value, words", [
    ("blend", "median", "`blend`: 'median' is not one of"),
    ("correction", "auto", "`correction`: 'auto' is not one of"),
    ("workers", 0, "`workers`: 1 (one thread) or more"),
    ("workers", True, "`workers`: 1 (one thread) or more"),
    ("mask", "alpha", "`mask`: alpha with JPEG, which is lossy"),
    ("scheduler_timeout", 0, "`scheduler_timeout`: must be a positive number"),
])
def test_each_bad_value_is_named(field, value, words):
    extra = {"compress": "JPEG"} if field == "mask" else {}
    with pytest.raises(OptionError) as info:
        mosaic_options(**{field: value}, **extra)
    assert str(info.value).startswith(words) and info.value.parameter == field


def test_a_misspelt_option_is_a_type_error_naming_it(small_survey, tmp_path):
    """As a misspelt keyword argument would be, before any file is read or written."""
    out = tmp_path / "out"
    with pytest.raises(TypeError, match="'blnd'"):
        mosaic_from_files(small_survey["navigation"], out / "m.tif", "EPSG:32625",
                          camera_path=small_survey["camera"], blnd="nadir")
    assert not out.exists()
    assert {"blend", "workers", "overwrite", "gdal_options"} <= OPTION_NAMES


def test_an_options_object_and_keywords_give_the_same_mosaic(small_survey, tmp_path):
    import rasterio

    common = dict(camera_path=small_survey["camera"], crs="EPSG:32625")
    a = mosaic_from_files(small_survey["navigation"], tmp_path / "a.tif", **common,
                          options=MosaicOptions(blend="nadir", correction="none"))
    b = mosaic_from_files(small_survey["navigation"], tmp_path / "b.tif", **common, blend="nadir", correction="none")
    with rasterio.open(a.mosaic) as x, rasterio.open(b.mosaic) as y:
        assert (x.read() == y.read()).all() and x.transform == y.transform
