"""Cloud-Optimized GeoTIFF output: profiles as data, and the COG writer.

Profiles follow rio-cogeo's ``profiles.py``: one dict of GDAL COG creation
options per codec, handed out as copies. DEFLATE is the default because
QGIS and ArcGIS both read it (spec "Outputs"); ZSTD and WEBP are faster or
smaller but not every ArcGIS reads them, so they are only used when asked.
"""

from __future__ import annotations

import os

import rasterio
import rasterio.shutil

from lsgis._env import gdal_config, gdal_threads
from lsgis.errors import OptionError, OutputError

# NUM_THREADS is not here: write_cog sets it from its ``threads`` (lsgis._env.gdal_threads).
_COMMON = {"blocksize": 512, "bigtiff": "IF_SAFER", "overview_resampling": "AVERAGE"}

# DEFLATE level 1: on 412 Mpx of the benchmark survey, 14% less COG time than
# GDAL's default level 6 for 0.4% more bytes (docs/benchmarks.md).
COG_PROFILES = {
    "DEFLATE": {"compress": "DEFLATE", "predictor": "YES", "level": 1},
    "LZW": {"compress": "LZW", "predictor": "YES"},
    "ZSTD": {"compress": "ZSTD", "predictor": "YES", "level": 9},
    "JPEG": {"compress": "JPEG", "quality": 90},
    "WEBP": {"compress": "WEBP", "quality": 90},
    "NONE": {"compress": "NONE"},
}

#: Codecs that only take 8-bit data in GDAL's COG driver.
BYTE_ONLY = {"JPEG", "WEBP"}
#: Lossy codecs: the COG driver turns an alpha band into a mask with them, and their artefacts move
#: a nodata edge (measured: 41.6% of pixels "valid" with JPEG against 37.1% seen), so the mosaic's
#: ``--mask`` must stay ``internal`` with these.
LOSSY = {"JPEG", "WEBP"}
#: How the COG marks the pixels no frame saw (``--mask``), as :func:`lsgis.mosaic.pyramid.assemble_pyramid`
#: builds it: ``internal`` a per-dataset mask band (TIFF internal mask), the default; ``alpha`` one
#: more band, colour interpretation alpha (PHOTOMETRIC=RGB or MINISBLACK, ExtraSamples = unassociated
#: alpha), opaque at the data type's maximum; ``nodata`` no mask but this nodata value, valid pixels
#: equal to it written as 1.
MASK_MODES = {"internal": None, "alpha": "mask,1", "nodata": 0}


def check_mask(mask: str, compress: str) -> None:
    """Raise :class:`OptionError` for a ``--mask`` lsgis does not offer, or one a lossy codec would spoil."""
    if mask not in MASK_MODES:
        raise OptionError("mask", f"{mask!r} is not one of {', '.join(MASK_MODES)}")
    if mask != "internal" and compress.upper() in LOSSY:
        raise OptionError("mask", f"{mask} with {compress.upper()}, which is lossy (an alpha band becomes a mask, "
                          "nodata edges move); use `mask` internal, or `compress` DEFLATE, LZW or ZSTD")


#: Codecs that only take colour: GDAL's WEBP encoder fails tile by tile on one
#: band and still returns a (broken) file, so this is checked before copying.
COLOUR_ONLY = {"WEBP"}


def cog_profile(name: str = "DEFLATE", **overrides) -> dict:
    """A copy of the COG creation options for codec ``name`` (case-insensitive).

    Raises
    ------
    OptionError
        For a codec lsgis does not offer.
    """
    key = name.upper()
    if key not in COG_PROFILES:
        raise OptionError("compress", f"{name!r} is not one of {', '.join(COG_PROFILES)}")
    profile = dict(_COMMON)
    profile.update(COG_PROFILES[key])
    # GDAL's option names are case-insensitive: one key each, or rasterio would pass both spellings.
    profile.update({str(k).lower(): v for k, v in overrides.items()})
    return profile


def write_cog(src_path, dst_path, profile: dict, threads=None) -> None:
    """Copy a raster with a per-dataset mask to a COG with internal mask and overviews.

    ``threads``: GDAL threads compressing the tiles (default: a thread per
    core this process may use, :func:`lsgis._env.gdal_threads`).

    When the source already has overviews (the mosaic's VRT, see
    :mod:`lsgis.mosaic.pyramid`) they are used as they are; otherwise the COG driver
    averages them. Either way they precede the full resolution data, as the
    COG layout requires.

    Raises
    ------
    OptionError
        A byte-only codec on 16-bit data.
    OutputError
        GDAL could not write ``dst_path`` (the message says why).
    """
    with rasterio.open(src_path) as src:
        dtype, bands = src.dtypes[0], src.count
        if src.overviews(1):
            profile = dict(profile, overviews="FORCE_USE_EXISTING")
    if profile.get("compress", "").upper() in BYTE_ONLY and dtype != "uint8":
        raise OptionError("compress", f"{profile['compress']} takes 8-bit frames only, these are {dtype}")
    if profile.get("compress", "").upper() in COLOUR_ONLY and bands != 3:
        raise OptionError("compress", f"{profile['compress']} takes colour (RGB) frames only, these have "
                          f"{bands} band; use DEFLATE, LZW, ZSTD or JPEG")
    threads = gdal_threads() if threads is None else max(1, int(threads))
    profile = {"num_threads": threads, **profile}
    try:
        # A bounded block cache: the copy streams, and GDAL's default (5% of RAM) only grows RSS.
        with gdal_config(threads=threads, GDAL_TIFF_INTERNAL_MASK=True):
            rasterio.shutil.copy(src_path, dst_path, driver="COG", **profile)
    except rasterio.errors.RasterioError as exc:
        if os.path.exists(dst_path):
            os.unlink(dst_path)
        raise OutputError(f"{dst_path}: cannot write COG: {exc}") from None
