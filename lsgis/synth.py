"""Synthetic surveys: frames rendered from a procedural seafloor with known poses.

The renderer is deliberately independent of :mod:`lsgis.geometry`: it casts
the four corner rays with SciPy's Euler rotations and intersects them with
the seafloor, and maps pixels with the homography OpenCV fits to those four
points. A convention error in the mosaic's geometry therefore shows as
misregistration against the ground truth instead of cancelling out.

The seafloor is a periodic, band-limited noise texture (FFT-filtered), so
it can be sampled exactly anywhere with wrap-around and needs no storage
proportional to the survey area.
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from scipy.spatial.transform import Rotation

from .camera import Camera, camera_from_fov, camera_to_dict, undistort_points
from .errors import OptionError
from .fixes import write_fixes
from .navigation import Navigation, write_navigation

#: Image formats ``synth`` writes, with OpenCV encoder flags.
IMAGE_FORMATS = {
    "png": [cv2.IMWRITE_PNG_COMPRESSION, 1],
    "jpg": [cv2.IMWRITE_JPEG_QUALITY, 95],
    "tif": [],
}


@dataclass
class SynthOptions:
    """Parameters of a synthetic survey (all lengths in metres, angles in degrees)."""

    frames: int = 100
    width: int = 576
    height: int = 384
    hfov_deg: float = 45.0
    vfov_deg: float = 31.0
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    distortion: tuple | None = None
    lever_arm: tuple = (0.0, 0.0, 0.0)
    altitude: float = 8.0
    altitude_wobble: float = 0.5
    attitude_deg: float = 0.0
    crab_deg: float = 0.0
    spacing: float = 3.0
    line_spacing: float = 5.0
    frames_per_line: int | None = None
    origin: tuple = (564300.0, 4127100.0)
    crs: str = "EPSG:32625"
    colour: bool = False
    bits: int = 8
    image_format: str = "png"
    texture_cell: float | None = None
    texture_size: int = 2048
    seed: int = 0
    degrees: bool = False
    truth: bool = True
    #: "lawnmower" (north-south lines) or "grid" (the same, then east-west lines crossing them).
    pattern: str = "lawnmower"
    #: Navigation errors: the frames are rendered from the true poses, and
    #: ``navigation.txt`` records these corrupted ones (``navigation_true.txt``
    #: keeps the truth). Position drift is a random walk whose standard
    #: deviation reaches ``nav_drift`` metres at the last frame.
    nav_drift: float = 0.0
    heading_noise_deg: float = 0.0
    attitude_noise_deg: float = 0.0
    altitude_noise: float = 0.0
    #: Absolute fixes (``fixes.txt``: image x y sigma_m) every this many frames, 0 = none.
    fix_every: int = 0
    fix_sigma: float = 0.1

    def camera(self) -> Camera:
        """The survey's camera."""
        kw = {"lever_arm": tuple(self.lever_arm), "distortion": self.distortion}
        if self.fx is not None:
            return Camera(self.width, self.height, self.fx, self.fy or self.fx, self.cx, self.cy, **kw)
        return camera_from_fov(self.width, self.height, self.hfov_deg, self.vfov_deg, **kw)


def make_texture(size: int, seed: int = 0, bands: int = 1, min_wavelength: float = 6.0) -> np.ndarray:
    """Periodic band-limited noise, float32 in [0, 1], shape (size, size[, bands]).

    The spectrum falls as 1/f (natural-looking) and is cut smoothly below
    ``min_wavelength`` texels, so bilinear sampling of it is accurate.
    """
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(size)
    fr = np.hypot(f[:, None], f[None, :])
    cutoff = 1.0 / min_wavelength
    gain = np.where(fr > 0, 1.0 / np.maximum(fr, 1.0 / size), 0.0) * np.exp(-((fr / cutoff) ** 4))
    out = []
    base = None
    for b in range(bands):
        noise = np.fft.ifft2(np.fft.fft2(rng.standard_normal((size, size))) * gain).real
        # Colour bands share most of their structure, as real seafloor does.
        base = noise if base is None else base
        band = noise if b == 0 else 0.7 * base + 0.3 * noise
        lo, hi = np.percentile(band, [0.5, 99.5])
        out.append(np.clip((band - lo) / (hi - lo), 0, 1).astype(np.float32))
    return out[0] if bands == 1 else np.stack(out, axis=-1)


