"""Blend modes: how overlapping frames fill a mosaic tile.

Strategies as data, like rasterio's ``merge.MERGE_METHODS``: each entry of
:data:`BLEND_METHODS` is a callable applied to one tile for each frame that
touches it, in navigation order::

    method(tile, data, score, window, frame)

``tile`` is a :class:`TileAccumulator`; ``data`` the frame warped onto the
window (rows, cols[, bands]); ``score`` its per-pixel distance from the
frame's principal point (normalised image-plane units, ``inf`` where the frame
does not see the pixel); ``window`` the (row, col) slices of the tile it covers;
``frame`` the frame's position in the survey. A method with a ``split``
attribute (a :class:`BandSplit`) gets ``data`` as ``(image, bands)``: the
compositor splits each frame into frequency bands as it is decoded. Every method keeps
``tile.label``: the position of the frame each pixel was taken from (for
``mean`` and ``multiband``, the nearest-nadir frame), -1 where no frame sees it. The labels
become the GeoPackage's ``seamlines``.
"""

from __future__ import annotations

import numpy as np


class TileAccumulator:
    """Per-tile state shared by the blend modes."""

    def __init__(self, shape, bands: int, dtype, mean: bool = False, taus=None):
        full = shape if bands == 1 else shape + (bands,)
        self.dtype = np.dtype(dtype)
        soft = taus is not None
        self.data = np.zeros(full, dtype=np.float32 if mean or soft else dtype)
        self.best = np.full(shape, np.inf, dtype=np.float32)
        self.count = np.zeros(shape, dtype=np.uint16) if mean else None
        self.label = np.full(shape, -1, dtype=np.int32)
        # multiband: per soft band, the softmin-weighted sum and the weights' sum
        self.taus = tuple(taus) if soft else ()
        self.num = [np.zeros(full, dtype=np.float32) for _ in self.taus]
        self.den = [np.zeros(shape, dtype=np.float32) for _ in self.taus]

    @property
    def valid(self) -> np.ndarray:
        """Pixels seen by at least one frame."""
        return np.isfinite(self.best)

    def result(self) -> np.ndarray:
        """The tile's pixels in the frames' dtype."""
        if self.taus:
            out = self.data
            for num, den in zip(self.num, self.den):
                den = np.maximum(den, np.float32(1e-30))
                out += num / (den[:, :, None] if num.ndim == 3 else den)
            top = float(np.iinfo(self.dtype).max)
            return np.clip(np.rint(out), 0, top).astype(self.dtype)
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


class BandSplit:
    """How the ``multiband`` mode splits a frame into frequency bands, and how wide each band's seam is.

    A frame ``I`` is split by Gaussian blurs ``L_k = G(sigmas[k]) * I`` into a
    high band ``I - L_0``, taken from the nadir frame alone (sharp, no
    ghosting), and soft bands ``L_0 - L_1``, ..., ``L_last``, each blended
    across frames with softmin weights over the nadir score,
    ``w_i = exp(-(s_i - s_min) / tau_k)``. ``tau_k`` is chosen per survey
    (:meth:`taus`) so that band ``k``'s transition across a nadir seam is
    ``widths[k]`` frame pixels wide (10-90 %): the multi-band principle of
    Burt and Adelson (1983), with the pyramid in frame space instead of mosaic
    space, so every mosaic pixel is exact without tile margins.

    Blurred bands are smooth, so they are kept at ``1 / factors[k]`` of the
    frame's size (less memory for the strip's decoded frames) and warped from
    there.
    """

    # Measured on a 60-frame lamp-lit survey of 384 x 256 frames (seam excess against the true albedo):
    # (3, 12) px with seams of (24, 160) px: 0.52 DN; a sharper high band (1 px) whose next band is
    # blended over 8 px, then (48, 240): 0.44 DN with that band at full size, 0.46 DN at half size,
    # which composites 600 LUSTRE-layout frames in 36 s against 48 s (the nadir rule: 20 s).
    def __init__(self, sigmas=(1.0, 3.0, 12.0), widths=(8.0, 48.0, 240.0), factors=(2, 2, 4)):
        self.sigmas, self.widths, self.factors = tuple(sigmas), tuple(widths), tuple(int(f) for f in factors)

    def __repr__(self):
        return f"BandSplit(sigmas={self.sigmas}, widths={self.widths}, factors={self.factors})"

    def split(self, image: np.ndarray) -> list:
        """The blurred frames ``L_k`` (float32, reduced by ``factors[k]``), sharpest first."""
        import cv2

        f = image.astype(np.float32)
        h, w = f.shape[:2]
        out, done, scale = [], 0.0, 1
        for sigma, factor in zip(self.sigmas, self.factors):
            # Each blur continues from the previous, smaller level: Gaussians compose
            # (sigma^2 add up), and a wide blur at full size would cost more than the decoding.
            extra = np.sqrt(max(sigma ** 2 - done ** 2, 0.0)) / scale
            if extra > 0:
                f = cv2.GaussianBlur(f, (0, 0), extra, borderType=cv2.BORDER_REFLECT)
            f = cv2.resize(f, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)
            out.append(f)
            done, scale = sigma, factor
        return out

    def taus(self, camera, centres, neighbours: int = 4) -> tuple:
        """Softmin temperatures, one per soft band, for a survey's camera and camera centres.

        Across the seam between two frames whose centres are ``D`` frame
        pixels apart, the difference of their nadir scores (squared distance
        from the principal point in focal lengths) changes by ``2 D / f^2``
        per frame pixel; a softmin of two goes from 10 % to 90 % over
        ``4.39 tau`` of score difference. ``D`` is the median distance to a
        frame's ``neighbours``-th nearest frame (along and across the track).
        """
        from scipy.spatial import cKDTree

        centres = np.asarray(centres, dtype=np.float64)
        f = float(np.sqrt(camera.fx * camera.fy))
        if len(centres) > 1:
            k = min(int(neighbours), len(centres) - 1)
            dist, _ = cKDTree(centres[:, :2]).query(centres[:, :2], k=k + 1)
            d = dist[:, k] / np.maximum(centres[:, 2], 1e-6) * f  # metres at altitude -> frame pixels
            spacing = float(np.median(d))
        else:
            spacing = 0.0
        spacing = max(spacing, 1.0)
        gradient = 2.0 * spacing / f ** 2
        return tuple(max(w * gradient / 4.39, 1e-9) for w in self.widths)


