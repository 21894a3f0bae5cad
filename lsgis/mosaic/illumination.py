"""Illumination corrections applied to each frame as it is decoded.

Three corrections, each optional, always applied in this order:

1. **Vignetting** (``vignetting``): artificial light and the lens darken the
   frame edges the same way in every frame. The survey's *median frame* (the
   per-pixel median of a sample of frames: the seafloor's texture averages
   out, the fall-off stays), smoothed and normalised to mean 1, is the flat
   field each frame is divided by.
2. **CLAHE** (``clahe``): contrast-limited adaptive histogram equalisation
   (``cv2.createCLAHE``), as the seed's LUSTRE'96 frames were equalised
   (Escartín et al. 2008, section 2, after Zuiderveld 1994).
3. **Gain normalisation** (``gain``): one gain per frame so overlapping frames
   agree. For every overlapping pair, the ratio of their mean brightness over
   the overlap (sampled on a coarse map grid through the homographies) is one
   equation ``log g_i - log g_j = log(m_i / m_j)``; the log-gains are solved by
   least squares (``scipy.sparse.linalg.lsqr``) with a prior pulling their mean
   to 0, so the mosaic keeps the survey's overall brightness. The gains are
   estimated on the frames as steps 1-2 leave them, so they fix what is left.

The default lamp correction (:func:`fit_lamp`, :class:`LampModel`) replaces
all three: a flat field and a backscatter veil per altitude bin and gains per
colour channel, fitted together to the frames' overlaps.

:func:`plan_illumination` estimates what is needed once per survey;
:meth:`Illumination.apply` corrects one decoded frame (before undistortion,
where vignetting lives). The mosaic pipeline calls it in ``_FrameCache._load``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import math
import os
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, identity
from scipy.sparse.linalg import factorized

from lsgis.errors import ImageError, OptionError
from lsgis.io.images import jpeg_chroma_subsampled, read_frame
from lsgis.mosaic.warp import FrameWarper


@dataclass
class Illumination:
    """Per-survey illumination corrections; :meth:`apply` corrects one frame.

    Attributes
    ----------
    clahe : bool
        Equalise each frame with CLAHE (``clip_limit``, ``tile_grid``).
    flat : ndarray or None
        Flat field (rows, cols) or (rows, cols, bands), mean 1 per band: frames are divided by it.
    gains : ndarray or None
        One gain per survey position, or (positions, bands) one per colour
        channel: frames are divided by it.
    lamp : LampModel or None
        The survey's lamp fall-off, a flat field that changes with altitude:
        frames are divided by the flat field at their altitude.
    """

    clahe: bool = False
    clip_limit: float = 2.0
    tile_grid: tuple = (8, 8)
    flat: np.ndarray | None = None
    gains: np.ndarray | None = None
    lamp: "LampModel | None" = None

    @property
    def active(self) -> bool:
        """Whether :meth:`apply` changes anything."""
        return self.clahe or self.flat is not None or self.gains is not None or self.lamp is not None

    def apply(self, image: np.ndarray, position: int) -> np.ndarray:
        """The corrected frame, same shape and dtype as ``image``.

        Parameters
        ----------
        image : ndarray
            A decoded frame (:func:`lsgis.io.images.read_frame`), before undistortion.
        position : int
            The frame's position in the survey the corrections were planned for.
        """
        return self._correct(image, position, gain=True)

    def _correct(self, image, position, gain=True):
        if not self.active:
            return image
        dtype = image.dtype
        if self.lamp is not None and not (self.clahe or self.flat is not None or (gain and self.gains is not None)):
            scale = self.lamp.uniform_scale(position, image.shape) if dtype == np.uint8 else None
            if scale is not None:
                # A flat field without shape or veil is one factor per band: a table of the 256 values,
                # made by the same OpenCV multiply as the maps' path below (0.05 ms a frame against 0.6).
                levels = np.broadcast_to(np.arange(256, dtype=np.uint8).reshape(1, 256, 1),
                                         (1, 256, len(scale))).copy()
                lut = cv2.multiply(levels, np.broadcast_to(scale, levels.shape).copy(),
                                   dtype=cv2.CV_8U).reshape(levels.shape)
                if np.array_equal(lut, levels):
                    return image  # evenly lit frames, one gain: nothing to correct
                return cv2.LUT(image, lut if image.ndim == 3 else lut[:, :, 0])
            maps = self.lamp.affine(position, image.shape)
            if maps is not None:
                # The lamp correction alone is ``frame * scale - offset``: two OpenCV passes, the second
                # rounding and saturating into the frame's dtype (4x the float pipeline below).
                scale, offset = maps
                depth = cv2.CV_8U if dtype == np.uint8 else cv2.CV_16U
                if offset is None:  # no veil: one pass
                    return cv2.multiply(image, scale, dtype=depth)
                return cv2.subtract(cv2.multiply(image, scale, dtype=cv2.CV_32F), offset, dtype=depth)
        top = float(np.iinfo(dtype).max)
        f = image.astype(np.float32)
        if self.flat is not None:
            f /= self.flat
        if self.lamp is not None:
            f = self.lamp.correct(f, position)
        if self.clahe:
            f = _clahe(f, dtype, top, self.clip_limit, self.tile_grid)
        if gain and self.gains is not None:
            f /= np.asarray(self.gains[position], dtype=np.float32)
        return np.clip(np.rint(f), 0, top).astype(dtype)


#: Correction schemes of :func:`plan_correction` (``build_mosaic(correction=...)``).
CORRECTIONS = ("lamp", "none")
#: The default correction of a mosaic (``lsgis cog``).
DEFAULT_CORRECTION = "lamp"

#: The lamp flat field never divides a pixel by less than this (mean 1): a
#: corner the lamps hardly reach is left darker rather than amplified into noise.
LAMP_FLOOR = 0.2


@dataclass
class LampModel:
    """A flat field (lamps, lens, water) and a veil that change with the camera's altitude.

    Each altitude bin has a flat field and a veil, smooth surfaces
    (:func:`_poly_terms`' 8 terms per colour channel); a frame's are the linear
    interpolation of the coefficients at its altitude (constant beyond the
    outermost bins). A frame is corrected as ``(frame / gain - veil) / flat``.

    Attributes
    ----------
    altitudes : ndarray (bins,)
        Median camera height of each bin, m, ascending.
    coefs : ndarray (bins, 8, bands)
        Flat-field surface coefficients of each bin (see :func:`_poly_terms`).
    frame_altitudes : ndarray (frames,)
        Camera height of each survey position, m.
    size : (width, height)
        Frame size the surfaces are evaluated at.
    floor : float
        The flat field never divides by less than this.
    veils : ndarray (bins, 8, bands) or None
        Veil (backscatter) surface coefficients, in the units of ``frame / gain``.
    gains : ndarray (frames, bands) or None
        Each frame's exposure gain per colour channel. With gains (a model
        fitted by :func:`fit_lamp`) the flat field is used as fitted; without
        (:func:`estimate_lamp`), each frame's is rescaled to mean 1.
    chroma : float
        Luma-guided chroma (:func:`luma_guided_chroma`) at this scale, pixels,
        for JPEG frames whose chroma is subsampled; 0: off.
    """

    altitudes: np.ndarray
    coefs: np.ndarray
    frame_altitudes: np.ndarray
    size: tuple
    floor: float = LAMP_FLOOR
    veils: np.ndarray | None = None
    gains: np.ndarray | None = None
    chroma: float = 0.0

    def coefficients(self, altitude: float, coefs=None) -> np.ndarray:
        """Surface coefficients (8, bands) at ``altitude``, m (of ``coefs``, default the flat fields')."""
        coefs = self.coefs if coefs is None else coefs
        w = _bin_weights(np.array([float(altitude)]), self.altitudes)[0]
        return np.tensordot(w, coefs, axes=1)

    def correct(self, f: np.ndarray, position: int) -> np.ndarray:
        """``(f / gain - veil) / flat`` for a float32 frame of survey position ``position``."""
        if self.gains is not None:
            g = np.asarray(self.gains[position], dtype=np.float32)
            f = f / (g if f.ndim == 3 else g.mean())
        if self.veils is not None:
            f = f - self._surface(position, f.shape, self.veils)
            if self.gains is None:  # the dark-object veil of estimate_lamp(veil=True)
                f = np.maximum(f, 0)
        if self.chroma > 0 and f.ndim == 3 and f.shape[2] == 3:
            f = luma_guided_chroma(f, self.chroma)
        return f / self.flat(position, f.shape)

    def _affine_applies(self, shape) -> bool:
        """Whether :meth:`correct` is ``frame * scale - offset`` for frames of this shape: it is not without
        gains, with luma-guided chroma on colour, or on a frame of other bands than the model's (the
        compositor rejects that one, named).
        """
        colour = len(shape) == 3 and shape[2] == 3
        if self.gains is None or (self.chroma > 0 and colour):
            return False
        return not (len(shape) == 3 and shape[2] != self.coefs.shape[-1])

    def uniform_scale(self, position: int, shape):
        """The factor per band (float32) that :meth:`correct` multiplies a frame by when the flat field
        has no shape and there is no veil (evenly lit surveys); None otherwise, or where
        :meth:`affine` is None.
        """
        factors = self._uniform_factors if self._affine_applies(shape) else None
        if factors is None:
            return None
        return factors[1][position:position + 1] if len(shape) == 2 else factors[0][position]

    @functools.cached_property
    def _uniform_factors(self):
        """:meth:`uniform_scale` of every frame at once, ``(per band (frames, bands), grey (frames,))``, or
        None: made once per model (per frame it was 1.5 % of a LUSTRE-scale mosaic's compositing).
        """
        if self.gains is None or np.any(self.coefs[:, 1:, :]) or (self.veils is not None and np.any(self.veils)):
            return None
        # the constant term of each bin's surface (_poly_terms' first is 1), interpolated at each altitude
        w = _bin_weights(np.asarray(self.frame_altitudes, np.float64), self.altitudes)
        flat = np.maximum((w @ self.coefs[:, 0, :]).astype(np.float32), np.float32(self.floor))
        g = np.asarray(self.gains, dtype=np.float32)
        # a grey frame of a colour model: the bands' mean gain and flat field, as correct() does
        return (np.float32(1.0) / (g * flat)).astype(np.float32), \
            (np.float32(1.0) / (g.mean(axis=1) * flat.mean(axis=1))).astype(np.float32)

    def affine(self, position: int, shape):
        """``(scale, offset)``, float32 arrays shaped like the frame, with :meth:`correct` equal to
        ``frame * scale - offset`` (``offset`` None: no veil); None where it is not that (no gains;
        luma-guided chroma).

        Both are formed on the surfaces' coarse grid and resized once each, so
        they are the surfaces' ratios interpolated, where :meth:`correct`
        interpolates the surfaces and divides (the same to well under 0.1 DN:
        the surfaces are 8-term polynomials over the frame).
        """
        if not self._affine_applies(shape):
            return None
        g = np.asarray(self.gains[position], dtype=np.float32)
        flat = np.maximum(self._small(position, self.coefs), np.float32(self.floor))
        if len(shape) == 2:
            g, flat = g.mean(), flat.mean(axis=2)  # a grey frame of a colour model: as correct() does
        scale = 1.0 / (g * flat)
        offset = None
        if self.veils is not None and np.any(self.veils):  # fit_lamp keeps no veil where none helped
            veil = self._small(position, self.veils)
            offset = (veil if len(shape) == 3 else veil.mean(axis=2)) / flat
        size = (shape[1], shape[0])
        scale = cv2.resize(scale, size, interpolation=cv2.INTER_LINEAR)
        offset = None if offset is None else cv2.resize(offset, size, interpolation=cv2.INTER_LINEAR)
        if len(shape) == 3 and scale.ndim == 2:  # one band: cv2.resize drops the axis
            scale, offset = scale[:, :, None], None if offset is None else offset[:, :, None]
        return scale, offset

    def _small(self, position, coefs):
        """A surface of ``coefs`` at survey position ``position``, (sh, sw, bands) float32 on the coarse grid."""
        W, H = self.size
        # Evaluated on a coarse grid and resized: the surface is smooth, and
        # 8 terms at every pixel of every frame would cost more than the frame's decoding.
        sw = min(W, 96)
        sh = max(2, int(round(H * sw / W)))
        coef = self.coefficients(float(self.frame_altitudes[position]), coefs)
        return (_surface_terms(sw, sh) @ coef).astype(np.float32)

    def _surface(self, position, shape, coefs, normalise=False):
        small = self._small(position, coefs)
        if normalise:
            small /= small.reshape(-1, small.shape[-1]).mean(0)
        full = cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
        if full.ndim == 2 and small.ndim == 3:
            full = full[:, :, None]
        if len(shape) == 2:
            return full.mean(axis=2) if full.ndim == 3 else full
        return full

    def flat(self, position: int, shape) -> np.ndarray:
        """The flat field of survey position ``position``, shaped like the frame (at least ``floor``)."""
        full = self._surface(position, shape, self.coefs, normalise=self.gains is None)
        return np.maximum(full, np.float32(self.floor))


#: Luminance weights of JPEG's YCbCr (ITU-R BT.601), for RGB.
JPEG_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)