@dataclass
class Seafloor:
    """The texture placed on the map: texel (0, 0)'s top-left corner at ``origin``."""

    texture: np.ndarray
    cell: float
    origin: tuple

    @property
    def period(self) -> float:
        return self.texture.shape[0] * self.cell

    def texel_matrix(self, near_x: float, near_y: float) -> np.ndarray:
        """Map -> OpenCV texel coordinates, origin shifted by whole periods near a point.

        Keeps coordinates small: OpenCV's fixed-point warp overflows past ~6e7.
        """
        p = self.period
        ox = self.origin[0] + math.floor((near_x - self.origin[0]) / p) * p
        oy = self.origin[1] + math.ceil((near_y - self.origin[1]) / p) * p
        c = self.cell
        return np.array([[1 / c, 0, -ox / c - 0.5], [0, -1 / c, oy / c - 0.5], [0, 0, 1]])

    def sample(self, transform: Affine, width: int, height: int) -> np.ndarray:
        """The seafloor on a north-up grid (pixel centres), float32 in [0, 1]."""
        x0, y0 = transform.c, transform.f
        A = np.array([[transform.a, 0, x0 + 0.5 * transform.a], [0, transform.e, y0 + 0.5 * transform.e],
                      [0, 0, 1]])
        M = self.texel_matrix(x0, y0) @ A
        return cv2.warpPerspective(self.texture, M, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_WRAP)


def _track_lines(n, per_line, spacing, line_spacing, origin, east_west=False):
    """Reference points and base headings of ``n`` frames on back-and-forth lines."""
    i = np.arange(n)
    line, k = i // per_line, i % per_line
    forward = line % 2 == 0
    along = np.where(forward, k, per_line - 1 - k) * spacing
    across = line * line_spacing
    if east_west:
        return origin[0] + along, origin[1] + across, np.where(forward, math.pi / 2, 3 * math.pi / 2), line
    return origin[0] + across, origin[1] + along, np.where(forward, 0.0, math.pi), line


def lawnmower(opts: SynthOptions, rng) -> dict:
    """True poses of the survey: reference point, attitude (radians).

    ``pattern="lawnmower"``: north-south lines. ``"grid"``: half the frames on
    north-south lines, then the rest on east-west lines across the same area,
    so that every east-west line crosses every north-south one (crossovers).
    """
    n = opts.frames
    if opts.pattern not in ("lawnmower", "grid"):
        raise OptionError("--pattern: lawnmower or grid")
    n_ns = n if opts.pattern == "lawnmower" else (n + 1) // 2
    per_line = opts.frames_per_line or max(2, int(round(math.sqrt(n_ns * opts.line_spacing / opts.spacing))))
    x, y, heading, line = _track_lines(n_ns, per_line, opts.spacing, opts.line_spacing, opts.origin)
    if n > n_ns:
        width = (line.max()) * opts.line_spacing
        height = (per_line - 1) * opts.spacing
        per_ew = max(2, int(width / opts.spacing) + 1)
        lines_ew = max(1, math.ceil((n - n_ns) / per_ew))
        ew_spacing = height / max(1, lines_ew - 1) if lines_ew > 1 else 0.0
        xe, ye, he, le = _track_lines(n - n_ns, per_ew, opts.spacing, ew_spacing, opts.origin, east_west=True)
        x, y, heading = np.concatenate([x, xe]), np.concatenate([y, ye]), np.concatenate([heading, he])
        line = np.concatenate([line, le + line.max() + 1])
    t = np.arange(n) / max(1, per_line)

    def smooth(amplitude):
        if amplitude == 0:
            return np.zeros(n)
        phases = rng.uniform(0, 2 * math.pi, 3)
        return amplitude * (0.6 * np.sin(2.1 * t + phases[0]) + 0.3 * np.sin(5.3 * t + phases[1])
                            + 0.1 * np.sin(11.7 * t + phases[2]))

    heading = (heading + np.radians(smooth(opts.crab_deg))) % (2 * math.pi)
    pitch = np.radians(smooth(opts.attitude_deg))
    roll = np.radians(smooth(opts.attitude_deg))
    altitude = opts.altitude + smooth(opts.altitude_wobble)
    return {"x": x, "y": y, "altitude": altitude, "heading": heading, "pitch": pitch, "roll": roll}


