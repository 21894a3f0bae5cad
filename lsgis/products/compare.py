"""Temporal comparison of two mosaics of the same area (seed section 4).

Two surveys of one site years apart are each georeferenced by their own
navigation, so their mosaics are offset by the difference of the navigation
errors (metres for LBL). :func:`compare_mosaics`:

1. estimates the residual shift of ``b`` against ``a`` on their overlap: phase
   correlation on a reduced overview first (large shifts), then, at full
   resolution on blocks, phase correlation and Gauss-Newton (Lucas-Kanade)
   refinement; the median over blocks resists blocks where the seafloor did change;
2. resamples ``b`` onto ``a``'s grid with that shift (bilinear);
3. writes the difference ``b_aligned - a`` (float32 COG, masked outside the
   common valid area) and a change mask (``|diff| > threshold``, default
   ``k`` robust sigmas of the difference, cleaned of isolated pixels) as a
   second uint8 COG: 1 changed, 0 unchanged, 255 no data (also masked).

Sign convention: the shift ``(dx, dy)`` in metres is where a feature appears
in ``b`` minus where it appears in ``a`` (x east, y north). A survey whose
navigation reads 5 cm too far east gives ``dx = +0.05``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from rasterio.enums import Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioError
from rasterio.warp import reproject, transform_bounds
from rasterio.windows import Window, from_bounds

from lsgis.core.grid import window_transform
from lsgis.errors import InputError, LsgisError, OptionError
from lsgis.io.output import OutputSet, check_writable, write_error
from lsgis.mosaic.cog import cog_profile, write_cog
from lsgis.results import plain

#: Side of the full-resolution blocks the shift is refined on, pixels.
BLOCK = 256
#: Longest side of the reduced overview the coarse shift is found on, pixels.
OVERVIEW_SIZE = 1024
#: Rows of ``a`` processed at a time when writing the difference.
STRIP = 1024


@dataclass
class CompareResult:
    """What :func:`compare_mosaics` measured and wrote."""

    difference: Path
    changes: Path
    shift: tuple  # (dx, dy) metres, b minus a
    shift_px: tuple  # (dcol, drow) in a's pixels
    blocks: int  # full-resolution blocks the shift was refined on
    spread: float  # median absolute deviation of the block shifts, metres
    sigma: float  # robust standard deviation of the difference
    threshold: float
    changed_fraction: float
    changed_area: float  # m^2
    common_area: float  # m^2

    def to_dict(self) -> dict:
        """``lsgis compare --json``: the outputs, the shift (m and px) and the change figures (docs/json.md)."""
        return plain({"difference": self.difference, "changes": self.changes, "shift": self.shift,
                      "shift_px": self.shift_px, "shift_estimated": self.blocks > 0, "blocks": self.blocks,
                      "spread": self.spread, "sigma": self.sigma, "threshold": self.threshold,
                      "changed_fraction": self.changed_fraction, "changed_area": self.changed_area,
                      "common_area": self.common_area})


def _open(path, name):
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "not found", field=name)
    try:
        src = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(path, f"not a raster GDAL can read: {exc}", field=name) from None
    if src.crs is None:
        src.close()
        raise InputError(path, "has no CRS: a mosaic must be georeferenced", field=name)
    if src.transform.b != 0 or src.transform.d != 0:
        src.close()
        raise InputError(path, "is rotated: compare takes north-up mosaics", field=name)
    return src


def _luminance(src, window=None, out_shape=None):
    """Band mean as float32 and the validity mask (both at ``out_shape``)."""
    kw = {"window": window}
    if out_shape is not None:
        kw.update(out_shape=(src.count,) + tuple(out_shape), resampling=Resampling.average)
    data = src.read(**kw).astype(np.float32).mean(axis=0)
    mkw = {"window": window}
    if out_shape is not None:
        mkw.update(out_shape=tuple(out_shape), resampling=Resampling.nearest)
    mask = src.read_masks(1, **mkw) > 0
    return data, mask


def resample_onto(src, dst_transform, shape, dst_crs, shift=(0.0, 0.0)):
    """``src`` (luminance) on a north-up grid, sampled at each pixel's centre plus ``shift``.

    Only the window of ``src`` that covers the grid is read, at the
    overview closest to the grid's resolution.

    Returns
    -------
    data : float32 (rows, cols), NaN where ``src`` has no valid data
    """
    rows, cols = shape
    dx, dy = shift
    shifted = Affine.translation(dx, dy) @ dst_transform
    left, top = shifted @ (0, 0)
    right, bottom = shifted @ (cols, rows)
    bounds = transform_bounds(dst_crs, src.crs, left, bottom, right, top) if dst_crs != src.crs else \
        (left, bottom, right, top)
    pad = 4 * max(abs(src.transform.a), abs(src.transform.e))
    win = from_bounds(bounds[0] - pad, bounds[1] - pad, bounds[2] + pad, bounds[3] + pad, src.transform)
    win = win.round_offsets(op="floor").round_lengths(op="ceil")
    win = win.intersection(Window(0, 0, src.width, src.height)) if _meets(win, src) else None
    out = np.full(shape, np.nan, np.float32)
    if win is None or win.width < 1 or win.height < 1:
        return out
    # Read at about the destination's resolution (an overview when it is coarser).
    factor = max(1.0, abs(dst_transform.a) / abs(src.transform.a))
    out_shape = (max(1, int(round(win.height / factor))), max(1, int(round(win.width / factor))))
    data, mask = _luminance(src, win, out_shape if factor > 1.5 else None)
    data[~mask] = np.nan
    src_transform = (window_transform(src.transform, win.col_off, win.row_off)
                     @ Affine.scale(win.width / data.shape[1], win.height / data.shape[0]))
    reproject(data, out, src_transform=src_transform, src_crs=src.crs, dst_transform=shifted, dst_crs=dst_crs,
              src_nodata=np.nan, dst_nodata=np.nan, resampling=Resampling.bilinear)
    return out


def _meets(win, src):
    return (win.col_off < src.width and win.row_off < src.height and win.col_off + win.width > 0
            and win.row_off + win.height > 0)


def _phase_shift(a, b):
    """Pixel shift (dcol, drow) of ``b`` against ``a`` (b(p) = a(p - shift)), and the peak response."""
    fill_a = np.nanmean(a) if np.isfinite(a).any() else 0.0
    fill_b = np.nanmean(b) if np.isfinite(b).any() else 0.0
    a = np.where(np.isfinite(a), a, fill_a).astype(np.float64)
    b = np.where(np.isfinite(b), b, fill_b).astype(np.float64)
    window = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_64F)
    (sx, sy), response = cv2.phaseCorrelate(a - fill_a, b - fill_b, window)
    return (sx, sy), response


def _lk_residual(a, b):
    """Least-squares shift (dcol, drow) with b(p) ~ a(p + e) for small e (Lucas-Kanade step)."""
    gy, gx = np.gradient(a.astype(np.float64))
    r = (b - a).astype(np.float64)
    ok = np.isfinite(gx) & np.isfinite(gy) & np.isfinite(r)
    # The outer pixels' gradients are one-sided; the change patch would bias a plain mean.
    gx, gy, r = gx[ok], gy[ok], r[ok]
    A = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]])
    if len(r) < 16 or abs(np.linalg.det(A)) < 1e-9 * max(1.0, np.trace(A)) ** 2:
        return None
    return np.linalg.solve(A, [np.sum(gx * r), np.sum(gy * r)])


def estimate_shift(a, b, block: int | None = None, max_blocks: int = 49, iterations: int = 6, progress=None):
    """Shift (dx, dy) in metres of mosaic ``b`` against mosaic ``a`` on their overlap.

    Parameters
    ----------
    a, b : rasterio datasets
    block : int, optional
        Side of the full-resolution blocks, pixels of ``a`` (default
        :data:`BLOCK`, smaller when the overlap is less than 3 blocks across).
    max_blocks : int
        At most this many blocks, spread over the overlap.

    Returns
    -------
    (dx, dy), blocks used, spread (median absolute deviation of the block estimates, metres)

    Raises
    ------
    InputError
        The mosaics do not overlap or the overlap is too small or textureless.
    """
    # Long: the blocks' phase correlation, refinement and robust combination share
    # their arrays; each block's work is _phase_shift / _lk_residual.
    s = abs(a.transform.a)
    bb = transform_bounds(b.crs, a.crs, *b.bounds) if b.crs != a.crs else tuple(b.bounds)
    left, bottom = max(a.bounds.left, bb[0]), max(a.bounds.bottom, bb[1])
    right, top = min(a.bounds.right, bb[2]), min(a.bounds.top, bb[3])
    if right <= left or top <= bottom:
        raise InputError(b.name, f"does not overlap {a.name}", field="b")

    # 1. Coarse: both on a reduced grid over the overlap, phase correlation.
    factor = max(1.0, max(right - left, top - bottom) / s / OVERVIEW_SIZE)
    cs = s * factor
    shape = (max(8, int((top - bottom) / cs)), max(8, int((right - left) / cs)))
    t = Affine(cs, 0, left, 0, -cs, top)
    ca = resample_onto(a, t, shape, a.crs)
    cb = resample_onto(b, t, shape, a.crs)
    both = np.isfinite(ca) & np.isfinite(cb)
    if both.sum() < 64:
        raise InputError(b.name, f"overlaps {a.name} on too few valid pixels to co-register", field="b")
    (sx, sy), _ = _phase_shift(np.where(both, ca, np.nan), np.where(both, cb, np.nan))
    shift = np.array([sx * cs, -sy * cs])  # rows grow southwards
    if progress is not None:
        progress(0.2, f"coarse shift {shift[0]:+.3f} {shift[1]:+.3f} m")

    # 2. Full resolution: blocks of a wholly valid in a, spread over the overlap.
    if block is None:
        side = min(right - left, top - bottom) / s / 3
        block = int(min(BLOCK, max(64, 2 ** math.floor(math.log2(max(side, 1))))))
    c0, r0 = int(math.ceil((left - a.bounds.left) / s)), int(math.ceil((a.bounds.top - top) / s))
    c1, r1 = int((right - a.bounds.left) / s), int((a.bounds.top - bottom) / s)
    starts_c = np.arange(c0, max(c0 + 1, c1 - block + 1), block)
    starts_r = np.arange(r0, max(r0 + 1, r1 - block + 1), block)
    candidates = []
    for r in starts_r:
        for c in starts_c:
            win = Window(int(c), int(r), block, block)
            if c + block > a.width or r + block > a.height:
                continue
            mask = a.read_masks(1, window=win) > 0
            if mask.mean() > 0.98:
                candidates.append(win)
    if not candidates:
        raise InputError(b.name, f"no {block} x {block} px block of {a.name}'s overlap is fully valid; "
                         "the overlap is too small to co-register", field="b")
    pick = np.unique(np.rint(np.linspace(0, len(candidates) - 1, min(max_blocks, len(candidates)))).astype(int))
    blocks = []
    for k in pick:
        win = candidates[k]
        data, _ = _luminance(a, win)
        blocks.append((win, data.astype(np.float64), window_transform(a.transform, win.col_off, win.row_off)))

    def residuals(shift, use_phase):
        out = []
        for win, da, tr in blocks:
            db = resample_onto(b, tr, da.shape, a.crs, shift).astype(np.float64)
            if np.isfinite(db).mean() < 0.95:
                continue
            # b_aligned(p) = b(p + shift) ~ a(p + e): e is the shift's error, in a's pixels.
            if use_phase:
                (sx, sy), response = _phase_shift(da, db)
                e = None if response < 0.05 else np.array([-sx, -sy])
            else:
                e = _lk_residual(da, db)
                e = None if e is None else np.asarray(e)
            if e is not None:
                out.append(e)
        return np.array(out)

    e = residuals(shift, True)
    if len(e):
        med = np.median(e, axis=0)
        shift = shift - np.array([med[0] * s, -med[1] * s])
    for it in range(iterations):
        e = residuals(shift, False)
        if not len(e):
            break
        med = np.median(e, axis=0)
        # b_aligned(p) = a(p + e) means the true shift is the current one minus e.
        shift = shift - np.array([med[0] * s, -med[1] * s])
        if progress is not None:
            progress(0.2 + 0.3 * (it + 1) / iterations, f"refining shift on {len(e)} blocks")
        if np.hypot(*med) < 1e-3:
            break
    if not len(e):
        raise InputError(b.name, f"could not co-register with {a.name}: no block of the overlap correlates "
                         "(textureless or changed beyond recognition)", field="b")
    spread = float(np.median(np.hypot(*(e - np.median(e, axis=0)).T))) * s
    return (float(shift[0]), float(shift[1])), len(e), spread


def compare_mosaics(a_path, b_path, output, changes_path=None, k_sigma: float = 4.0, threshold: float | None = None,
                    shift=None, clean_px: int = 1, compress: str = "DEFLATE", progress=None,
                    overwrite=True) -> CompareResult:
    """Co-register mosaic ``b`` onto mosaic ``a``, write their difference and a change mask.

    Parameters
    ----------
    a_path, b_path : path-like
        Two mosaics (GeoTIFF/COG with a mask or nodata) of the same area;
        ``a`` is the reference whose grid the outputs take.
    output : path-like
        The difference COG: float32 ``b_aligned - a`` (band mean for colour),
        masked (and NaN) outside the area both see.
    changes_path : path-like, optional
        The change-mask COG (uint8: 1 changed, 0 unchanged, 255 and masked
        where there is no data); default ``<output stem>.changes.tif``.
    k_sigma : float
        Threshold in robust standard deviations (1.4826 x the median
        absolute deviation) of the difference.
    threshold : float, optional
        An absolute threshold (the mosaics' units) instead of ``k_sigma``.
    shift : (dx, dy), optional
        Metres; skip the estimation and use this shift.
    clean_px : int
        Radius of the morphological opening that removes isolated changed
        pixels (resampling noise at sharp texture); 0 keeps every pixel.
    progress : callable, optional

    Returns
    -------
    CompareResult

    Raises
    ------
    InputError, OptionError, OutputError
    """
    output = Path(output)
    changes_path = Path(changes_path) if changes_path is not None else output.with_name(output.stem + ".changes.tif")
    if not (k_sigma > 0 and math.isfinite(k_sigma)):
        raise OptionError("k_sigma", f"must be a positive number, got {k_sigma!r}")
    if threshold is not None and not (threshold > 0 and math.isfinite(threshold)):
        raise OptionError("threshold", f"must be a positive number, got {threshold!r}")
    if clean_px < 0:
        raise OptionError("clean_px", f"must be >= 0 pixels, got {clean_px!r}")
    if shift is not None and not (len(shift) == 2 and all(math.isfinite(float(v)) for v in shift)):
        raise OptionError("shift", f"give DX DY as finite numbers of metres, got {tuple(shift)!r}")
    check_writable(output, inputs=[a_path, b_path], overwrite=overwrite)
    check_writable(changes_path, inputs=[a_path, b_path, output], overwrite=overwrite)
    if changes_path.resolve() == output.resolve():
        raise OptionError("changes_path", f"{changes_path} is the difference's own path")
    profile = cog_profile(compress)
    try:
        with warnings.catch_warnings():
            # A raster without a geotransform is reported once, as an error ("has no CRS").
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            result = _compare(a_path, b_path, output, changes_path, k_sigma, threshold, shift, clean_px, profile,
                              progress)
    except LsgisError:
        raise
    except (OSError, RasterioError) as exc:  # the inputs were opened and checked: writing failed (disk full)
        raise write_error(output, exc) from None
    if progress is not None:
        progress(1.0, "done")
    return result


def _compare(a_path, b_path, output, changes_path, k_sigma, threshold, shift, clean_px, profile,
             progress) -> CompareResult:
    """:func:`compare_mosaics` once its parameters are checked: co-register, then the two passes, then the COGs."""
    with _open(a_path, "a") as a, _open(b_path, "b") as b:
        if not a.crs.is_projected:
            raise InputError(a_path, "is not in a projected CRS (metres)", field="a")
        if shift is None:
            shift, nblocks, spread = estimate_shift(a, b, progress=progress)
        else:
            shift, nblocks, spread = (float(shift[0]), float(shift[1])), 0, 0.0
        s = abs(a.transform.a)
        with OutputSet() as out:
            tmp_diff, tmp_changes = out.add(output), out.add(changes_path)
            stage_diff = tmp_diff.with_name(tmp_diff.name + ".stage.tif")
            stage_changes = tmp_changes.with_name(tmp_changes.name + ".stage.tif")
            base = dict(driver="GTiff", width=a.width, height=a.height, count=1, crs=a.crs,
                        transform=a.transform, tiled=True, blockxsize=512, blockysize=512, compress="NONE",
                        sparse_ok=True)
            try:
                sample, valid_count = _write_difference(a, b, stage_diff, base, shift, progress)
                if not len(sample):
                    raise InputError(b_path, f"has no valid pixel in common with {a_path} after co-registration",
                                     field="b")
                med = float(np.median(sample))
                sigma = float(1.4826 * np.median(np.abs(sample - med)))
                thr = float(threshold) if threshold is not None else k_sigma * max(sigma, 1e-6)
                changed_count = _write_changes(stage_diff, stage_changes, base, med, thr, clean_px)
                if progress is not None:
                    progress(0.85, "writing COGs")
                write_cog(stage_diff, tmp_diff, dict(profile))
                cprofile = dict(profile)
                if cprofile.get("compress", "").upper() in ("JPEG", "WEBP"):
                    cprofile = cog_profile("DEFLATE")  # a lossy mask would invent changes
                write_cog(stage_changes, tmp_changes, cprofile)
            finally:
                for p in (stage_diff, stage_changes):
                    if p.exists():
                        p.unlink()
    return CompareResult(output, changes_path, shift, (shift[0] / s, -shift[1] / s), nblocks, spread, sigma, thr,
                         changed_count / max(valid_count, 1), changed_count * s * s, valid_count * s * s)


def _write_difference(a, b, path, base, shift, progress):
    """Pass 1: ``b`` shifted onto ``a``'s grid minus ``a``, strip by strip, to ``path``.

    Returns a sample of the valid differences (for the robust sigma) and the valid pixel count.
    """
    samples, valid_count = [], 0
    rng = np.random.default_rng(0)
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), \
            rasterio.open(path, "w", dtype="float32", nodata=float("nan"), **base) as dst:
        for r in range(0, a.height, STRIP):
            win = Window(0, r, a.width, min(STRIP, a.height - r))
            da, ma = _luminance(a, win)
            db = resample_onto(b, window_transform(a.transform, win.col_off, win.row_off), da.shape, a.crs, shift)
            valid = ma & np.isfinite(db)
            if valid.any():
                # The outermost valid pixel mixes b's data with its empty border.
                valid &= cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            diff = np.where(valid, db - da, np.nan).astype(np.float32)
            dst.write(diff, 1, window=win)
            dst.write_mask(valid.astype(np.uint8) * 255, window=win)
            vals = diff[valid]
            valid_count += len(vals)
            if len(vals) > 200_000:
                vals = rng.choice(vals, 200_000, replace=False)
            samples.append(vals)
            if progress is not None:
                progress(0.5 + 0.25 * (r + win.height) / a.height, "difference")
    return (np.concatenate(samples) if samples else np.empty(0)), valid_count


def _write_changes(diff_path, path, base, med, thr, clean_px) -> int:
    """Pass 2: the change mask from the staged difference, to ``path``; returns the changed pixel count."""
    width, height = base["width"], base["height"]
    changed_count = 0
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * clean_px + 1,) * 2) if clean_px else None
    with rasterio.open(diff_path) as sd, rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), \
            rasterio.open(path, "w", dtype="uint8", nodata=255, **base) as dst:
        for r in range(0, height, STRIP):
            # Overlap the strips by the kernel radius so the opening is seamless.
            r0, r1 = max(0, r - clean_px), min(height, r + STRIP + clean_px)
            diff = sd.read(1, window=Window(0, r0, width, r1 - r0))
            valid = np.isfinite(diff)
            change = (np.abs(np.where(valid, diff - med, 0)) > thr).astype(np.uint8)
            if kernel is not None:
                change = cv2.morphologyEx(change, cv2.MORPH_OPEN, kernel)
            keep = slice(r - r0, r - r0 + min(STRIP, height - r))
            change, valid = change[keep], valid[keep]
            changed_count += int(change[valid].sum())
            win = Window(0, r, width, change.shape[0])
            dst.write(np.where(valid, change, 255).astype(np.uint8), 1, window=win)
            dst.write_mask(valid.astype(np.uint8) * 255, window=win)
    return changed_count