#: The ``multiband`` mode's split (see :class:`BandSplit`).
MULTIBAND = BandSplit()


#: A soft band skips pixels where a frame's weight is below exp(-CUTOFF) (1e-4 of the nadir frame's:
#: under 0.03 DN on 8-bit frames).
CUTOFF = 9.0


def _box(mask):
    """The (row, col) slices bounding ``mask``'s true pixels, or None."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return None
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def rank_nadir(tile, score, window, frame):
    """The multiband mode's first pass: the nadir rule on scores alone (``tile.best``, ``tile.label``)."""
    best = tile.best[window]
    better = score < best  # strict: on a tie the earlier frame stays
    np.copyto(best, score, where=better)
    tile.label[window][better] = frame


def blend_multiband(tile, data, score, window, frame):
    """Frequency bands blended over seams as wide as their wavelength; the high band from the nadir frame.

    Runs after :func:`rank_nadir` has seen every frame of the tile, so
    ``tile.best`` is each pixel's lowest score and ``tile.label`` its nadir
    frame, and weights need no rescaling. ``data`` warps the frame's bands on
    demand (:class:`lsgis.warp.BandWarp`): only over the part of the window
    where this frame's weight in a band is not negligible.
    """
    best, label = tile.best[window], tile.label[window]
    with np.errstate(invalid="ignore"):
        rise = score - best  # inf where the frame does not see the pixel
    rise[~np.isfinite(score)] = np.inf
    taus = tile.taus
    boxes = [_box(rise < CUTOFF * tau) for tau in taus]
    lows = [None] * len(taus)
    for k, box in enumerate(boxes):
        if box is not None:
            lows[k] = (box, data.low(k, box))

    def low_on(k, box):  # band k's blurred frame on a box inside the one it was warped on
        (r, c), arr = lows[k]
        return arr[box[0].start - r.start:box[0].stop - r.start, box[1].start - c.start:box[1].stop - c.start]

    won = label == frame
    win = _box(won)
    if win is not None:
        high = data.image(win).astype(np.float32) - low_on(0, win)
        sub = tile.data[window][win]
        np.copyto(sub, high, where=_expand(won[win], high))
    for k, box in enumerate(boxes):
        if box is None:
            continue
        band = low_on(k, box).copy() if k + 1 == len(taus) else low_on(k, box) - low_on(k + 1, box)
        weight = rise[box] * np.float32(-1.0 / taus[k])
        np.exp(weight, out=weight)
        tile.den[k][window][box] += weight
        band *= weight[:, :, None] if band.ndim == 3 else weight
        tile.num[k][window][box] += band


blend_multiband.rank = rank_nadir
blend_multiband.split = MULTIBAND


BLEND_METHODS = {
    "multiband": blend_multiband,
    "nadir": blend_nadir,
    "last": blend_last,
    "first": blend_first,
    "mean": blend_mean,
}