#: Scale of :func:`luma_guided_chroma` in the lamp correction, pixels (Gaussian sigma).
CHROMA_SIGMA = 3.0


def luma_guided_chroma(f: np.ndarray, sigma: float = CHROMA_SIGMA) -> np.ndarray:
    """Each colour channel's detail finer than ``sigma`` taken from the luminance, in proportion.

    A JPEG with subsampled chroma (4:2:0, the usual) stores colour at half
    resolution; the decoder adds the full-resolution luminance's detail to
    every channel alike (``R = Y + 1.402 Cr``), so a dim channel (red, under
    water) gets the bright ones' detail: three times its own on a survey
    where the water leaves red a quarter of green. The seafloor's fine detail
    is mostly a change of reflectance, the same ratio in every channel, so
    each channel is rebuilt as its smooth part times the luminance's relative
    detail: ``c' = G(c) * Y / G(Y)``, ``G`` a Gaussian of ``sigma`` pixels.
    ``f`` must be free of additive light (the veil), which has no such ratio.

    Parameters
    ----------
    f : float32 ndarray (rows, cols, 3), RGB

    Returns
    -------
    float32 ndarray like ``f``; where the smoothed luminance is under 1 DN, ``f`` unchanged.
    """
    y = f @ JPEG_LUMA
    ylo = cv2.GaussianBlur(y, (0, 0), sigma)
    lo = cv2.GaussianBlur(f, (0, 0), sigma)
    ok = ylo >= 1.0
    ratio = np.where(ok, y / np.where(ok, ylo, 1.0), 1.0).astype(np.float32)
    return np.where(ok[:, :, None], lo * ratio[:, :, None], f)


def _clahe(f, dtype, top, clip_limit, tile_grid):
    """CLAHE on the luminance (colour: RGB scaled by the luminance ratio, so hues keep)."""
    op = cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=tuple(int(v) for v in tile_grid))
    lum = f if f.ndim == 2 else f.mean(axis=2)
    lum_int = np.clip(np.rint(lum), 0, top).astype(dtype)
    eq = op.apply(lum_int).astype(np.float32)
    if f.ndim == 2:
        return eq
    return f * (eq / np.maximum(lum, 1e-3))[:, :, None]


def _luminance(f):
    return f if f.ndim == 2 else f.mean(axis=2)


def _positions(n, sample):
    return np.unique(np.rint(np.linspace(0, n - 1, min(int(sample), n))).astype(int))


def _area_edges(n: int, m: int):
    """Where ``m`` equal cells over ``n`` pixels begin and end: the pixel index and fraction of each edge."""
    e = np.arange(m + 1) * (n / m)
    i = np.minimum(np.floor(e).astype(np.int64), n - 1)
    return i, (e - i)


