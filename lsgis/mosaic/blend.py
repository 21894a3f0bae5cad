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

import threading

import cv2
import numpy as np


class TileAccumulator:
    """Per-tile state shared by the blend modes."""

    def __init__(self, shape, bands: int, dtype, mean: bool = False, taus=None, grids=None, origin=(0, 0)):
        full = shape if bands == 1 else shape + (bands,)
        self.dtype = np.dtype(dtype)
        soft = taus is not None
        self.full = full
        if soft:  # result() writes the pixels itself; best never leaves the tile: reused, thread by thread
            self.data = None
            self.best = scratch("best", shape, np.float32, np.inf)
        else:
            self.data = np.zeros(full, dtype=np.float32 if mean else dtype)
            self.best = np.full(shape, np.inf, dtype=np.float32)
        self.count = np.zeros(shape, dtype=np.uint16) if mean else None
        self.label = np.full(shape, -1, dtype=np.int32)
        self.highs = []  # multiband: (window, BandWarp, frame) of each nadir frame's part (blend_multiband)
        # multiband: per soft band, the softmin-weighted sum and the weights' sum, on the band's grid
        self.taus = tuple(taus) if soft else ()
        self.row0, self.col0 = origin
        grids = grids or (1,) * len(self.taus)
        self.levels, shared = [], {}
        for g in grids[:len(self.taus)]:
            lv = Level(self, g, bands, shared.get(g))
            shared.setdefault(g, lv)
            self.levels.append(lv)

    @property
    def valid(self) -> np.ndarray:
        """Pixels seen by at least one frame."""
        return np.isfinite(self.best)

    def result(self) -> np.ndarray:
        """The tile's pixels in the frames' dtype."""
        if self.taus:
            # The soft bands summed from the coarsest grid up, as a Laplacian pyramid collapses.
            acc, coarser = None, None
            for lv in reversed(self.levels):
                den = np.maximum(lv.den, np.float32(1e-30))
                band = lv.num / (den[:, :, None] if lv.num.ndim == 3 else den)
                if acc is not None:
                    band += upsample(acc, coarser.row0, coarser.col0, coarser.factor // lv.factor, lv.row0, lv.col0,
                                     *lv.den.shape)
                acc, coarser = band, lv
            # Each pixel: its nadir frame's high band plus the soft sum, I - up(L_0) + up(S), summed as
            # I + up(S - L_0) on the nadir frame's part of the tile: one upsampling per frame, not two,
            # and pixels no frame sees are never written (the soft bands reach a little beyond the frames).
            # In the frames' dtype at once: OpenCV's add rounds and saturates as the float sum's conversion
            # would (unseen pixels stay 0).
            out, q = np.zeros(self.full, self.dtype), coarser.factor
            depth = cv2.CV_8U if self.dtype == np.uint8 else cv2.CV_16U
            for (r, c, rows, cols), data, won in self.highs:
                # the coarse pixels the upsampling reads (the window itself on the full grid)
                if q == 1:
                    (r0, r1), (c0, c1) = (r, r + rows), (c, c + cols)
                else:
                    (r0, r1), (c0, c1) = cover(r, rows, q), cover(c, cols, q)
                soft = acc[r0 - coarser.row0:r1 - coarser.row0, c0 - coarser.col0:c1 - coarser.col0]
                rest = upsample(soft - data.low(0, q, r0, c0, r1 - r0, c1 - c0), r0, c0, q, r, c, rows, cols)
                value = cv2.add(data.image(r, c, rows, cols), rest, dtype=depth)
                sub = out[r - self.row0:r - self.row0 + rows, c - self.col0:c - self.col0 + cols]
                np.copyto(sub, value, where=_expand(won, value))
            return out
        if self.count is None:
            return self.data
        count = np.maximum(self.count, 1).astype(np.float32)
        if self.data.ndim == 3:
            count = count[:, :, None]
        return np.rint(self.data / count).astype(self.dtype)


