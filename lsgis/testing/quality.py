"""Imagery quality of a mosaic against a synthetic survey's true albedo.

Two measures, both computed on the residual ``R = mosaic - s * albedo``
after a per-band least-squares scale ``s`` (a mosaic is only ever known up
to the camera's exposure):

* :func:`albedo_rms`: how far the mosaic's brightness departs from the
  albedo anywhere (lamp fall-off, vignetting, attenuation, exposure changes
  between frames), in percent of the mean;
* :func:`seam_excess`: how much larger the residual steps across seams
  (neighbouring pixels taken from different frames) are than the steps
  between neighbours inside one frame, in DN.

:func:`mosaic_labels` says which frame every mosaic pixel came from, from
:meth:`lsgis.mosaic.compositor.Compositor.tiles`.
"""

from __future__ import annotations

import numpy as np
import rasterio
from affine import Affine
from rasterio.warp import Resampling, reproject

from lsgis.errors import OptionError
from lsgis.mosaic.compositor import Compositor
from lsgis.testing.synth import frame_rays


def read_mosaic(path) -> tuple:
    """A mosaic GeoTIFF as ``(data, valid, transform)``.

    ``data`` float64 (bands, rows, cols); ``valid`` bool (rows, cols) from
    the dataset mask; ``transform`` its :class:`affine.Affine`.
    """
    with rasterio.open(path) as src:
        data = src.read().astype(np.float64)
        valid = src.dataset_mask() > 0
        return data, valid, src.transform


def albedo_on_grid(albedo_path, transform: Affine, width: int, height: int) -> np.ndarray:
    """The true albedo resampled onto a mosaic's grid: float64 (bands, rows, cols), NaN outside.

    ``albedo_path`` is a survey's ``albedo.tif`` (float in [0, 1]), or an
    idealised survey's ``truth.tif`` (integers, scaled to [0, 1] by the
    dtype's maximum). Onto a coarser grid the albedo is averaged (as a
    camera pixel integrates the scene), onto a finer one interpolated.
    """
    with rasterio.open(albedo_path) as src:
        data = src.read().astype(np.float64)
        if np.issubdtype(np.dtype(src.dtypes[0]), np.integer):
            data /= np.iinfo(src.dtypes[0]).max
        else:
            nodata = src.nodata
            if nodata is not None and not np.isnan(nodata):
                data[data == nodata] = np.nan
        coarser = abs(transform.a) > 1.5 * abs(src.transform.a)
        out = np.full((data.shape[0], height, width), np.nan)
        for b in range(data.shape[0]):
            reproject(data[b], out[b], src_transform=src.transform, src_crs=src.crs, dst_transform=transform,
                      dst_crs=src.crs, src_nodata=np.nan, dst_nodata=np.nan,
                      resampling=Resampling.average if coarser else Resampling.bilinear)
    return out


def _usable(mosaic, valid, albedo):
    mosaic = np.asarray(mosaic, dtype=np.float64)
    albedo = np.asarray(albedo, dtype=np.float64)
    if mosaic.ndim == 2:
        mosaic = mosaic[None]
    if albedo.ndim == 2:
        albedo = albedo[None]
    if mosaic.shape[1:] != albedo.shape[1:] or np.shape(valid) != mosaic.shape[1:]:
        raise OptionError(f"mosaic {mosaic.shape}, valid {np.shape(valid)} and albedo {albedo.shape}: "
                          "grids differ")
    if albedo.shape[0] == 1 and mosaic.shape[0] > 1:
        albedo = np.repeat(albedo, mosaic.shape[0], axis=0)
    if albedo.shape[0] != mosaic.shape[0]:
        # A greyscale mosaic of a colour albedo: compare with its luminance.
        albedo = np.tensordot([0.299, 0.587, 0.114], albedo, axes=1)[None] if albedo.shape[0] == 3 else albedo[:1]
    ok = np.asarray(valid, bool) & np.all(np.isfinite(albedo), axis=0) & np.all(np.isfinite(mosaic), axis=0)
    return mosaic, albedo, ok


def albedo_fit(mosaic, valid, albedo) -> np.ndarray:
    """Per-band least-squares scale ``s_b`` with ``mosaic ≈ s_b * albedo`` over valid pixels, shape (bands,)."""
    return _fit(*_usable(mosaic, valid, albedo))


def _fit(mosaic, albedo, ok):
    m, a = mosaic[:, ok], albedo[:, ok]
    den = np.sum(a * a, axis=1)
    return np.where(den > 0, np.sum(m * a, axis=1) / np.where(den > 0, den, 1.0), 0.0)


