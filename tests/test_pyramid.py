"""Overview levels built per tile: exact mask-aware means, against brute force."""

import numpy as np
import pytest
import rasterio
from rasterio.windows import Window

from lsgis.core.grid import MosaicGrid
from lsgis.io.crs import resolve_crs
from lsgis.mosaic.pyramid import PyramidWriter, assemble_pyramid, overview_count, reduce_tile


def brute_mean(data, valid, f):
    """Mean of the valid pixels in each f x f block (loops, no reshape tricks)."""
    rows, cols = -(-data.shape[0] // f), -(-data.shape[1] // f)
    out = np.zeros((rows, cols)), np.zeros((rows, cols), bool)
    for r in range(rows):
        for c in range(cols):
            block = data[r * f:(r + 1) * f, c * f:(c + 1) * f]
            ok = valid[r * f:(r + 1) * f, c * f:(c + 1) * f]
            if ok.any():
                out[0][r, c] = np.rint(block[ok].mean())
                out[1][r, c] = True
    return out


@pytest.mark.parametrize("shape", [(64, 64), (37, 50), (1, 5)])
def test_reduce_tile_matches_brute_force(shape, rng):
    data = rng.integers(0, 65535, shape).astype(np.uint16)
    valid = rng.random(shape) > 0.4
    for k, (d, v) in enumerate(reduce_tile(data[None], valid, 6), start=1):
        mean, seen = brute_mean(data.astype(float), valid, 2 ** k)
        assert (v == seen).all()
        if seen.any():
            assert np.abs(d[0].astype(float) - mean)[seen].max() <= 0.5 + 1e-9


def test_overview_count_stops_below_one_block():
    assert overview_count(512, 300) == 0
    assert overview_count(513, 10) == 1
    assert overview_count(78212, 92540) == 8  # LUSTRE'96: 362 px on the long side


def _write_parts(tmp_path, grid, data, valid, parts):
    crs = resolve_crs("EPSG:32625")
    writers = []
    for rows in parts:
        w = PyramidWriter(tmp_path / f"p{rows[0]}.tif", grid, 1, np.uint8, crs, rows)
        with w:
            for r in range(*rows):
                for c in range(grid.tiles_shape[1]):
                    c0, r0, tw, th = grid.tile_window(r, c)
                    v = valid[r0:r0 + th, c0:c0 + tw]
                    if v.any():
                        w.write(Window(c0, r0, tw, th), data[None, r0:r0 + th, c0:c0 + tw], v.astype(np.uint8) * 255)
        writers.append(w)
    folder = tmp_path / "vrt"
    folder.mkdir()
    return assemble_pyramid(writers, grid, 1, np.uint8, crs, folder)


@pytest.mark.parametrize("parts", [[(0, 11)], [(0, 4), (4, 7), (9, 11)]], ids=["one part", "three parts"])
def test_pyramid_levels_equal_block_means_including_coarse_levels(tmp_path, rng, parts):
    grid = MosaicGrid(564000.0, 4127000.0, 0.01, 300, 170, tile_size=16)
    data = rng.integers(0, 255, (grid.height, grid.width)).astype(np.uint8)
    valid = np.zeros(data.shape, bool)
    valid[20:150, 30:260] = rng.random((130, 230)) > 0.2
    valid[7 * 16:9 * 16] = False  # tile rows 7-8 empty, so the parts may skip them
    probe = PyramidWriter(tmp_path / "probe.tif", grid, 1, np.uint8, resolve_crs("EPSG:32625"))
    assert probe.levels == 5 and probe.tile_levels == 4  # level 5 comes from level 4 at the end
    vrt = _write_parts(tmp_path, grid, data, valid, parts)
    with rasterio.open(vrt) as src:
        assert np.array_equal(src.read(1)[valid], data[valid])
        assert np.array_equal(src.read_masks(1) > 0, valid)
        assert src.mask_flag_enums[0] == [rasterio.enums.MaskFlags.per_dataset]
        # GDAL reports factors from sizes: 300 px over ceil(300 / 32) = 10 px reads as 30
        assert src.overviews(1) == [2, 4, 8, 16, 30]
    for k in range(1, 6):
        with rasterio.open(vrt, overview_level=k - 1) as src:
            got, got_valid = src.read(1), src.read_masks(1) > 0
        mean, seen = brute_mean(data.astype(float), valid, 2 ** k)
        assert got.shape == mean.shape
        assert (got_valid == seen).all(), k
        if k <= 4:  # exact block means; level 5 is weighted by level 4's mask, not by pixel counts
            assert np.abs(got.astype(float) - mean)[seen].max() <= 0.5 + 1e-9, k
