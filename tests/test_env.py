"""Process state (lsgis._env): the GDAL cache and threads lsgis really gets, OpenCV's log, nothing on import.

The cache is read back from GDAL (``GDALGetCacheMax64``, which rasterio
returns for ``get_gdal_config("GDAL_CACHEMAX")``), not from lsgis's constants:
``rasterio.Env(GDAL_CACHEMAX=256)`` gives a 256-*byte* cache.
"""

import subprocess
import sys

import numpy as np
import pytest
import rasterio
import rasterio.shutil
from rasterio.env import get_gdal_config

from lsgis import _env
from lsgis.core.grid import MosaicGrid
from lsgis.io.crs import resolve_crs
from lsgis.mosaic.cog import cog_profile, write_cog
from lsgis.mosaic.pyramid import PyramidWriter

MiB = 1 << 20


def test_rasterio_takes_an_integer_cache_as_bytes():
    """The trap the old code fell into, measured: why every size in _env is bytes."""
    with rasterio.Env(GDAL_CACHEMAX=256):
        assert get_gdal_config("GDAL_CACHEMAX") == 256


def test_cache_inside_the_context_and_restored_after():
    with rasterio.Env():
        before = get_gdal_config("GDAL_CACHEMAX")
        with _env.gdal_config(threads=3):
            assert _env.effective_cache_bytes() == _env.GDAL_CACHE_BYTES >= MiB
            assert get_gdal_config("GDAL_NUM_THREADS") == 3
        assert get_gdal_config("GDAL_CACHEMAX") == before


@pytest.fixture
def small_raster(tmp_path):
    path = tmp_path / "src.tif"
    with rasterio.open(path, "w", driver="GTiff", width=64, height=48, count=1, dtype="uint8",
                       crs="EPSG:32625", transform=rasterio.Affine(0.1, 0, 0, 0, -0.1, 4.8)) as dst:
        dst.write(np.arange(64 * 48, dtype=np.uint8).reshape(1, 48, 64))
    return path


@pytest.mark.parametrize("threads, expected", [(None, _env.cpu_count()), (1, 1), (2, 2)])
def test_write_cog_runs_with_a_real_cache_and_the_threads_asked(small_raster, tmp_path, monkeypatch, threads,
                                                                expected):
    seen = {}
    copy = rasterio.shutil.copy

    def spy(src, dst, **options):
        seen.update(cache=_env.effective_cache_bytes(), threads=get_gdal_config("GDAL_NUM_THREADS"),
                    option=options["num_threads"])
        return copy(src, dst, **options)

    monkeypatch.setattr(rasterio.shutil, "copy", spy)
    write_cog(small_raster, tmp_path / "out.tif", cog_profile("DEFLATE"), threads=threads)
    assert seen["cache"] == _env.GDAL_CACHE_BYTES >= MiB  # not 256 bytes
    assert seen["threads"] == expected and seen["option"] == expected
    with rasterio.open(tmp_path / "out.tif") as src:
        assert src.read(1)[10, 10] == (10 * 64 + 10) % 256


def test_pyramid_writer_cache(tmp_path):
    grid = MosaicGrid(0.0, 10.0, 0.1, 100, 100, 64)
    with PyramidWriter(tmp_path / "p", grid, 1, "uint8", resolve_crs("EPSG:32625")):
        assert _env.effective_cache_bytes() == _env.GDAL_CACHE_BYTES >= MiB


def test_gdal_threads_follow_workers():
    assert _env.gdal_threads(None) == _env.cpu_count() >= 1
    assert _env.gdal_threads(1) == 1 and _env.gdal_threads(4) == 4


def test_importing_lsgis_leaves_opencv_and_gdal_alone():
    """In a fresh interpreter: the levels before and after ``import lsgis.io.images`` (and the CLI) are equal."""
    code = ("import rasterio.env as e; from lsgis._env import _opencv_log_functions as f; get = f()[0]\n"
            "before = (get(), e.get_gdal_config('GDAL_CACHEMAX'))\n"
            "import lsgis.io.images, lsgis.workflows, lsgis.cli.main\n"
            "print(before == (get(), e.get_gdal_config('GDAL_CACHEMAX')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True", out.stderr


def test_opencv_is_quiet_only_inside_and_nests():
    get, set_ = _env._opencv_log_functions()
    warning, before = 3, get()  # OpenCV's LOG_LEVEL_WARNING
    set_(warning)
    try:
        with _env.opencv_quiet():
            with _env.opencv_quiet():
                assert get() == 0  # LOG_LEVEL_SILENT
            assert get() == 0  # the outer block still runs
        assert get() == warning
    finally:
        set_(before)


def _blas_threads():
    from threadpoolctl import threadpool_info

    return sorted({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})


def test_blas_threads_limited_inside_and_restored_after():
    before = _blas_threads()
    assert before, "numpy's BLAS not found by threadpoolctl"
    with _env.blas_threads():
        assert _blas_threads() == [_env.BLAS_THREADS]
    assert _blas_threads() == before


def test_the_mosaic_fits_its_lamp_model_with_one_blas_thread(small_survey, tmp_path, monkeypatch):
    """lsgis's own threads do the parallel work; BLAS's on top of them spun against them."""
    import lsgis.mosaic.illumination as illumination
    from lsgis.workflows import mosaic_from_files

    seen = []
    real = illumination.fit_lamp
    monkeypatch.setattr(illumination, "fit_lamp", lambda *a, **k: seen.append(_blas_threads()) or real(*a, **k))
    before = _blas_threads()
    d = small_survey["dir"]
    mosaic_from_files(d / "navigation.txt", tmp_path / "m.tif", "EPSG:32625", camera_path=d / "camera.json")
    assert seen == [[1]] and _blas_threads() == before


def test_opencv_threads_limited_inside_nested_and_restored_after():
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with _env.opencv_threads():
            with _env.opencv_threads():
                assert cv2.getNumThreads() == _env.OPENCV_THREADS == 1
            assert cv2.getNumThreads() == 1  # the outer block still runs
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_the_mosaic_warps_with_one_opencv_thread(small_survey, tmp_path, monkeypatch):
    """lsgis's threads keep the cores busy; OpenCV's pool under each call only spun."""
    import cv2

    import lsgis.mosaic.warp as warp
    from lsgis.workflows import mosaic_from_files

    seen = set()
    real = warp.FrameWarper.warp_score
    monkeypatch.setattr(warp.FrameWarper, "warp_score",
                        lambda self, *a, **k: seen.add(cv2.getNumThreads()) or real(self, *a, **k))
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        d = small_survey["dir"]
        mosaic_from_files(d / "navigation.txt", tmp_path / "m.tif", "EPSG:32625", camera_path=d / "camera.json")
        assert seen == {1} and cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