def corrupt_navigation(opts: SynthOptions, pose: dict, rng) -> dict:
    """The poses a navigation system would have recorded: truth plus drift and noise.

    Positions drift as a random walk (standard deviation ``nav_drift`` at the
    last frame); heading, pitch/roll and altitude get white noise.
    """
    n = len(pose["x"])
    step = opts.nav_drift / math.sqrt(max(1, n))
    drift = np.cumsum(rng.normal(0.0, step, (n, 2)), axis=0)
    noisy = dict(pose)
    noisy["x"] = pose["x"] + drift[:, 0]
    noisy["y"] = pose["y"] + drift[:, 1]
    noisy["heading"] = (pose["heading"] + np.radians(rng.normal(0.0, opts.heading_noise_deg, n))) % (2 * math.pi)
    noisy["pitch"] = pose["pitch"] + np.radians(rng.normal(0.0, opts.attitude_noise_deg, n))
    noisy["roll"] = pose["roll"] + np.radians(rng.normal(0.0, opts.attitude_noise_deg, n))
    noisy["altitude"] = pose["altitude"] + rng.normal(0.0, opts.altitude_noise, n)
    return noisy


def _noisy(opts: SynthOptions) -> bool:
    return bool(opts.nav_drift or opts.heading_noise_deg or opts.attitude_noise_deg or opts.altitude_noise)


def ray_cast_image_to_map(camera: Camera, pose: dict, k: int):
    """Homography image (raster pixels) -> map offsets from a centre, for frame ``k``.

    Returns ``(G, centre)``: ``G`` maps raster pixels to map metres minus ``centre``,
    found by casting the four corner rays.

    Independent of :mod:`lsgis.geometry`: SciPy builds the attitude, and the
    camera mounting is written as axis images (x_c -> starboard, y_c -> aft).
    """
    R_nb = Rotation.from_euler("ZYX", [pose["heading"][k], pose["pitch"][k], pose["roll"][k]]).as_matrix()
    lever = R_nb @ np.asarray(camera.lever_arm, float)
    centre = np.array([pose["y"][k] + lever[0], pose["x"][k] + lever[1], -(pose["altitude"][k] - lever[2])])
    corners = np.array([[0, 0], [camera.width, 0], [camera.width, camera.height], [0, camera.height]], float)
    # Ray in camera axes (right, down, forward-looking), then camera axes in body axes.
    rays_c = np.column_stack([(corners[:, 0] - camera.cx) / camera.fx, (corners[:, 1] - camera.cy) / camera.fy,
                              np.ones(4)])
    starboard, aft, down = np.array([0, 1, 0.0]), np.array([-1, 0, 0.0]), np.array([0, 0, 1.0])
    rays_b = rays_c[:, :1] * starboard + rays_c[:, 1:2] * aft + rays_c[:, 2:3] * down
    rays_n = rays_b @ R_nb.T
    t = -centre[2] / rays_n[:, 2]
    if np.any(t <= 0):
        raise OptionError(f"synth: frame {k} would see the horizon; lower --attitude-deg")
    ground = centre + t[:, None] * rays_n  # NED, down = 0 on the seafloor
    map_xy = np.column_stack([ground[:, 1], ground[:, 0]])
    return cv2.getPerspectiveTransform(corners.astype(np.float32),
                                       (map_xy - map_xy.mean(0)).astype(np.float32)), map_xy.mean(0)