def area_average(image: np.ndarray, size) -> np.ndarray:
    """``image`` reduced to ``size`` = (width, height) by area averaging, float32 (rows, cols[, bands]).

    What ``cv2.resize(image.astype(np.float32), size, interpolation=cv2.INTER_AREA)``
    gives, four times faster on a frame reduced to a few dozen pixels
    across (OpenCV's area resampling by a non-integer factor visits every
    source pixel once per output pixel it touches: 1.4 ms a 576 x 384 frame
    here): the integral image, read at each cell's fractional edges
    (the integral of pixels constant over their squares is linear between
    pixel corners), so every cell is the exact mean of what it covers.
    Enlarging falls back to OpenCV (bilinear).
    """
    w, h = int(size[0]), int(size[1])
    rows, cols = image.shape[:2]
    if w > cols or h > rows or w < 1 or h < 1:
        return cv2.resize(image.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    # integer sums are exact and twice as fast, while they cannot overflow
    exact = image.dtype == np.uint8 and rows * cols < (1 << 31) // 255
    S = cv2.integral(image, sdepth=cv2.CV_32S if exact else cv2.CV_64F)
    S = S.reshape(S.shape[0], S.shape[1], -1)
    ix, fx = _area_edges(cols, w)
    iy, fy = _area_edges(rows, h)
    Sx = np.take(S, ix, axis=1) * (1 - fx)[None, :, None] + np.take(S, ix + 1, axis=1) * fx[None, :, None]
    Sxy = Sx[iy] * (1 - fy)[:, None, None] + Sx[iy + 1] * fy[:, None, None]
    out = (np.diff(np.diff(Sxy, axis=0), axis=1) * (w * h / (rows * cols))).astype(np.float32)
    return out[:, :, 0] if image.ndim == 2 else out


def _read(survey, i, skip):
    nav = survey.nav
    try:
        return read_frame(nav.paths[i], survey.camera, where=nav.location(i, "image"))
    except ImageError:
        if not skip:
            raise
        return None  # the compositor lists it as a bad frame when it meets it


def _lamp_size(camera, size):
    """(width, height) the lamp estimate reduces frames to: ``size`` pixels across."""
    W, H = camera.size
    sw = max(4, min(W, int(size)))
    return sw, max(4, int(round(H * sw / W)))


def estimate_vignetting(survey, sample: int = 200, size: int = 64, workers=None, skip_bad_frames=False,
                        progress=None) -> np.ndarray:
    """The survey's flat field: median of a sample of frames, smoothed, mean 1.

    Frames are reduced to ``size`` pixels across first: the fall-off is
    smooth, and 200 full frames would not fit a small machine's memory. The
    median is smoothed by a fitted surface (:func:`_smooth_surface`).

    Returns
    -------
    float32 ndarray (rows, cols[, bands]) at the frames' size, mean 1 per band.
    """
    cam = survey.camera
    W, H = cam.size
    sw = max(4, min(W, int(size)))
    sh = max(4, int(round(H * sw / W)))
    positions = _positions(len(survey), sample)

    def load(i):
        image = _read(survey, int(i), skip_bad_frames)
        if image is None:
            return None
        small = area_average(image, (sw, sh))
        # Each frame relative to its own mean: frames of a brighter patch or
        # with a stronger strobe then vote for the shape of the fall-off only.
        mean = small.reshape(-1, small.shape[2]).mean(0) if small.ndim == 3 else small.mean()
        return small / np.maximum(mean, 1e-6)

    small = []
    with concurrent.futures.ThreadPoolExecutor(workers or os.cpu_count() or 1) as pool:
        for n, s in enumerate(pool.map(load, positions), start=1):
            if s is not None:
                small.append(s)
            if progress is not None:
                progress(n / len(positions), f"vignetting: median of {n}/{len(positions)} frames")
    if not small:
        raise ImageError(survey.nav.source, "vignetting: no frame could be read")
    median = np.median(np.stack(small), axis=0).astype(np.float64)
    flat = _smooth_surface(median, W, H)
    mean = flat.reshape(-1, flat.shape[2]).mean(0) if flat.ndim == 3 else flat.mean()
    if np.any(np.asarray(mean) <= 0):
        raise ImageError(survey.nav.source, "vignetting: the median frame is black")
    flat = flat / mean
    # A corner that is almost black in every frame must not be amplified into noise.
    return np.maximum(flat, 0.05).astype(np.float32)


class _Kinds:
    """Frames must all have the first frame's bands (and dtype): as the compositor checks."""

    def __init__(self, survey, skip):
        self.survey, self.skip, self.first = survey, skip, None

    def fits(self, i, bands, dtype=None) -> bool:
        kind = (int(bands), None if dtype is None else np.dtype(dtype))
        if self.first is None:
            self.first = kind
            return True
        if kind[0] == self.first[0] and (kind[1] is None or self.first[1] is None or kind[1] == self.first[1]):
            return True
        if self.skip:
            return False  # the compositor lists it as a bad frame when it meets it
        nav = self.survey.nav
        first_dtype = self.first[1] if self.first[1] is not None else kind[1]
        raise ImageError(nav.source, f"image {nav.paths[i]}: {kind[0]} band(s) of {kind[1] or first_dtype}, "
                         f"the survey's first frame has {self.first[0]} of {first_dtype}",
                         line=int(nav.lines[i]), field="image")


def estimate_lamp(survey, sample: int = 240, size: int = 64, max_bins: int = 4, per_bin: int = 15, workers=None,
                  skip_bad_frames=False, progress=None, veil: bool = False, veil_percentile: float = 2.0) -> LampModel:
    """The survey's lamp fall-off: a flat field per altitude bin, fitted across the survey.

    Lamps beside the camera light the seafloor less evenly the lower the
    vehicle flies (the lamps' beams overlap less, the angle to the seafloor
    grows), and water attenuates the far corners more the higher it flies,
    so one flat field for the whole survey is wrong at both ends of its
    altitude range. A sample of frames (evenly through the survey) is
    reduced to ``size`` pixels across, each divided by its own mean per
    channel (so a bright patch or a stronger exposure votes for the shape
    only), and binned by altitude into quantile bins of at least ``per_bin``
    frames (at most ``max_bins``; one bin when the altitude varies by less
    than 5 %). Each bin's per-pixel median is fitted by a smooth surface.

    Returns
    -------
    LampModel

    Raises
    ------
    ImageError
        No frame of the sample could be read.
    """
    cam = survey.camera
    W, H = cam.size
    sw, sh = _lamp_size(cam, size)
    positions = _positions(len(survey), sample)
    heights = np.asarray(survey.centres[:, 2], dtype=np.float64)

    def load(i):
        image = _read(survey, int(i), skip_bad_frames)
        if image is None:
            return None
        small = area_average(image, (sw, sh))
        return (small if small.ndim == 3 else small[:, :, None]), image.dtype

    small, alts, kinds = [], [], _Kinds(survey, skip_bad_frames)
    with concurrent.futures.ThreadPoolExecutor(workers or os.cpu_count() or 1) as pool:
        for n, (i, s) in enumerate(zip(positions, pool.map(load, positions)), start=1):
            if s is not None and kinds.fits(i, s[0].shape[2], s[1]):
                small.append(s[0])
                alts.append(heights[i])
            if progress is not None and (n % 20 == 0 or n == len(positions)):
                progress(n / len(positions), f"lamp fall-off: {n}/{len(positions)} frames")
    if not small:
        raise ImageError(survey.nav.source, "lamp fall-off: no frame could be read")
    small, alts = np.stack(small), np.asarray(alts)
    which, nbins = _altitude_bins(alts, max_bins, per_bin)
    centres, coefs = [], []
    veils = []
    for b in range(nbins):
        members = which == b
        if not members.any():
            continue
        frames = small[members].astype(np.float64)
        # The veil (light scattered back by the water, added to every pixel): the darkest
        # seafloor is close to black, so what a pixel never drops below is mostly veil.
        if veil:
            dark = np.percentile(frames, veil_percentile, axis=0)
            veil_coef = _surface_coefficients(dark)
            frames = frames - _evaluate_surface(veil_coef, sw, sh)
        else:
            veil_coef = np.zeros((8, frames.shape[-1]))
        means = frames.reshape(len(frames), -1, frames.shape[-1]).mean(1)
        median = np.median(frames / np.maximum(means, 1e-6)[:, None, None, :], axis=0)
        coefs.append(_surface_coefficients(median))
        veils.append(veil_coef)
        centres.append(float(np.median(alts[members])))
    order = np.argsort(centres)
    return LampModel(np.asarray(centres)[order], np.stack(coefs)[order].astype(np.float64), heights.copy(), (W, H),
                     veils=np.stack(veils)[order].astype(np.float64))


def _solve_normal(X, y):
    """Least squares by the normal equations (a few dozen columns, many rows: far cheaper than an SVD)."""
    XtX = X.T @ X
    XtX[np.diag_indices_from(XtX)] += 1e-9 * float(np.trace(XtX)) / len(XtX)
    return np.linalg.solve(XtX, X.T @ y)


def _bin_weights(altitudes, centres) -> np.ndarray:
    """(frames, bins) weights of linear interpolation between bin centres at each altitude (constant beyond)."""
    altitudes, centres = np.asarray(altitudes, np.float64), np.asarray(centres, np.float64)
    w = np.zeros((len(altitudes), len(centres)))
    if len(centres) == 1:
        w[:] = 1.0
        return w
    k = np.clip(np.searchsorted(centres, altitudes) - 1, 0, len(centres) - 2)
    t = np.clip((altitudes - centres[k]) / np.maximum(centres[k + 1] - centres[k], 1e-9), 0.0, 1.0)
    rows = np.arange(len(altitudes))
    w[rows, k] = 1 - t
    w[rows, k + 1] += t
    return w


def _altitude_bins(alts, max_bins, per_bin) -> tuple:
    """``(which, bins)``: each altitude's quantile bin, bins of at least ``per_bin`` frames, at most ``max_bins``.

    One bin when the altitude varies by less than 5 %.
    """
    nbins = int(np.clip(len(alts) // max(1, int(per_bin)), 1, max(1, int(max_bins))))
    if np.ptp(alts) < 0.05 * max(float(np.median(alts)), 1e-9):
        nbins = 1
    edges = np.quantile(alts, np.linspace(0, 1, nbins + 1))
    return np.clip(np.searchsorted(edges, alts, side="right") - 1, 0, nbins - 1), nbins


#: A pull of the mean veil toward 0 (:func:`fit_lamp`), relative to the flat field's variance
#: across the frame: it decides the veil where the flat field is itself flat, and hardly elsewhere.
VEIL_PRIOR = 1e-3

#: The flat field's shape, and the veil, are kept only when each lowers the overlaps' residual
#: by this fraction (:func:`fit_lamp`): they also fit noise and texture that a few frames'
#: overlaps do not average out.
VEIL_GAIN = 0.02
#: Per-frame gains are kept only when they lower the overlaps' mean squared residual by more
#: than this many times what fitting noise alone would (a share of 1 / samples per gain):
#: otherwise the survey keeps one gain (:meth:`_LampFit.finish`).
GAIN_EVIDENCE = 4.0

#: Samples the surfaces' coefficients are fitted to, at most (evenly through the survey).
SURFACE_SAMPLES = 40000

#: Map cells the light is fitted on, at most (evenly through the survey; the gains use them all).
FIT_CELLS = 4000

#: Huber's threshold in robust standard deviations of the overlaps' residual (0: plain least squares).
ROBUST = 2.0


def fit_lamp(point, frame, value, u, v, heights, size, max_bins: int = 4, per_bin: int = 15,
             iterations: int = 12, inner: int = 15, chroma: float = 0.0, floor: float = LAMP_FLOOR,
             veil: bool | None = None) -> LampModel:
    """Flat field, veil and exposure gains fitted jointly to the frames' overlaps.

    A map cell seen by frames ``i`` and ``j`` at image positions ``p_i`` and
    ``p_j`` (:func:`overlap_samples` with ``positions``) is one seafloor
    albedo ``A`` seen through two positions of the light: per colour channel,
    ``value = e_i * (F(p_i, alt_i) * A + V(p_i, alt_i))``, with ``e_i`` the
    frame's exposure gain, ``F`` the flat field (lamps, water, lens) and ``V``
    the veil (light the water scatters back, added to every pixel), both
    smooth surfaces per altitude bin as in :class:`LampModel`. Texture is in
    ``A`` (it moves across the frame with the map), light in ``F`` and ``V``
    (they stay put in the frame), so a sand patch is not taken for fall-off.

    Solved per channel by alternating least squares: cells' albedos and
    frames' gains in closed form (``inner`` sweeps), then the surfaces'
    coefficients by linear least squares, ``iterations`` times, starting
    from each bin's mean relative brightness (the median frame's estimate)
    and no veil. Overlaps leave three things free, fixed after every
    iteration: the scale of ``F`` (mean 1 over the frame and the bins), of
    the gains (geometric mean 1), and an offset ``b``: ``(A + b, V - b F)``
    fits as well as ``(A, V)``. ``b`` is chosen so that the veil is as flat
    across the frame as it can be (light scattered all along each ray varies
    less across the frame than the lamps' spots on the seafloor), with a
    pull of :data:`VEIL_PRIOR` toward no veil when the flat field is itself
    flat. On the synthetic surveys, whose veil is brighter where the beams
    are, this recovers about three quarters of the veil.

    Parameters
    ----------
    point, frame, value, u, v : arrays
        From :func:`overlap_samples` (``per_channel=True, positions=True``).
    heights : ndarray (frames,)
        Camera height of every survey position, m.
    size : (width, height)
        The frames' size, pixels.
    chroma, floor
        As :class:`LampModel`'s.
    veil : bool, optional
        Fit a veil (True), none (False), or (None, the default) choose per
        channel: a uniform flat field, its shape, then the veil, each kept
        only when it lowers the overlaps' plain residual by at least
        :data:`VEIL_GAIN` (on evenly lit frames the light's surfaces would fit
        noise, or a drift of gains along a line that overlaps cannot see).

    Returns
    -------
    LampModel
        With ``veils`` and ``gains``; its ``gains`` and ``veils`` absorb a
        scale per channel so corrected frames keep the raw frames' mean
        brightness (8-bit frames keep their precision).
    """
    value = np.asarray(value, np.float64).reshape(len(value), -1)
    heights = np.asarray(heights, np.float64)
    n, bands = len(heights), value.shape[1]
    W, H = size
    frame = np.asarray(frame, np.int64)
    # One sort of the samples by map cell serves the cells' indices and the overlapping pairs.
    point = np.asarray(point)
    order = np.argsort(point, kind="stable")
    sorted_point = point[order]
    first = np.r_[True, sorted_point[1:] != sorted_point[:-1]] if len(point) else np.zeros(0, bool)
    cell = np.empty(len(point), np.int64)
    cell[order] = np.cumsum(first) - 1
    del first
    seen = np.bincount(cell)
    # Cells seen by one frame only say nothing about the light: their albedo absorbs them.
    keep = seen[cell] >= 2
    if not keep.any():  # no overlap: nothing tells light from texture, so nothing is corrected
        flat = np.zeros((1, 8, bands))
        flat[0, 0] = 1.0
        return LampModel(np.array([float(np.median(heights))]), flat, heights.copy(), (W, H), floor=floor,
                         veils=np.zeros_like(flat), gains=np.ones((n, bands)), chroma=chroma)
    by_cell = keep[order]
    order = (np.cumsum(keep) - 1)[order[by_cell]]  # the kept samples by cell, as positions among them
    overlaps = _Overlaps(order, sorted_point[by_cell], frame[keep], n)
    del order, sorted_point, by_cell
    frame, value = frame[keep], value[keep]
    cell = (np.cumsum(seen >= 2) - 1)[cell[keep]]  # kept cells renumbered, in the same order
    alts = heights[np.unique(frame)]
    which, nbins = _altitude_bins(alts, max_bins, per_bin)
    centres = np.unique([float(np.median(alts[which == b])) for b in range(nbins) if (which == b).any()])
    # float32, made a chunk at a time: 8 terms per sample are the fit's largest array (704 MB in
    # float64 on 11 million samples, 20,823 frames); products with them are made in float64.
    us, vs = np.asarray(u, np.float64)[keep] / W * 2 - 1, np.asarray(v, np.float64)[keep] / H * 2 - 1
    phi = np.empty((len(us), 8), np.float32)
    for s in range(0, len(us), BASIS_CHUNK):
        phi[s:s + BASIS_CHUNK] = _poly_terms(us[s:s + BASIS_CHUNK], vs[s:s + BASIS_CHUNK])
    del us, vs
    basis = _SurfaceBasis(_bin_weights(heights, centres), frame, phi)
    gw = 24  # the surfaces on a grid over the frame, for the gauges
    gh = max(2, gw * H // W)
    on_grid = _poly_terms(*np.meshgrid((np.arange(gw) + 0.5) / gw * 2 - 1, (np.arange(gh) + 0.5) / gh * 2 - 1))
    full = _LampFit(frame, cell, basis, on_grid.reshape(-1, 8), len(centres), n)
    # The light is fitted on an even subset of the cells (every frame that sees one keeps its
    # sample there), the gains then on all: the fit's cost stays flat with the survey's size.
    m = int(cell.max()) + 1
    chosen = np.zeros(m, bool)
    chosen[np.unique(np.linspace(0, m - 1, min(m, FIT_CELLS)).astype(np.int64))] = True
    part = chosen[cell]
    fit = full if part.all() else _LampFit(frame[part], np.unique(cell[part], return_inverse=True)[1].ravel(),
                                           basis[part], full.on_grid, len(centres), n)
    coefs, veils, gains = np.zeros((len(centres), 8, bands)), np.zeros((len(centres), 8, bands)), np.ones((n, bands))
    for c in range(bands):
        # Each part of the light is kept only where it explains the overlaps better: a uniform
        # flat field, then its shape, then the veil.
        o = value[part, c]
        best = fit.solve(o, False, iterations, inner, shape=False) if veil is None else None
        for with_veil in ((False,) if veil is False else (True,) if veil else (False, True)):
            trial = fit.solve(o, with_veil, iterations, inner)
            if best is None or trial[3] <= (1 - VEIL_GAIN) * best[3]:
                best = trial
        a, vc, e = best[:3]
        # The surfaces on every sample, once: both the gains' start and their refit use them.
        # No veil (the fit keeps none where none helped): no array of zeros over every sample.
        F, V = full.basis @ a, (full.basis @ vc if np.any(vc) else None)
        start = e if fit is full else _start_gains(overlaps, value[:, c], F, V, e, fit.counts)
        coefs[:, :, c], veils[:, :, c], gains[:, c] = full.finish(value[:, c], a, vc, F, V, start, sweeps=inner)
    return LampModel(centres, coefs, heights.copy(), (W, H), floor=floor, veils=veils, gains=gains, chroma=chroma)


#: A frame's gain from the light's subset of cells is a start for the gains on every sample
#: (:func:`_start_gains`) when that many of its samples are in the subset.
START_SAMPLES = 30


def _start_gains(overlaps, o, F, V, e, counts) -> np.ndarray:
    """Where :meth:`_LampFit.finish` starts each frame's gain: the subset fit's ``e`` for frames with
    :data:`START_SAMPLES` samples in it (``counts``), else the gains of the overlapping pairs'
    brightness ratios (:meth:`_Overlaps.gains`) once the veil ``V`` (None: none) and flat field ``F`` are taken
    out, at the subset's scale. The sweeps move a gain only slowly along a line of frames: a
    group of three frames that the subset missed started at 1 against their neighbours' 130
    and came out white (3,000 evenly lit frames along lines that no other line overlaps).
    """
    good = counts >= START_SAMPLES
    if good.all():
        return e
    fitted = e[good if good.any() else counts > 0]
    typical = float(np.exp(np.mean(np.log(np.maximum(fitted, 1e-12))))) if len(fitted) else 1.0
    pairs = overlaps.gains((o if V is None else o - typical * V) / np.maximum(F, LAMP_FLOOR), min_points=1)
    scale = float(np.median(e[good] / pairs[good])) if good.sum() >= 3 else typical / float(np.median(pairs))
    return np.where(good, e, scale * pairs)


class _SurfaceBasis:
    """The surfaces' design matrix (samples, bins x 8), never built whole.

    Row ``s`` is ``kron(bin weights of s's frame, poly terms of s)``: two bins'
    terms at most are non-zero. Dense it would be 32 float64 per sample (410 MB
    on 1.6 million samples, 3,000 LUSTRE frames); kept as its factors (the bin
    weights per frame, not per sample), ``basis @ coef`` costs one (samples,
    bins) product, made :data:`BASIS_CHUNK` samples at a time in float64 (the
    terms are kept in float32) so that its temporaries stay small (11 million
    samples at 20,823 frames), and ``basis[rows]`` is dense only for the few
    tens of thousands of rows the surfaces are fitted on.
    """

    def __init__(self, frame_weights, frame, terms):
        self.frame_weights, self.frame, self.terms = frame_weights, frame, terms

    def __len__(self):
        return len(self.frame)

    def __getitem__(self, rows):
        w, t = self.frame_weights[self.frame[rows]], self.terms[rows].astype(np.float64)
        return (w[:, :, None] * t[:, None, :]).reshape(len(w), -1)

    def __matmul__(self, coef):
        coef = np.asarray(coef, np.float64).reshape(self.frame_weights.shape[1], -1)
        out = np.empty(len(self.frame))
        for s in range(0, len(out), BASIS_CHUNK):
            rows = slice(s, s + BASIS_CHUNK)
            terms = self.terms[rows].astype(np.float64)
            out[rows] = np.einsum("sb,sb->s", self.frame_weights[self.frame[rows]], terms @ coef.T)
        return out


#: Samples :class:`_SurfaceBasis` multiplies at a time.
BASIS_CHUNK = 1 << 20


class _LampFit:
    """The alternating least squares of :func:`fit_lamp`, for one channel at a time."""

    def __init__(self, frame, cell, basis, on_grid, bins, n):
        self.frame, self.cell, self.basis, self.on_grid, self.bins, self.n = frame, cell, basis, on_grid, bins, n
        self.m = int(cell.max()) + 1 if len(cell) else 0
        self.counts = np.bincount(frame, minlength=n).astype(np.float64)
        self.has = self.counts > 0
        self.subset = np.unique(np.linspace(0, len(frame) - 1, min(len(frame), SURFACE_SAMPLES)).astype(np.int64))

    def _albedo(self, o, e, F, V, w=None):
        """Each cell's albedo given gains ``e``, surfaces ``F``, ``V`` and sample weights ``w`` (None: all 1,
        without an array of ones: over all samples, each temporary is 88 MB per 11 million).
        """
        g = e[self.frame] * F
        r = o if V is None else o - e[self.frame] * V  # V None: no veil
        wg = g if w is None else w * g
        return np.bincount(self.cell, wg * r, self.m) / np.maximum(np.bincount(self.cell, wg * g, self.m), 1e-12)

    def solve(self, o, veil, iterations, inner, shape=True):
        """(flat coefs (bins, 8), veil coefs (bins, 8), gains (frames,), residual RMS) for channel values ``o``.

        ``shape`` False: the flat field stays uniform (gains, and a veil if asked, only).
        """
        frame, basis, nb, n = self.frame, self.basis, self.bins, self.n
        e = np.where(self.has, np.bincount(frame, o, n) / np.maximum(self.counts, 1), 1.0)
        sub = self.subset
        if shape:
            a = _solve_normal(basis[sub], o[sub] / np.maximum(e[frame[sub]], 1e-9))
        else:
            a = np.zeros((nb, 8))
            a[:, 0] = 1.0
            a = a.ravel()
        a /= float((self.on_grid @ a.reshape(nb, 8).T).mean())
        vc = np.zeros(nb * 8)
        w = np.ones(len(o))
        for it in range(int(iterations)):
            F, V = basis @ a, basis @ vc
            for _ in range(int(inner)):
                albedo = self._albedo(o, e, F, V, w)
                model = F * albedo[self.cell] + V
                den = np.bincount(frame, w * model * model, n)
                e = np.where(den > 0, np.bincount(frame, w * o * model, n) / np.where(den > 0, den, 1.0), 1.0)
            if it > 0 and ROBUST:
                # Huber weights: shading and shadows on relief, misregistered edges, are not light.
                r = np.abs(o - e[frame] * model)
                k = ROBUST * 1.4826 * float(np.median(r)) + 1e-9
                w = np.minimum(1.0, k / np.maximum(r, 1e-12))
            # The surfaces' few dozen coefficients from an even subset of the samples (the
            # albedos and gains above use them all): the cost stays flat with the survey's size.
            if shape or veil:  # else only the gains are fitted, but their scale is fixed all the same
                sw = np.sqrt(w[sub]) * e[frame[sub]]
                X = basis[sub] * (albedo[self.cell[sub]] * sw)[:, None]
                if veil:
                    X = np.hstack([X, basis[sub] * sw[:, None]])
                sol = _solve_normal(X, o[sub] * np.sqrt(w[sub]))
                a = sol[:nb * 8] if shape else a
            if veil:
                vc = sol[nb * 8:]
                Fg, Vg = self.on_grid @ a.reshape(nb, 8).T, self.on_grid @ vc.reshape(nb, 8).T
                mF, mV = Fg.mean(0), Vg.mean(0)
                cov = ((Vg - mV) * (Fg - mF)).mean(0).sum()
                var = ((Fg - mF) ** 2).mean(0).sum()
                b = (cov + VEIL_PRIOR * (mV * mF).sum()) / max(var + VEIL_PRIOR * (mF * mF).sum(), 1e-12)
                vc = vc - b * a
            scale = float((self.on_grid @ a.reshape(nb, 8).T).mean())
            a, vc, e = a / scale, vc / scale, e * scale
            gm = math.exp(float(np.mean(np.log(np.maximum(e[self.has], 1e-12)))))
            e, vc = e / gm, vc * gm
        F, V = basis @ a, basis @ vc
        albedo = self._albedo(o, e, F, V, w)
        # Unweighted, so that fits with and without a veil are compared on the same samples.
        rms = math.sqrt(self._residual(o, e, F, V, albedo))
        return a, vc, e, rms

    def _residual(self, o, e, F, V, albedo) -> float:
        """Mean squared residual of the samples ``o`` under gains ``e``, surfaces ``F``, ``V`` and ``albedo``."""
        model = F * albedo[self.cell]
        if V is not None:
            model += V
        model *= e[self.frame]
        model -= o
        return float(np.dot(model, model)) / max(len(o), 1)

    def finish(self, o, a, vc, F, V, e, sweeps):
        """(flat coefs (bins, 8), veil coefs (bins, 8), gains (frames,)) of surfaces ``a``, ``vc`` fitted
        elsewhere (``F``, ``V``: them on these samples, ``V`` None without a veil): the gains from
        these samples, started from ``e``, and a scale so that corrected frames keep the raw
        frames' mean brightness. ``e`` must start near the answer (:func:`_start_gains`): the
        sweeps move a gain only slowly along a line of frames.
        """
        frame, n = self.frame, self.n
        e = np.where(self.has & (e > 0), e, np.median(e[e > 0]) if (e > 0).any() else 1.0)
        for _ in range(int(sweeps)):
            albedo = self._albedo(o, e, F, V)
            model = F * albedo[self.cell]
            if V is not None:
                model += V
            den = np.bincount(frame, model * model, n)
            e = np.where(den > 0, np.bincount(frame, o * model, n) / np.where(den > 0, den, 1.0), 1.0)
        albedo = self._albedo(o, e, F, V)
        if self.has.any():
            # One gain per frame only where it explains the overlaps better than one for the survey
            # by more than fitting noise would: on evenly lit frames they fit sampling noise, which
            # adds up along a line that no other line overlaps (5 % drift over 463 frames).
            one = np.full(n, float(np.exp(np.mean(np.log(np.maximum(e[self.has], 1e-12))))))
            albedo_one = self._albedo(o, one, F, V)
            var, var_one = self._residual(o, e, F, V, albedo), self._residual(o, one, F, V, albedo_one)
            if var_one - var <= GAIN_EVIDENCE * int(self.has.sum()) / len(o) * var:
                e, albedo = one, albedo_one
        k = float(o.mean()) / max(float(albedo[self.cell].mean()), 1e-9)
        return a.reshape(self.bins, 8), vc.reshape(self.bins, 8) * k, e / k


def _evaluate_surface(coef, width, height):
    return _surface_terms(width, height) @ coef


@functools.lru_cache(maxsize=8)
def _surface_terms(width, height):
    """:func:`_poly_terms` at the pixel centres of a ``width x height`` grid (read-only: cached)."""
    us = (np.arange(width) + 0.5) / width * 2 - 1
    vs = (np.arange(height) + 0.5) / height * 2 - 1
    terms = _poly_terms(*np.meshgrid(us, vs))
    terms.setflags(write=False)
    return terms


def _surface_coefficients(small):
    """Least-squares coefficients (8, bands) of :func:`_poly_terms` fitted to ``small`` (rows, cols, bands)."""
    sh, sw = small.shape[:2]
    us = (np.arange(sw) + 0.5) / sw * 2 - 1
    vs = (np.arange(sh) + 0.5) / sh * 2 - 1
    A = _poly_terms(*np.meshgrid(us, vs)).reshape(sh * sw, -1)
    coef, *_ = np.linalg.lstsq(A, small.reshape(sh * sw, -1), rcond=None)
    return coef


def _poly_terms(u, v):
    """The surfaces' 8 terms at ``(u, v)`` (each in [-1, 1]), on a new last axis.

    Written term by term into the result: a stack of 8 temporaries was the
    lamp planning's peak memory (1.4 GB on 11 million samples, 20,823 frames).
    """
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    out = np.empty(u.shape + (8,))
    out[..., 0] = 1.0
    out[..., 1], out[..., 2] = u, v
    np.multiply(u, u, out=out[..., 3])
    np.multiply(u, v, out=out[..., 4])
    np.multiply(v, v, out=out[..., 5])
    r2 = out[..., 3] + out[..., 5]
    np.multiply(r2, r2, out=out[..., 6])
    np.multiply(out[..., 6], r2, out=out[..., 7])
    return out


def _smooth_surface(small, width, height):
    """A smooth surface fitted to ``small`` by least squares, evaluated at full size.

    Smoothing by a fitted surface rather than a blur: a blur flattens the
    fall-off towards the corners (the border has nothing outside to average
    with); a surface follows it to the edge. The terms are a quadratic in
    (u, v) (an off-centre or tilted light) plus r^4 and r^6 (the radial,
    cos^4-like lens fall-off). A general degree-4 polynomial fitted the
    median's leftover texture: 20% error at the corners of a 40-frame test
    survey, against 5% for these 8 terms.
    """
    sh, sw = small.shape[:2]
    # Pixel centres in [-1, 1], the same normalisation at both sizes.
    us = (np.arange(sw) + 0.5) / sw * 2 - 1
    vs = (np.arange(sh) + 0.5) / sh * 2 - 1
    A = _poly_terms(*np.meshgrid(us, vs)).reshape(sh * sw, -1)
    bands = small.reshape(sh * sw, -1)
    coef, *_ = np.linalg.lstsq(A, bands, rcond=None)
    uf = (np.arange(width) + 0.5) / width * 2 - 1
    vf = (np.arange(height) + 0.5) / height * 2 - 1
    full = _poly_terms(*np.meshgrid(uf, vf)) @ coef
    return full[..., 0].astype(np.float32) if small.ndim == 2 else full.astype(np.float32)


def _gain_cell(survey, points_across):
    """The gain grid's cell (m) and the frame pixels per cell, from the median footprint."""
    W, H = survey.camera.size
    cell = math.sqrt(float(np.median(survey.areas))) / max(2, int(points_across))
    return cell, max(1, int(round(math.sqrt(W * H / float(np.median(survey.areas))) * cell)))


def gain_frame_size(survey, points_across: int = 24) -> tuple:
    """(width, height) :func:`overlap_samples` reduces frames to: about one pixel per grid cell."""
    W, H = survey.camera.size
    k = _gain_cell(survey, points_across)[1]
    return max(1, W // k), max(1, H // k)


def _scaled_camera(camera, width, height):
    """``camera`` as it would see at ``width x height`` pixels (the distortion is in focal lengths)."""
    sx, sy = width / camera.width, height / camera.height
    return dataclasses.replace(camera, width=width, height=height, fx=camera.fx * sx, fy=camera.fy * sy,
                               cx=camera.cx * sx, cy=camera.cy * sy)


class _GainGrid:
    """The coarse map grid of :func:`overlap_samples` and one frame's samples on it.

    The grid's cell is the median footprint's size over ``points_across``; a
    frame is reduced (area average) to about one pixel per cell before it is
    sampled, so that small misregistrations between frames average out.
    With ``reduced``, :attr:`undistort` takes frames already reduced to
    :attr:`size` (undistorted at that size), else full-size ones (:meth:`reduce`).
    """

    #: The frame's outer share not sampled: interpolation and the lens edge.
    MARGIN = 0.02

    def __init__(self, survey, points_across: int = 24, per_channel: bool = False, positions: bool = False,
                 reduced: bool = False):
        cam = self.camera = survey.camera
        self.survey, self.per_channel, self.positions = survey, per_channel, positions
        fp = survey.footprints
        self.cell = _gain_cell(survey, points_across)[0]
        self.x0, self.y0 = fp[..., 0].min(), fp[..., 1].max()
        self.ncols = int(math.ceil((fp[..., 0].max() - self.x0) / self.cell)) + 1
        self.size = gain_frame_size(survey, points_across)
        # A reduced frame is undistorted at its reduced size (a sample is an area average over a cell either way).
        self.undistort = FrameWarper(_scaled_camera(cam, *self.size) if reduced else cam, None).undistort
        # Where a sample was taken in the frame as decoded: the full-size undistortion maps.
        self._distorted = FrameWarper(cam, None)._maps if positions else None

    def reduce(self, image: np.ndarray, correct=None, i=None) -> np.ndarray:
        """A full-size decoded frame, corrected, undistorted and reduced to :attr:`size` (float32)."""
        if correct is not None:
            image = correct(image, i)
        f = self.undistort(image).astype(np.float32)
        return area_average(f if self.per_channel else _luminance(f), self.size)

    def sample(self, i: int, small: np.ndarray) -> tuple:
        """Frame ``i``'s samples from ``small`` (undistorted, at :attr:`size`): ``(point, frame, value[, u, v])``."""
        W, H = self.camera.size
        fp, cell, margin = self.survey.footprints, self.cell, self.MARGIN
        c0 = int(math.floor((fp[i, :, 0].min() - self.x0) / cell))
        c1 = int(math.ceil((fp[i, :, 0].max() - self.x0) / cell))
        r0 = int(math.floor((self.y0 - fp[i, :, 1].max()) / cell))
        r1 = int(math.ceil((self.y0 - fp[i, :, 1].min()) / cell))
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
        X = self.x0 + (cc.ravel() + 0.5) * cell
        Y = self.y0 - (rr.ravel() + 0.5) * cell
        uvw = self.survey.H[i] @ np.vstack([X, Y, np.ones_like(X)])
        u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
        inside = (u >= margin * W) & (u < (1 - margin) * W) & (v >= margin * H) & (v < (1 - margin) * H)
        sx, sy = small.shape[1] / W, small.shape[0] / H
        mx = (u[inside] * sx - 0.5).astype(np.float32).reshape(1, -1)
        my = (v[inside] * sy - 0.5).astype(np.float32).reshape(1, -1)
        vals = cv2.remap(small, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        vals = vals.reshape(-1, small.shape[2]) if self.per_channel and small.ndim == 3 else vals.ravel()
        pid = rr.ravel()[inside].astype(np.int64) * self.ncols + cc.ravel()[inside]
        out = pid, np.full(len(pid), i, np.int32), vals.astype(np.float32)
        if not self.positions:
            return out
        pu, pv = u[inside].astype(np.float32), v[inside].astype(np.float32)
        if self._distorted is not None:  # the undistortion maps say where each ideal pixel came from
            pu, pv = (cv2.remap(m, (pu - 0.5).reshape(1, -1), (pv - 0.5).reshape(1, -1), cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).ravel() + 0.5 for m in self._distorted)
        return out + (pu, pv)


def _gather(survey, results, per_channel, skip_bad_frames, progress, verb: str):
    """Concatenated samples of the frames, from ``results``: per frame in order, ``(samples, dtype)``
    (``dtype`` None: not checked), or None for a frame that could not be read and is skipped.
    """
    out, n = [], len(survey)
    kinds = _Kinds(survey, skip_bad_frames)
    for done, r in enumerate(results, start=1):
        if r is not None:
            samples, dtype = r
            if not per_channel or kinds.fits(done - 1, samples[2].shape[1] if samples[2].ndim == 2 else 1, dtype):
                out.append(samples)
        if progress is not None and (done % 20 == 0 or done == n):
            progress(done / n, f"{verb} {done}/{n} frames")
    if not out:
        raise ImageError(survey.nav.source, "gain normalisation: no frame could be read")
    return tuple(np.concatenate(a) for a in zip(*out))


def overlap_samples(survey, correct=None, points_across: int = 24, workers=None, skip_bad_frames=False,
                    progress=None, per_channel: bool = False, positions: bool = False):
    """Each frame's brightness on a coarse map grid (for :func:`estimate_gains`).

    The grid's cell is the median footprint's size over ``points_across``; a
    frame is reduced (area average) to about one pixel per cell before it is
    sampled, so that small misregistrations between frames average out.

    Parameters
    ----------
    correct : callable, optional
        ``correct(image, position) -> image`` applied first (e.g. flat field, CLAHE).

    Returns
    -------
    point : int64 array, the grid cell of each sample
    frame : int32 array, the survey position of each sample
    value : float32 array, the frame's luminance there; with ``per_channel``,
        (samples, bands), each colour channel
    u, v : float32 arrays, with ``positions`` only: where in the frame as
        decoded (before undistortion) each sample was taken, pixels (0 to
        width and height, pixel centres at half-integers)
    """
    grid = _GainGrid(survey, points_across, per_channel, positions)

    def one(i):
        image = _read(survey, i, skip_bad_frames)
        return None if image is None else (grid.sample(i, grid.reduce(image, correct, i)), None)

    with concurrent.futures.ThreadPoolExecutor(workers or os.cpu_count() or 1) as pool:
        return _gather(survey, pool.map(one, range(len(survey))), per_channel, skip_bad_frames, progress,
                       "gains: sampled")


def raw_samples(survey, points_across: int = 24, workers=None, skip_bad_frames=False, progress=None, store=None):
    """:func:`overlap_samples` of the raw frames (``per_channel``, ``positions``), each frame decoded once.

    Each frame is reduced (:func:`area_average`) as it is decoded, the reduced
    frame undistorted, and sampled in the same task, so the sampling's Python
    work runs while other frames decode. ``store``, a
    :class:`lsgis.mosaic.framestore.FrameStore`, keeps each decoded frame for the compositor.
    """
    grid = _GainGrid(survey, points_across, per_channel=True, positions=True, reduced=True)

    def one(i):
        image = _read(survey, i, skip_bad_frames)
        if image is None:
            return None
        if store is not None:
            store.put(i, image)
        # A frame of other bands or dtype fails when gathered, named, before any estimate sees it
        # (with skip_bad_frames it is left out; the compositor lists it).
        return grid.sample(i, grid.undistort(area_average(image, grid.size))), image.dtype

    with concurrent.futures.ThreadPoolExecutor(workers or os.cpu_count() or 1) as pool:
        return _gather(survey, pool.map(one, range(len(survey))), True, skip_bad_frames, progress,
                       "reading and sampling")


def estimate_gains(point, frame, value, n_frames: int, min_points: int = 8, prior: float = 1.0) -> np.ndarray:
    """Per-frame gains from brightness samples on a shared grid (see :func:`overlap_samples`).

    Every pair of frames sharing at least ``min_points`` grid cells gives
    ``log g_i - log g_j = log(mean_i / mean_j)`` over the cells they share,
    weighted by the root of that count. A row ``prior * sqrt(total) * mean(log g) = 0``
    fixes the free overall scale, and a weak pull of each log-gain to 0 gives
    frames that overlap nothing a gain of 1.

    Returns
    -------
    float64 array of ``n_frames`` gains (observed = gain x true brightness).

    Examples
    --------
    Two frames seeing the same cells, the second twice as bright:

    >>> import numpy as np
    >>> p = np.r_[np.arange(10), np.arange(10)]; f = np.r_[np.zeros(10, int), np.ones(10, int)]
    >>> v = np.r_[np.full(10, 50.0), np.full(10, 100.0)]
    >>> np.round(estimate_gains(p, f, v, 2), 4).tolist()
    [0.7071, 1.4142]
    """
    point, frame = np.asarray(point), np.asarray(frame)
    order = np.lexsort((frame, point))
    return _Overlaps(order, point[order], frame, n_frames).gains(value, min_points, prior)


class _Overlaps:
    """The pairs of samples that two frames took of one map cell, for :meth:`gains`.

    ``order`` sorts the samples by cell, ``sorted_point`` is ``point[order]``.
    """

    def __init__(self, order, sorted_point, frame, n_frames: int):
        p, f = sorted_point, np.asarray(frame)[order].astype(np.int32)
        self.n = int(n_frames)
        lengths = np.diff(np.r_[np.flatnonzero(np.r_[True, p[1:] != p[:-1]]), len(p)]) if len(p) else np.zeros(0)
        ia, ib = [], []
        for d in range(1, int(lengths.max()) if len(lengths) else 0):
            same = np.flatnonzero((p[:-d] == p[d:]) & (f[:-d] != f[d:]))
            ia.append(order[same]), ib.append(order[same + d])
        # int32: 16 bytes a pair (a few million pairs on 20,823 frames, kept through the lamp fit)
        ia = np.concatenate(ia).astype(np.int32) if ia else np.zeros(0, np.int32)
        ib = np.concatenate(ib).astype(np.int32) if ib else np.zeros(0, np.int32)
        fa, fb = (np.asarray(frame)[i].astype(np.int32) for i in (ia, ib))
        swap = fa > fb  # each pair of frames once, the lower position first
        self.ia, self.ib = np.where(swap, ib, ia), np.where(swap, ia, ib)
        self.fa, self.fb = np.minimum(fa, fb), np.maximum(fa, fb)

    def _sum(self, weights):
        """Per pair of frames (CSR order of (fa, fb)): the sums of ``weights`` over their shared cells."""
        m = csr_matrix((weights, (self.fa, self.fb)), shape=(self.n, self.n))
        m.sum_duplicates()
        return m

    def gains(self, value, min_points: int = 8, prior: float = 1.0) -> np.ndarray:
        """:func:`estimate_gains` of the samples' ``value``: the least-squares log-gains, solved directly."""
        n = self.n
        if not len(self.ia):
            return np.ones(n)
        value = np.asarray(value, np.float64)
        count = self._sum(np.ones(len(self.ia)))
        sum_a, sum_b = self._sum(value[self.ia]).data, self._sum(value[self.ib]).data
        rows = np.repeat(np.arange(n), np.diff(count.indptr))
        ia, ib, count = rows, count.indices, count.data
        ok = (count >= min_points) & (sum_a > 0) & (sum_b > 0)
        ia, ib, count, sum_a, sum_b = ia[ok], ib[ok], count[ok], sum_a[ok], sum_b[ok]
        if not len(ia):
            return np.ones(n)
        # The normal equations of: sqrt(count) (x_a - x_b) = sqrt(count) log(sum_a / sum_b) per pair,
        # ridge x_i = 0 per frame, and c mean(x) = 0: a weighted graph Laplacian plus ridge^2 I, and
        # c^2 / n^2 times a matrix of ones, which Sherman-Morrison takes without making it dense.
        rhs_pair = count * np.log(sum_a / sum_b)
        ridge = 1e-3 * float(np.sqrt(count).mean())
        c2 = (prior * math.sqrt(count.sum()) / n) ** 2
        L = coo_matrix((np.r_[count, count, -count, -count], (np.r_[ia, ib, ia, ib], np.r_[ia, ib, ib, ia])),
                       shape=(n, n)).tocsc() + ridge ** 2 * identity(n, format="csc")
        rhs = np.bincount(ia, rhs_pair, n) - np.bincount(ib, rhs_pair, n)
        solve = factorized(L)
        y, z = solve(rhs), solve(np.ones(n))
        log_g = y - z * (c2 * y.sum() / (1.0 + c2 * z.sum()))
        return np.exp(log_g)


def plan_illumination(survey, clahe: bool = False, gain: bool = False, vignetting: bool = False,
                      lamp: bool = False, sample: int = 200, clip_limit: float = 2.0, tile_grid=(8, 8),
                      points_across: int = 24, workers=None, skip_bad_frames: bool = False, progress=None,
                      store=None) -> Illumination:
    """Plan the illumination corrections of a survey (decodes frames only for what needs them).

    Parameters
    ----------
    survey : Survey
        From :func:`lsgis.core.survey.prepare_survey`; :meth:`Illumination.apply`
        takes positions into it.
    clahe, gain, vignetting : bool
        Which corrections (``lsgis cog --clahe --normalise-gain --vignetting``).
    lamp : bool
        The lamp correction (``lsgis cog``'s default): flat field, veil and
        one gain per frame and colour channel, fitted together to coarse
        samples of the raw frames' overlaps (:func:`fit_lamp`; one pass over
        the frames), with luma-guided chroma for JPEG frames whose chroma is
        subsampled.
    sample : int
        Frames in the vignetting median (evenly spread through the survey).
    clip_limit, tile_grid
        CLAHE parameters (OpenCV's defaults 2.0 and 8 x 8 tiles). The seed's
        were not published.
    points_across : int
        Coarse grid samples across a footprint, for the gains.
    skip_bad_frames : bool
        Frames that fail to decode are left out of the estimates (the
        compositor reports them) instead of raising.
    progress : callable, optional
        ``progress(fraction, message)``.
    store : lsgis.mosaic.framestore.FrameStore, optional
        Where the lamp correction keeps every frame it decodes, for the
        compositor to read instead of decoding it again.

    Returns
    -------
    Illumination

    Raises
    ------
    ImageError, OptionError
    """
    if not (isinstance(clip_limit, (int, float)) and clip_limit > 0):
        raise OptionError("clip_limit", f"must be a positive number, got {clip_limit!r}")
    if int(sample) < 1:
        raise OptionError(f"vignetting sample: must be at least 1 frame, got {sample!r}")
    illum = Illumination(clahe=bool(clahe), clip_limit=float(clip_limit), tile_grid=tuple(tile_grid))
    if lamp:
        return _plan_lamp(survey, illum, sample, points_across, workers, skip_bad_frames, progress, store)
    share = {"v": 0.3 if vignetting else 0.0, "g": 0.7 if gain else 0.0}
    total = sum(share.values()) or 1.0

    def stage(offset, weight):
        if progress is None:
            return None
        return lambda f, msg: progress((offset + weight * f) / total, msg)

    if vignetting:
        illum.flat = estimate_vignetting(survey, sample, workers=workers, skip_bad_frames=skip_bad_frames,
                                         progress=stage(0.0, share["v"]))
    if gain:
        samples = overlap_samples(survey, correct=lambda im, i: illum._correct(im, i, gain=False),
                                  points_across=points_across, workers=workers, skip_bad_frames=skip_bad_frames,
                                  progress=stage(share["v"], share["g"]))
        illum.gains = estimate_gains(*samples, n_frames=len(survey))
    return illum


def _plan_lamp(survey, illum, sample, points_across, workers, skip_bad_frames, progress, store=None):
    """The lamp correction: flat field, veil and gains from one pass of coarse samples of the raw frames."""
    point, frame, value, u, v = raw_samples(survey, points_across, workers, skip_bad_frames, progress, store)
    value = value.reshape(len(value), -1)
    chroma = 0.0
    if value.shape[1] == 3 and len(frame) and jpeg_chroma_subsampled(survey.nav.paths[int(frame[0])]):
        chroma = CHROMA_SIGMA
    illum.lamp = fit_lamp(point, frame, value, u, v, survey.centres[:, 2], survey.camera.size, chroma=chroma)
    return illum


def plan_correction(survey, correction: str = "lamp", clahe: bool = False, normalise_gain: bool = False,
                    vignetting: bool = False, workers=None, skip_bad_frames: bool = False,
                    progress=None, store=None) -> Illumination | None:
    """The corrections a mosaic applies: ``correction`` unless older, explicit ones are asked for.

    Parameters
    ----------
    correction : str
        One of :data:`CORRECTIONS`: ``"lamp"`` (the default: altitude-dependent
        flat field and veil, per-channel gains, :func:`fit_lamp`) or ``"none"`` (raw pixels).
    clahe, normalise_gain, vignetting : bool
        The earlier, separate corrections; any of them replaces ``correction``
        (so they keep giving exactly what they gave before the lamp model).
    store : lsgis.mosaic.framestore.FrameStore, optional
        Filled with every frame the lamp correction decodes
        (:func:`plan_illumination`).

    Returns
    -------
    Illumination, or None when nothing is corrected.

    Raises
    ------
    OptionError
        ``correction`` is not one of :data:`CORRECTIONS`.
    ImageError
    """
    if correction not in CORRECTIONS:
        raise OptionError("correction", f"{correction!r} is not one of {', '.join(CORRECTIONS)}")
    if clahe or normalise_gain or vignetting:
        return plan_illumination(survey, clahe=clahe, gain=normalise_gain, vignetting=vignetting, workers=workers,
                                 skip_bad_frames=skip_bad_frames, progress=progress)
    if correction == "none":
        return None
    return plan_illumination(survey, lamp=True, workers=workers, skip_bad_frames=skip_bad_frames, progress=progress,
                             store=store)