def albedo_rms(mosaic, valid, albedo) -> float:
    """RMS of ``mosaic - s * albedo`` over valid pixels, in percent of ``mean(s * albedo)``, averaged over bands."""
    mosaic, albedo, ok = _usable(mosaic, valid, albedo)
    s = _fit(mosaic, albedo, ok)
    if not ok.any():
        raise OptionError("albedo_rms", "no valid pixel where the albedo is known")
    fitted = s[:, None] * albedo[:, ok]
    rms = np.sqrt(np.mean((mosaic[:, ok] - fitted) ** 2, axis=1))
    return float(np.mean(100.0 * rms / np.mean(fitted, axis=1)))


def _groups(keys):
    """Group index of each row of ``keys`` (N, K) non-negative integers."""
    if not len(keys):
        return np.zeros(0, dtype=np.int64)
    # One int64 per row (mixed radix), so grouping is a 1-D sort.
    keys = np.asarray(keys, dtype=np.int64)
    code = np.zeros(len(keys), dtype=np.int64)
    for column in keys.T:
        code = code * (int(column.max()) + 1) + column
    return np.unique(code, return_inverse=True)[1].ravel()


def _group_step(inverse, steps, counts_min):
    """Pair-count-weighted mean of each group's |mean step| over groups with at least ``counts_min`` pairs."""
    if not len(inverse):
        return np.nan
    n = np.bincount(inverse)
    total = np.bincount(inverse, weights=steps)
    keep = n >= counts_min
    if not keep.any():
        return np.nan
    return float(np.sum(np.abs(total[keep])) / np.sum(n[keep]))


def seam_excess(mosaic, valid, albedo, labels, min_pairs: int = 20) -> float:
    """How much larger residual steps are across seams than inside frames, DN, averaged over bands.

    With ``R = mosaic - s * albedo`` (``s`` from :func:`albedo_fit`), every
    horizontal and vertical pair of valid neighbours gives a step ``R_q - R_p``.
    Pairs from different frames (``labels``) are grouped by frame pair and
    axis, signed from the lower label to the higher; pairs inside one frame
    by label, axis and 32 x 32-pixel block. A group's step is its
    ``|mean|`` (noise averages out); each side's step is the pair-weighted
    mean over groups with at least ``min_pairs`` pairs. The result is the
    seam step minus the interior step (NaN when there is no such seam group;
    the interior step counts as 0 when no frame has such a block):
    about 0 for a seamless mosaic, slightly negative when blending leaves
    seams smoother than the frames' own gradient.
    """
    mosaic, albedo, ok = _usable(mosaic, valid, albedo)
    s = _fit(mosaic, albedo, ok)
    labels = np.asarray(labels)
    if labels.shape != ok.shape:
        raise OptionError(f"labels {labels.shape} and mosaic {ok.shape[::-1]}: grids differ")
    ok = ok & (labels >= 0)
    R = mosaic - s[:, None, None] * albedo
    rows, cols = ok.shape
    rr = np.broadcast_to(np.arange(rows, dtype=np.int32)[:, None], ok.shape)
    cc = np.broadcast_to(np.arange(cols, dtype=np.int32)[None, :], ok.shape)
    seam_keys, seam_steps, int_keys, int_steps = [], [], [], []
    for axis, (p, q) in enumerate([((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                                   ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))]):
        both = ok[p] & ok[q]
        lp, lq = labels[p][both], labels[q][both]
        d = (R[(slice(None),) + q] - R[(slice(None),) + p])[:, both]  # (bands, pairs)
        seam = lp != lq
        lo, hi = np.minimum(lp, lq)[seam], np.maximum(lp, lq)[seam]
        sign = np.where(lp[seam] < lq[seam], 1.0, -1.0)
        seam_keys.append(np.column_stack([lo, hi, np.full(len(lo), axis)]))
        seam_steps.append(d[:, seam] * sign)
        inner = ~seam
        blocks_r, blocks_c = rr[p][both][inner] // 32, cc[p][both][inner] // 32
        int_keys.append(np.column_stack([lp[inner], np.full(inner.sum(), axis), blocks_r, blocks_c]))
        int_steps.append(d[:, inner])
    seam_keys, int_keys = np.concatenate(seam_keys), np.concatenate(int_keys)
    seam_steps, int_steps = np.concatenate(seam_steps, axis=1), np.concatenate(int_steps, axis=1)
    seam_groups, int_groups = _groups(seam_keys), _groups(int_keys)
    excess = []
    for b in range(R.shape[0]):
        seam_step = _group_step(seam_groups, seam_steps[b], min_pairs)
        interior = _group_step(int_groups, int_steps[b], min_pairs)
        excess.append(seam_step - (0.0 if np.isnan(interior) else interior))
    return float(np.mean(excess))