def _render(camera, seafloor, pose, k, ideal_maps, scale, dtype):
    G, centre = ray_cast_image_to_map(camera, pose, k)
    # G maps raster pixels to map offsets from ``centre`` (kept small for float32).
    shift = np.array([[1, 0, centre[0]], [0, 1, centre[1]], [0, 0, 1.0]])
    from_cv = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    M = seafloor.texel_matrix(*centre) @ shift @ G.astype(np.float64) @ from_cv
    if ideal_maps is None:
        img = cv2.warpPerspective(seafloor.texture, M, camera.size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_WRAP)
    else:
        u, v = ideal_maps
        w = M[2, 0] * u + M[2, 1] * v + M[2, 2]
        mx = ((M[0, 0] * u + M[0, 1] * v + M[0, 2]) / w).astype(np.float32)
        my = ((M[1, 0] * u + M[1, 1] * v + M[1, 2]) / w).astype(np.float32)
        img = cv2.remap(seafloor.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return np.clip(np.rint(img * scale), 0, scale).astype(dtype)


def _ideal_pixel_maps(camera: Camera):
    """For a distorted camera: each sensor pixel's ideal (undistorted) OpenCV coordinates."""
    if camera.distortion is None:
        return None
    jj, ii = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    ideal = undistort_points(camera, np.stack([ii.ravel(), jj.ravel()], -1))
    return ideal[:, 0].reshape(ii.shape), ideal[:, 1].reshape(ii.shape)


def make_survey(out_dir, opts: SynthOptions | None = None, progress=None) -> dict:
    """Render a synthetic survey into ``out_dir``.

    Writes ``images/``, ``navigation.txt`` (Table A1 layout), ``camera.json``,
    ``truth.tif`` (the seafloor over the survey as a GeoTIFF, when
    ``opts.truth``) and ``synth.json`` (the options, from which
    :func:`load_seafloor` regenerates the seafloor exactly).

    Returns
    -------
    dict with the paths written and the :class:`Seafloor`.
    """
    opts = opts or SynthOptions()
    if opts.frames < 1:
        raise OptionError("--frames: must be at least 1")
    if opts.image_format not in IMAGE_FORMATS:
        raise OptionError(f"--format: one of {', '.join(IMAGE_FORMATS)}")
    if opts.bits not in (8, 16):
        raise OptionError("--bits: 8 or 16")
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    camera = opts.camera()
    rng = np.random.default_rng(opts.seed)
    pose = lawnmower(opts, rng)
    gsd = opts.altitude / math.sqrt(camera.fx * camera.fy)
    cell = opts.texture_cell or gsd / 2.0
    seafloor = Seafloor(make_texture(opts.texture_size, opts.seed, 3 if opts.colour else 1), cell,
                        (opts.origin[0] - 50.0, opts.origin[1] + 50.0))
    scale, dtype = (255.0, np.uint8) if opts.bits == 8 else (65535.0, np.uint16)
    ideal = _ideal_pixel_maps(camera)
    names = [f"images/frame_{k:05d}.{opts.image_format}" for k in range(opts.frames)]
    flags = IMAGE_FORMATS[opts.image_format]

    def render_one(k):
        img = _render(camera, seafloor, pose, k, ideal, scale, dtype)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(out / names[k]), img, flags):
            raise OptionError(f"synth: cannot write {out / names[k]}")

    with concurrent.futures.ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        for done, _ in enumerate(pool.map(render_one, range(opts.frames)), start=1):
            if progress is not None and (done % 50 == 0 or done == opts.frames):
                progress(done / opts.frames, f"rendered {done}/{opts.frames} frames")

    def navigation(p):
        return Navigation(names, p["x"], p["y"], p["altitude"], p["heading"], p["pitch"], p["roll"],
                          np.arange(opts.frames) + 2, degrees=opts.degrees, base_dir=out)

    # A separate stream, so adding noise does not change the rendered frames.
    noise_rng = np.random.default_rng([opts.seed, 1])
    recorded = corrupt_navigation(opts, pose, noise_rng) if _noisy(opts) else pose
    write_navigation(out / "navigation.txt", navigation(recorded))
    (out / "camera.json").write_text(json.dumps(camera_to_dict(camera), indent=1) + "\n")
    crs = rasterio.crs.CRS.from_user_input(opts.crs)
    paths = {"dir": out, "navigation": out / "navigation.txt", "camera": out / "camera.json",
             "seafloor": seafloor, "pose": pose, "recorded": recorded}
    if _noisy(opts):
        write_navigation(out / "navigation_true.txt", navigation(pose))
        paths["navigation_true"] = out / "navigation_true.txt"
    if opts.fix_every > 0:
        paths["fixes"] = out / "fixes.txt"
        every = np.arange(0, opts.frames, opts.fix_every)
        noise = noise_rng.normal(0.0, opts.fix_sigma, (len(every), 2))
        write_fixes(paths["fixes"], [names[k] for k in every], pose["x"][every] + noise[:, 0],
                    pose["y"][every] + noise[:, 1], opts.fix_sigma)
    if opts.truth:
        margin = 0.6 * opts.altitude + 2.0
        xmin, xmax = pose["x"].min() - margin, pose["x"].max() + margin
        ymin, ymax = pose["y"].min() - margin, pose["y"].max() + margin
        w, h = int((xmax - xmin) / cell) + 1, int((ymax - ymin) / cell) + 1
        if w * h <= 200e6:
            transform = Affine(cell, 0, xmin, 0, -cell, ymax)
            truth = seafloor.sample(transform, w, h)
            truth = np.clip(np.rint(truth * scale), 0, scale).astype(dtype)
            bands = truth[None] if truth.ndim == 2 else np.moveaxis(truth, -1, 0)
            with rasterio.open(out / "truth.tif", "w", driver="GTiff", width=w, height=h, count=bands.shape[0],
                               dtype=dtype, crs=crs, transform=transform, compress="DEFLATE", tiled=True) as dst:
                dst.write(bands)
            paths["truth"] = out / "truth.tif"
    meta = asdict(opts)
    meta["texture_cell"] = cell
    meta["texture_origin"] = list(seafloor.origin)
    (out / "synth.json").write_text(json.dumps(meta, indent=1) + "\n")
    return paths