_SCRATCH = threading.local()


def scratch(name, shape, dtype, fill) -> np.ndarray:
    """An array of this thread's, filled with ``fill``, reused by every tile the thread composites.

    Memory fresh from the system costs a page fault per 4 KiB the first time it
    is written (measured here: ``np.full`` of a 512 x 512 float32 tile took
    0.42 ms fresh, 0.03 ms reused). The caller must be done with it before the
    thread asks for the same ``name`` and shape again (the next tile).
    """
    pool = getattr(_SCRATCH, "pool", None)
    if pool is None or len(pool) > 64:  # tile shapes are few (edge tiles); bound it all the same
        pool = _SCRATCH.pool = {}
    key = (name, tuple(shape), np.dtype(dtype).str)
    arr = pool.get(key)
    if arr is None:
        arr = pool[key] = np.empty(shape, dtype)
    arr.fill(fill)
    return arr


#: Coarse band grids reach this many of their pixels beyond the tile: enough that the pixels the
#: tile's upsampling reads (one beyond it, on each grid) do not depend on where the tile ends.
MARGIN = 4
#: Frames are extended by this many coarse pixels beyond their edge (their nearest score), so that
#: every mosaic pixel a frame sees has its four coarse neighbours seen too.
EXTEND = 2
#: A frame's window on a coarse grid: its pixel window's, this many coarse pixels more each side.
PAD = EXTEND + 2


