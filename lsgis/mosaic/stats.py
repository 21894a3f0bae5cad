"""Band statistics over valid pixels only, exact, from histograms of the tiles as they are written.

GIS software stretches a raster by its band statistics. Computed by a client
that ignores the mask (or read from a stale ``.aux.xml``), they include the
unseen pixels' zeros; computed by the client at all, they cost a full read of
the file and leave an ``.aux.xml`` behind. lsgis writes them into its outputs
instead, as GDAL's ``STATISTICS_*`` band metadata, which GDAL (and so QGIS
and ArcGIS's GDAL-based readers) reports without reading a pixel.

A histogram per band (256 bins for 8-bit data, 65536 for 16-bit) is exact,
adds between tiles and parts (processes, resumed runs), and costs one
``np.bincount`` per band and tile.
"""

from __future__ import annotations

import numpy as np


def histogram_bins(dtype) -> int:
    """Bins of an exact histogram of integer ``dtype`` (uint8: 256, uint16: 65536)."""
    info = np.iinfo(np.dtype(dtype))
    if info.min != 0:
        raise ValueError(f"exact histograms are for unsigned integers, not {np.dtype(dtype)}")
    return int(info.max) + 1


def tile_histogram(data: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Per-band counts of each value over the ``valid`` pixels of a (bands, rows, cols) tile.

    Parameters
    ----------
    data : ndarray, (bands, rows, cols) or (rows, cols), unsigned integers
    valid : ndarray of bool, (rows, cols), optional
        Pixels to count; default all.

    Returns
    -------
    ndarray, (bands, bins), int64.
    """
    data = data[None] if data.ndim == 2 else data
    bins = histogram_bins(data.dtype)
    out = np.zeros((data.shape[0], bins), np.int64)
    for b in range(data.shape[0]):
        values = data[b] if valid is None else data[b][valid]
        out[b] = np.bincount(values.ravel(), minlength=bins)
    return out


def zeros_to_one(histogram: np.ndarray) -> np.ndarray:
    """The histogram after valid zeros were written as 1 (``mask="nodata"``, nodata 0)."""
    out = histogram.copy()
    out[:, 1] += out[:, 0]
    out[:, 0] = 0
    return out


def _number(value) -> str:
    """GDAL's own format for the statistics (``%.14g``), so they read back as GDAL writes them."""
    return f"{float(value):.14g}"


def statistics_tags(histogram: np.ndarray, total_pixels: int) -> list:
    """GDAL's ``STATISTICS_*`` band metadata, one dict per band, from exact histograms.

    ``STATISTICS_STDDEV`` is the population standard deviation, as GDAL
    computes it; ``STATISTICS_VALID_PERCENT`` is the share of the raster's
    ``total_pixels`` counted. A band with no valid pixel gets no tags (GDAL
    then computes nothing either).

    Examples
    --------
    >>> h = tile_histogram(np.array([[[0, 2], [4, 9]]], np.uint8), np.array([[False, True], [True, True]]))
    >>> statistics_tags(h, 4)[0]["STATISTICS_MEAN"], statistics_tags(h, 4)[0]["STATISTICS_VALID_PERCENT"]
    ('5', '75')
    """
    values = np.arange(histogram.shape[1], dtype=np.float64)
    tags = []
    for counts in histogram:
        n = int(counts.sum())
        if n == 0:
            tags.append({})
            continue
        seen = np.flatnonzero(counts)
        # Integer sum (exact: 65535 x 1e10 pixels is far below 2**63), then a centred second moment.
        mean = int(np.dot(counts, np.arange(counts.size, dtype=np.int64))) / n
        variance = float(np.dot(counts, (values - mean) ** 2)) / n
        tags.append({"STATISTICS_MINIMUM": _number(seen[0]), "STATISTICS_MAXIMUM": _number(seen[-1]),
                     "STATISTICS_MEAN": _number(mean), "STATISTICS_STDDEV": _number(np.sqrt(variance)),
                     "STATISTICS_VALID_PERCENT": _number(100.0 * n / total_pixels)})
    return tags