def load_seafloor(survey_dir) -> Seafloor:
    """The seafloor of a survey written by :func:`make_survey`, regenerated from ``synth.json``.

    The texture is a pure function of its seed and size, so it is not stored.
    """
    meta = json.loads((Path(survey_dir) / "synth.json").read_text())
    texture = make_texture(meta["texture_size"], meta["seed"], 3 if meta["colour"] else 1)
    return Seafloor(texture, meta["texture_cell"], tuple(meta["texture_origin"]))


def overlapping_pairs(camera: Camera, truth: Navigation, min_overlap: float = 0.2) -> np.ndarray:
    """Frame pairs whose TRUE footprints share at least ``min_overlap`` of a frame, shape (P, 2)."""
    import shapely

    from .geometry import frame_footprints, frame_homography

    H = frame_homography(camera, truth.x, truth.y, truth.altitude, truth.heading, truth.pitch, truth.roll)
    polygons = shapely.polygons(frame_footprints(camera, H))
    a, b = shapely.STRtree(polygons).query(polygons, predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    shared = shapely.area(shapely.intersection(polygons[a], polygons[b]))
    ok = shared >= min_overlap * np.minimum(shapely.area(polygons[a]), shapely.area(polygons[b]))
    return np.column_stack([a[ok], b[ok]])


def pair_misalignment(camera: Camera, nav: Navigation, truth: Navigation, pairs, grid: int = 5) -> np.ndarray:
    """How far apart a mosaic built from ``nav`` puts the same seafloor point seen in two frames, m.

    For each pair (a, b), a grid of pixels of frame a is carried to the
    seafloor and into frame b with the TRUE poses (so the two pixels see the
    same point); then both are placed on the map with ``nav``'s poses. The
    result is each pair's median distance between the two placements over the
    grid points that fall inside frame b.
    """
    from .geometry import apply_homography, frame_homography

    def homographies(n):
        return frame_homography(camera, n.x, n.y, n.altitude, n.heading, n.pitch, n.roll)

    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    Ht, Hn = homographies(truth), homographies(nav)
    u, v = np.meshgrid((np.arange(grid) + 0.5) / grid * camera.width, (np.arange(grid) + 0.5) / grid * camera.height)
    uv = np.column_stack([u.ravel(), v.ravel()])
    a, b = pairs[:, 0], pairs[:, 1]
    ground = apply_homography(np.linalg.inv(Ht[a]), uv)                  # (P, G, 2) true seafloor points
    uv_b = apply_homography(Ht[b], ground)                               # where frame b sees them
    inside = (uv_b[..., 0] >= 0) & (uv_b[..., 0] <= camera.width) & (uv_b[..., 1] >= 0) \
        & (uv_b[..., 1] <= camera.height)
    placed_a = apply_homography(np.linalg.inv(Hn[a]), uv)
    placed_b = apply_homography(np.linalg.inv(Hn[b]), uv_b)
    distance = np.where(inside, np.hypot(*(placed_a - placed_b).transpose(2, 0, 1)), np.nan)
    return np.nanmedian(distance, axis=1)


def position_error(camera: Camera, nav: Navigation, truth: Navigation) -> np.ndarray:
    """Distance between where ``nav`` and the truth put each frame's principal point on the seafloor, m."""
    from .geometry import frame_homography, principal_points_on_seafloor

    def ground(n):
        return principal_points_on_seafloor(camera, frame_homography(camera, n.x, n.y, n.altitude, n.heading,
                                                                     n.pitch, n.roll))
    return np.hypot(*(ground(nav) - ground(truth)).T)


def _block_shift(truth, data, window, iterations=4):
    """Sub-pixel shift of ``data`` against ``truth``: phase correlation, then Lucas-Kanade.

    Phase correlation whitens the spectrum, so the frequencies where the two
    images differ only by interpolation blur dominate its noise (~0.1 px on
    32-px blocks); Gauss-Newton on the intensities weights by gradient energy
    and settles to ~0.01 px on the same blocks.
    """
    (dx, dy), _ = cv2.phaseCorrelate(truth, data, window)
    b = truth.shape[0]
    core = (slice(4, b - 4), slice(4, b - 4))
    d = data[core]
    for _ in range(iterations):
        M = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy]])
        moved = cv2.warpAffine(truth, M, (b, b), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)[core]
        gy, gx = np.gradient(moved)
        A = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]])
        rhs = -np.array([np.sum(gx * (d - moved)), np.sum(gy * (d - moved))])
        if abs(np.linalg.det(A)) < 1e-12:
            break
        step = np.linalg.solve(A, rhs)
        dx, dy = dx - step[0], dy - step[1]
        if np.hypot(*step) < 1e-4:
            break
    return dx, dy


