"""Blend modes: how overlapping frames fill a mosaic tile.

Strategies as data, like rasterio's ``merge.MERGE_METHODS``: each entry of
:data:`BLEND_METHODS` is a callable applied to one tile for each frame that
touches it, in navigation order::

    method(tile, data, score, window, frame)

``tile`` is a :class:`TileAccumulator`; ``data`` the frame warped onto the
window (rows, cols[, bands]); ``score`` its per-pixel distance from the
frame's principal point (normalised image-plane units, ``inf`` where the frame
does not see the pixel); ``window`` the (row, col) slices of the tile it covers;
``frame`` the frame's position in the survey. Every method keeps
``tile.label``: the position of the frame each pixel was taken from (for
``mean``, the nearest-nadir frame), -1 where no frame sees it. The labels
become the GeoPackage's ``seamlines``.
"""

from __future__ import annotations

import numpy as np


class TileAccumulator:
    """Per-tile state shared by the blend modes."""

    def __init__(self, shape, bands: int, dtype, mean: bool = False):
        full = shape if bands == 1 else shape + (bands,)
        self.dtype = np.dtype(dtype)
        self.data = np.zeros(full, dtype=np.float32 if mean else dtype)
        self.best = np.full(shape, np.inf, dtype=np.float32)
        self.count = np.zeros(shape, dtype=np.uint16) if mean else None
        self.label = np.full(shape, -1, dtype=np.int32)

    @property
    def valid(self) -> np.ndarray:
        """Pixels seen by at least one frame."""
        return np.isfinite(self.best)

    def result(self) -> np.ndarray:
        """The tile's pixels in the frames' dtype."""
        if self.count is None:
            return self.data
        count = np.maximum(self.count, 1).astype(np.float32)
        if self.data.ndim == 3:
            count = count[:, :, None]
        return np.rint(self.data / count).astype(self.dtype)


def _expand(mask, data):
    return mask[:, :, None] if data.ndim == 3 else mask


def blend_nadir(tile, data, score, window, frame):
    """Each pixel from the frame that sees it nearest its principal point."""
    best = tile.best[window]
    better = score < best  # strict: on a tie the earlier frame stays
    np.copyto(tile.data[window], data, where=_expand(better, data))
    np.copyto(best, score, where=better)
    tile.label[window][better] = frame


def blend_last(tile, data, score, window, frame):
    """Later frames on top (the seed's viewer)."""
    seen = np.isfinite(score)
    np.copyto(tile.data[window], data, where=_expand(seen, data))
    np.copyto(tile.best[window], score, where=seen)
    tile.label[window][seen] = frame


def blend_first(tile, data, score, window, frame):
    """Earlier frames on top."""
    new = np.isfinite(score) & ~np.isfinite(tile.best[window])
    np.copyto(tile.data[window], data, where=_expand(new, data))
    np.copyto(tile.best[window], score, where=new)
    tile.label[window][new] = frame


def blend_mean(tile, data, score, window, frame):
    """The mean of every frame that sees the pixel."""
    seen = np.isfinite(score)
    tile.data[window] += np.where(_expand(seen, data), data, 0).astype(np.float32)
    tile.count[window] += seen
    best = tile.best[window]
    tile.label[window][score < best] = frame
    np.minimum(best, score, out=best)


BLEND_METHODS = {
    "nadir": blend_nadir,
    "last": blend_last,
    "first": blend_first,
    "mean": blend_mean,
}