def composite(survey, grid, blend: str = "nadir", illumination=None, workers=None) -> tuple:
    """The survey composited in memory: ``(data, valid, labels)`` on the whole grid.

    ``data`` float64 (bands, rows, cols), ``valid`` bool (rows, cols),
    ``labels`` int32 (rows, cols), the survey position of the frame each pixel
    is taken from (-1 where none). Runs :class:`lsgis.mosaic.compositor.Compositor`
    (``blend`` one of its methods, ``illumination`` as it takes it), for
    measuring small surveys: memory is the whole mosaic.
    """
    data, valid = None, np.zeros((grid.height, grid.width), bool)
    labels = np.full((grid.height, grid.width), -1, dtype=np.int32)
    for window, tile, mask, tile_labels in Compositor(survey, grid, blend, workers=workers,
                                                       illumination=illumination).tiles():
        if data is None:
            data = np.zeros((tile.shape[0], grid.height, grid.width))
        sl = (slice(window.row_off, window.row_off + window.height),
              slice(window.col_off, window.col_off + window.width))
        data[(slice(None),) + sl] = tile
        valid[sl] = mask > 0
        labels[sl] = tile_labels
    return data, valid, labels


def mosaic_labels(survey, grid, blend: str = "nadir") -> np.ndarray:
    """int32 (rows, cols): the survey position of the frame each mosaic pixel is taken from, -1 where none.

    The labels of :func:`composite` (``blend`` one of the compositor's methods).
    """
    return composite(survey, grid, blend)[2]


def pixel_ground_error(survey, grid, labels, scene, pose, step: int = 4, detail: bool = False):
    """Ground distance (m) between where the mosaic puts each sampled pixel and where it truly is.

    Every ``step``-th mosaic pixel taken from a frame (``labels``, survey
    positions, as :func:`composite` gives) is followed back into that frame
    through the survey's own geometry (``survey.projection``: the flat
    homography, or the projection onto the terrain model it was given), and
    from there forward along the true camera ray of the synthetic survey
    (``pose`` and ``scene`` of :func:`lsgis.testing.synth.make_survey`, the
    renderer's own ray model) onto the true seafloor. Only pixels whose true
    ground point the frame's camera can see are measured (the rest are
    hidden behind relief, which the mosaic does not model).

    Returns
    -------
    ndarray, metres, one value per measured pixel; with ``detail`` a dict of
    arrays: ``error``, the pixels' ``x``, ``y``, survey position ``frame``,
    ``tan``, the tangent of its true ray's angle from the vertical, and
    ``hit_x``, ``hit_y``, where that pixel truly is.
    """
    rows, cols = np.mgrid[step // 2:grid.height:step, step // 2:grid.width:step]
    lab = labels[rows, cols]
    keep = lab >= 0
    rows, cols, lab = rows[keep], cols[keep], lab[keep]
    x = grid.x0 + (cols + 0.5) * grid.pixel_size
    y = grid.y0 - (rows + 0.5) * grid.pixel_size
    terrain = None if survey.relief is None else survey.relief.terrain
    cam = survey.camera
    out, where = [], []
    for p in np.unique(lab):
        sel = lab == p
        xs, ys = x[sel], y[sel]
        M = survey.projection(int(p))
        if M.shape == (3, 4):
            uvw = M @ np.vstack([xs, ys, terrain.height(xs, ys), np.ones_like(xs)])
        else:
            uvw = M @ np.vstack([xs, ys, np.ones_like(xs)])
        u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
        k = int(survey.index[p])
        centre, rays, _, _ = frame_rays(scene.opts, cam, pose, k, (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy)
        hit = centre + scene.intersect(centre, rays)[:, None] * rays
        # Visible: the true ground point at (x, y) is the first thing on the ray from the camera to it.
        ground = np.column_stack([xs, ys, scene.height(xs, ys)])
        to = ground - centre
        dist = np.linalg.norm(to, axis=1)
        seen = scene.intersect(centre, to / dist[:, None]) >= dist - 2e-3
        out.append(np.hypot(hit[seen, 0] - xs[seen], hit[seen, 1] - ys[seen]))
        if detail:
            tan = np.hypot(rays[seen, 0], rays[seen, 1]) / -rays[seen, 2]  # the ray the pixel came along
            where.append(np.column_stack([xs[seen], ys[seen], np.full(seen.sum(), p), tan, hit[seen, :2]]))
    error = np.concatenate(out) if out else np.zeros(0)
    if not detail:
        return error
    w = np.concatenate(where) if where else np.zeros((0, 6))
    return {"error": error, "x": w[:, 0], "y": w[:, 1], "frame": w[:, 2].astype(int), "tan": w[:, 3],
            "hit_x": w[:, 4], "hit_y": w[:, 5]}
