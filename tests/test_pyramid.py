"""Overview levels built per tile: exact mask-aware means, against brute force."""

import numpy as np
import pytest
import rasterio
from rasterio.windows import Window

from lsgis.crs import resolve_crs
from lsgis.grid import MosaicGrid
from lsgis.pyramid import PyramidWriter, overview_count, reduce_tile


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


def test_pyramid_levels_equal_block_means_including_coarse_levels(tmp_path, rng):
    grid = MosaicGrid(564000.0, 4127000.0, 0.01, 300, 170, tile_size=16)
    data = rng.integers(0, 255, (grid.height, grid.width)).astype(np.uint8)
    valid = np.zeros(data.shape, bool)
    valid[20:150, 30:260] = rng.random((130, 230)) > 0.2
    crs = resolve_crs("EPSG:32625")
    writer = PyramidWriter(tmp_path / "m.tif", grid, 1, np.uint8, crs)
    assert writer.levels == 5 and writer.tile_levels == 4  # level 5 comes from level 4 at the end
    with writer:
        ntr, ntc = grid.tiles_shape
        for r in range(ntr):
            for c in range(ntc):
                c0, r0, w, h = grid.tile_window(r, c)
                v = valid[r0:r0 + h, c0:c0 + w]
                if v.any():
                    writer.write(Window(c0, r0, w, h), data[None, r0:r0 + h, c0:c0 + w], v.astype(np.uint8) * 255)
    for k in range(1, 5):
        with rasterio.open(writer.level_path(k)) as src:
            got, got_valid = src.read(1), src.read_masks(1) > 0
        mean, seen = brute_mean(data.astype(float), valid, 2 ** k)
        assert got.shape == mean.shape
        assert (got_valid == seen).all(), k
        assert np.abs(got.astype(float) - mean)[seen].max() <= 0.5 + 1e-9
    with rasterio.open(writer.level_path(5)) as src:
        got_valid = src.read_masks(1) > 0
    assert (got_valid == brute_mean(data.astype(float), valid, 32)[1]).all()
    vrt = writer.write_vrt(tmp_path / "m.vrt")
    with rasterio.open(vrt) as src:
        # GDAL reports factors from sizes: 300 px over ceil(300 / 32) = 10 px reads as 30
        assert src.overviews(1) == [2, 4, 8, 16, 30]
        assert src.mask_flag_enums[0] == [rasterio.enums.MaskFlags.per_dataset]
    writer.cleanup()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.vrt"]