def georeferencing_error(mosaic_path, seafloor: Seafloor, block: int = 64, min_valid: float = 1.0) -> np.ndarray:
    """Per-block misregistration of a mosaic against the synthetic seafloor, in mosaic pixels.

    The seafloor is sampled at the mosaic's own pixel centres, and each fully
    valid ``block`` x ``block`` block's shift against it is estimated
    (:func:`_block_shift`): the shift's length is that block's error.

    Returns
    -------
    ndarray of shift lengths, one per block (empty if no block is valid).
    """
    with rasterio.open(mosaic_path) as src:
        data = src.read(1).astype(np.float64)
        valid = src.read_masks(1) > 0
        truth = seafloor.sample(src.transform, src.width, src.height)
        scale = np.iinfo(src.dtypes[0]).max if np.issubdtype(np.dtype(src.dtypes[0]), np.integer) else 1.0
    if truth.ndim == 3:
        truth = truth[..., 0]
    truth = truth.astype(np.float64) * scale
    window = cv2.createHanningWindow((block, block), cv2.CV_64F)
    errors = []
    for r in range(0, data.shape[0] - block + 1, block):
        for c in range(0, data.shape[1] - block + 1, block):
            if valid[r:r + block, c:c + block].mean() < min_valid:
                continue
            dx, dy = _block_shift(truth[r:r + block, c:c + block], data[r:r + block, c:c + block], window)
            errors.append(math.hypot(dx, dy))
    return np.array(errors)