class Level:
    """A soft band's accumulators on the mosaic grid coarsened by ``factor``: the tile and a margin.

    Pixel ``(r, c)`` of the coarse grid covers full-resolution pixels
    ``factor * r ... factor * r + factor - 1`` (rows; columns alike);
    ``row0, col0`` is the first coarse pixel held. ``scores`` maps each frame to
    ``(slices, score)`` from the ranking pass. Bands on the same grid share
    ``best`` and ``scores`` (those of ``same``, the first band there).
    """

    def __init__(self, tile, factor: int, bands: int, same=None):
        f = self.factor = int(factor)
        rows, cols = tile.best.shape
        m = MARGIN if f > 1 else 0
        self.row0, self.col0 = tile.row0 // f - m, tile.col0 // f - m
        shape = (-(-(tile.row0 + rows) // f) + m - self.row0, -(-(tile.col0 + cols) // f) + m - self.col0)
        level = len(tile.levels)
        self.num = scratch(("num", level), shape if bands == 1 else shape + (bands,), np.float32, 0.0)
        self.den = scratch(("den", level), shape, np.float32, 0.0)
        self.first = same is None
        if not self.first:
            self.best, self.scores = same.best, same.scores
            return
        # coarse grids: unseen is the largest float, not inf, so that score - best is never NaN
        self.best = tile.best if f == 1 else scratch(("best", level), shape, np.float32, np.finfo(np.float32).max)
        self.scores = {}

    def slices(self, bbox, pad: int):
        """The (row, col) slices of this level's arrays within ``pad`` coarse pixels of a
        full-resolution pixel window ``bbox`` = (c0, r0, c1, r1), end-exclusive; None if empty.
        """
        f = self.factor
        c0, r0, c1, r1 = bbox
        rows, cols = self.den.shape
        a0, a1 = max(r0 // f - pad - self.row0, 0), min(-(-r1 // f) + pad - self.row0, rows)
        b0, b1 = max(c0 // f - pad - self.col0, 0), min(-(-c1 // f) + pad - self.col0, cols)
        if a1 <= a0 or b1 <= b0:
            return None
        return slice(a0, a1), slice(b0, b1)


def upsample(coarse: np.ndarray, row0: int, col0: int, q: int, row: int, col: int, rows: int, cols: int) -> np.ndarray:
    """``coarse``, whose first pixel is ``(row0, col0)`` of a grid ``q`` times coarser, bilinear onto
    ``rows x cols`` pixels of the finer grid from its pixel ``(row, col)``.

    Pixel centres are aligned as the grids are (``cv2.resize``'s convention:
    fine ``i`` at coarse ``(i + 0.5) / q - 0.5``), so any window of the finer
    grid gets the same values for the same pixels.
    """
    if q == 1:
        return coarse[row - row0:row - row0 + rows, col - col0:col - col0 + cols]
    (r0, r1), (c0, c1) = cover(row, rows, q), cover(col, cols, q)
    if r0 >= row0 and c0 >= col0 and r1 <= row0 + coarse.shape[0] and c1 <= col0 + coarse.shape[1]:
        # cv2.resize by exactly q has that alignment, and is several times faster than a warp
        part = coarse[r0 - row0:r1 - row0, c0 - col0:c1 - col0]
        fine = cv2.resize(part, ((c1 - c0) * q, (r1 - r0) * q), interpolation=cv2.INTER_LINEAR)
        return fine[row - q * r0:row - q * r0 + rows, col - q * c0:col - q * c0 + cols]
    M = np.array([[1.0 / q, 0.0, (col + 0.5) / q - 0.5 - col0], [0.0, 1.0 / q, (row + 0.5) / q - 0.5 - row0]])
    return cv2.warpAffine(coarse, M, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def cover(start: int, count: int, q: int) -> tuple:
    """The pixels ``(first, stop)`` of a grid ``q`` times coarser that :func:`upsample` reads for
    ``count`` fine pixels from ``start``.
    """
    return (2 * start + 1 - q) // (2 * q), (2 * (start + count - 1) + 1 - q) // (2 * q) + 2


def _extend(score: np.ndarray) -> np.ndarray:
    """A frame's coarse score, ``EXTEND`` pixels beyond its edge (the lowest score nearby)."""
    k = 2 * EXTEND + 1
    grown = cv2.erode(score, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return np.where(np.isfinite(score), score, grown)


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
    there; and soft band ``k`` is blended on the mosaic grid coarsened by
    ``grids[k]`` (each a multiple of the one before), then the bands are summed
    back up from the coarsest, each upsampled (bilinear) onto the next finer
    grid, as a Laplacian pyramid is collapsed. Band ``k`` on its grid is
    ``L_k`` less ``L_{k+1}`` upsampled from band ``k+1``'s grid, so where one
    frame alone is seen the sum is the frame exactly.
    """

    # Measured on a 60-frame lamp-lit survey of 384 x 256 frames (seam excess against the true albedo):
    # (3, 12) px with seams of (24, 160) px: 0.52 DN; a sharper high band (1 px) whose next band is
    # blended over 8 px, then (48, 240): 0.44 DN with that band at full size, 0.46 DN at half size.
    # Soft bands blended on coarse grids instead of the full one, on the 120-frame realistic surveys
    # (flat / 0.3 m / 1 m relief, lamp-corrected): grids (2, 4, 4) 0.33 / 0.38 / 0.42 DN; all on the
    # 4 x 4 grid 0.38 / 0.43 / 0.45 with L0 = G(1 px), 0.34 / 0.40 / 0.46 with G(1.5 px) (G(2 px):
    # 0.34 / 0.42 / 0.48), for a quarter less compositing (docs/imagery.md, "Cost").
    def __init__(self, sigmas=(1.5, 3.0, 12.0), widths=(8.0, 48.0, 240.0), factors=(2, 2, 4), grids=(4, 4, 4)):
        self.sigmas, self.widths, self.factors = tuple(sigmas), tuple(widths), tuple(int(f) for f in factors)
        self.grids = tuple(int(g) for g in grids)
        if len(self.grids) != len(self.sigmas) or self.grids[0] < 1 or any(
                b % a for a, b in zip(self.grids, self.grids[1:])):
            raise ValueError(f"grids {self.grids}: one per band, each a multiple of the one before")

    def __repr__(self):
        return f"BandSplit(sigmas={self.sigmas}, widths={self.widths}, factors={self.factors}, grids={self.grids})"

    def split(self, image: np.ndarray) -> list:
        """The blurred frames ``L_k`` (float32, reduced by ``factors[k]``), sharpest first."""
        f = image.astype(np.float32)
        h, w = f.shape[:2]
        out, done, scale = [], 0.0, 1
        for sigma, factor in zip(self.sigmas, self.factors):
            # Reduced first (an area average), then blurred at the smaller size: each blur continues
            # from the previous level (Gaussians compose, sigma^2 add up), and even the first blur
            # at full size would cost as much as the rest of the split.
            if factor != scale:
                f = cv2.resize(f, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)
                scale = factor
            extra = np.sqrt(max(sigma ** 2 - done ** 2, 0.0)) / scale
            if extra > 0:
                f = cv2.GaussianBlur(f, (0, 0), extra, borderType=cv2.BORDER_REFLECT)
            out.append(f)
            done = sigma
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
        centres = np.asarray(centres, dtype=np.float64)
        f = float(np.sqrt(camera.fx * camera.fy))
        if len(centres) > 1:
            k = min(int(neighbours), len(centres) - 1)
            which = _spread(len(centres), TAU_QUERIES)
            dist = _kth_distance(centres[which, :2], centres[:, :2], k)
            d = dist / np.maximum(centres[which, 2], 1e-6) * f  # metres at altitude -> frame pixels
            spacing = float(np.median(d))
        else:
            spacing = 0.0
        spacing = max(spacing, 1.0)
        gradient = 2.0 * spacing / f ** 2
        return tuple(max(w * gradient / 4.39, 1e-9) for w in self.widths)


#: :meth:`BandSplit.taus` takes the median spacing over at most this many frames, evenly spread
#: along the survey (all of them up to this size).
TAU_QUERIES = 256


def _spread(n: int, most: int) -> np.ndarray:
    """Up to ``most`` positions evenly spread over ``range(n)``."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).astype(np.int64))


def _kth_distance(queries: np.ndarray, points: np.ndarray, k: int, chunk: int = 64) -> np.ndarray:
    """Distance from each query to its ``k``-th nearest point, the query itself (when among
    ``points``) counting as the 0th. Exact, by brute force in chunks: a KD-tree's library
    (``scipy.spatial``) takes longer to import than this takes on 20,000 frames.
    """
    out = np.empty(len(queries))
    for s in range(0, len(queries), chunk):
        q = queries[s:s + chunk]
        d2 = (q[:, None, 0] - points[None, :, 0]) ** 2 + (q[:, None, 1] - points[None, :, 1]) ** 2
        out[s:s + chunk] = np.sqrt(np.partition(d2, k, axis=1)[:, k])
    return out


#: The ``multiband`` mode's split (see :class:`BandSplit`).
MULTIBAND = BandSplit()


#: A soft band skips pixels where a frame's weight is below exp(-CUTOFF) (1e-4 of the nadir frame's:
#: under 0.03 DN on 8-bit frames).
CUTOFF = 9.0


def _box(mask):
    """The (row, col) slices bounding ``mask``'s true pixels, or None."""
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))  # one pass, in C
    if not w:
        return None
    return slice(y, y + h), slice(x, x + w)


def rank_nadir(tile, score, window, frame, data=None):
    """The multiband mode's first pass: the nadir rule on scores alone (``tile.best``, ``tile.label``).

    With ``data`` (a :class:`lsgis.mosaic.warp.BandWarp`), also the lowest score of
    each coarse band grid, and each frame's score there. ``score`` is None for a
    frame that only reaches a coarse grid's margin.
    """
    if score is not None:
        best = tile.best[window]
        better = score < best  # strict: on a tie the earlier frame stays
        np.copyto(best, score, where=better)
        np.copyto(tile.label[window], frame, where=better)
    if data is None:
        return
    for lv in tile.levels:
        if not lv.first:  # its grid's scores are the band before's
            continue
        if lv.factor == 1:
            if score is not None:
                lv.scores[frame] = (window, score)
            continue
        box = lv.slices(data.bbox, PAD)
        if box is None:
            continue
        r, c = lv.row0 + box[0].start, lv.col0 + box[1].start
        s = data.score(lv.factor, r, c, box[0].stop - box[0].start, box[1].stop - box[1].start)
        np.minimum(lv.best[box], s, out=lv.best[box])
        lv.scores[frame] = (box, s)


def blend_multiband(tile, data, score, window, frame):
    """Frequency bands blended over seams as wide as their wavelength; the high band from the nadir frame.

    Runs after :func:`rank_nadir` has seen every frame of the tile, so each
    grid's ``best`` is its pixels' lowest score and ``tile.label`` their nadir
    frame, and weights need no rescaling. ``data`` warps the frame's bands on
    demand (:class:`lsgis.mosaic.warp.BandWarp`): only over the part of each band's grid
    where this frame's weight is not negligible.
    """
    levels, n = tile.levels, len(tile.levels)
    # Where each band is not negligible (a box on its grid, global pixels), and so where each
    # blurred frame is wanted: L_k on band k's box, and upsampled onto band k-1's.
    rises, boxes = {}, [None] * n
    for k, (lv, tau) in enumerate(zip(levels, tile.taus)):
        got = lv.scores.get(frame)
        if got is None:
            continue
        box, s = got
        rise = rises.get(lv.factor)
        if rise is None:
            with np.errstate(invalid="ignore", over="ignore"):
                rise = rises[lv.factor] = s - lv.best[box]  # inf where the frame does not see the pixel
            if lv.factor == 1:  # the full grid's best is inf where unseen
                rise[~np.isfinite(s)] = np.inf
        sub = _box(rise < CUTOFF * tau)
        if sub is not None:
            boxes[k] = (box, sub, lv.row0 + box[0].start + sub[0].start, lv.col0 + box[1].start + sub[1].start,
                        sub[0].stop - sub[0].start, sub[1].stop - sub[1].start)
    win = won = None
    if score is not None:
        mine = tile.label[window] == frame
        box = _box(mine)
        if box is not None:
            won = mine[box]  # where this frame is the nadir one, on its bounding box
            win = (tile.row0 + window[0].start + box[0].start, tile.col0 + window[1].start + box[1].start,
                   box[0].stop - box[0].start, box[1].stop - box[1].start)
    if data.coarse is None or any(lv.factor == 1 for lv in levels):  # else the warps are all made already
        for k, got in enumerate(boxes):
            if got is not None:
                data.want(k, levels[k].factor, *got[2:])
                if k + 1 < n:
                    data.want(k + 1, levels[k + 1].factor, *got[2:], fine=levels[k].factor)
        if win is not None:
            data.want(0, levels[0].factor, *win, fine=1)
    for k, got in enumerate(boxes):
        if got is None:
            continue
        box, sub, r, c, rows, cols = got
        lv = levels[k]
        band = data.low(k, lv.factor, r, c, rows, cols)
        if k + 1 < n:
            band = band - data.upsampled(k + 1, levels[k + 1], lv.factor, r, c, rows, cols)
        weight = rises[lv.factor][sub] * np.float32(-1.0 / tile.taus[k])
        np.exp(weight, out=weight)
        lv.den[box][sub] += weight
        lv.num[box][sub] += band * (weight[:, :, None] if band.ndim == 3 else weight)  # band may be a cached warp
    if win is not None:  # the high band, where this frame is the nadir one: added once the soft sum is known
        tile.highs.append((win, data, won))


blend_multiband.rank = rank_nadir
blend_multiband.split = MULTIBAND


BLEND_METHODS = {
    "multiband": blend_multiband,
    "nadir": blend_nadir,
    "last": blend_last,
    "first": blend_first,
    "mean": blend_mean,
}


#: A mosaic's default blend mode (``lsgis cog``).
DEFAULT_BLEND = "multiband"
