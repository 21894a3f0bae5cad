"""Synthetic surveys: frames rendered from a procedural seafloor with known poses.

The renderer is deliberately independent of :mod:`lsgis.core.geometry`: it casts
the four corner rays with SciPy's Euler rotations and intersects them with
the seafloor, and maps pixels with the homography OpenCV fits to those four
points. A convention error in the mosaic's geometry therefore shows as
misregistration against the ground truth instead of cancelling out.

The seafloor is a periodic, band-limited noise texture (FFT-filtered), so
it can be sampled exactly anywhere with wrap-around and needs no storage
proportional to the survey area.

Realistic surveys (any of the lighting, water, camera, seabed or relief
options of :class:`SynthOptions` set; :func:`realistic_options` gives a
typical lamp-lit survey) take a second path: every pixel's ray is cast onto
the seafloor (:mod:`lsgis.testing.scene`: a height field when there is relief, the
plane z = 0 otherwise), lit by the vehicle's lamps through attenuating,
scattering water, then vignetted, auto-exposed, made noisy and encoded.
With every such option at its default the output is bit-for-bit that of
the idealised renderer.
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
import shapely
from affine import Affine
from scipy.spatial.transform import Rotation

from lsgis.core.altimeter import ALTIMETERS
from lsgis.core.camera import Camera, camera_from_fov, undistort_points
from lsgis.core.geometry import apply_homography, frame_footprints, frame_homography, principal_points_on_seafloor
from lsgis.core.navigation import DEPTH_RANGE, Navigation
from lsgis.core.relief import altimeter_reading
from lsgis.errors import OptionError, OutputError
from lsgis.io.camera import camera_to_dict
from lsgis.io.dem import dem_tags
from lsgis.io.fixes import write_fixes
from lsgis.io.navigation import write_navigation
from lsgis.io.output import atomic_path
from lsgis.results import plain
from lsgis.testing.scene import Layer, Lighting, Seabed, Terrain, beam_exponent, feature_volume, vignetting_factor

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
    # --- Realistic rendering (module docstring; docs/synth.md). Defaults: the idealised survey. ---
    #: Lamp positions in body axes (forward, starboard, down), m; empty: uniform light, no shading.
    lamps: tuple = ()
    #: Half-angle at which each lamp's cos^n beam falls to half power, degrees.
    lamp_beam_deg: float = 50.0
    #: Each beam's axis tipped from straight down toward the camera by this much, degrees.
    lamp_tilt_deg: float = 0.0
    #: Each lamp's on-axis intensity: irradiance power / r² at normal incidence (12.5: two lamps give
    #: about 1 on a flat seafloor 5 m below them).
    lamp_power: float = 12.5
    #: Water attenuation per channel (R, G, B; greyscale uses G), 1/m, over lamp -> seafloor -> camera.
    attenuation: tuple = (0.0, 0.0, 0.0)
    #: Volume scattering coefficient of the lamps' light into the camera (1/m/sr); 0: clear water.
    backscatter: float = 0.0
    #: Lens fall-off: cos^(4 * vignetting) of the angle off the optical axis.
    vignetting: float = 0.0
    #: Scale each frame so its mean is ``exposure_target`` of full scale (gains in synth.json).
    auto_exposure: bool = False
    exposure_target: float = 0.4
    #: Fixed gain on the scene radiance when ``auto_exposure`` is off.
    exposure: float = 1.0
    #: Sensor noise: standard deviation in DN at half scale (read noise sigma/2, plus shot noise).
    noise: float = 0.0
    #: Write frames as JPEG at this quality (whatever ``image_format`` says); None: ``image_format``.
    jpeg_quality: int | None = None
    #: Albedo model: "texture" (the noise texture, as idealised surveys) or "basalt".
    seabed: str = "texture"
    #: Fraction of the area under smooth, low-texture sand patches.
    sand: float = 0.0
    #: Relief, m: hills plus a scarp of this height; frames then ray-cast onto the height field.
    relief: float = 0.0
    relief_seed: int | None = None
    #: Pixel size of albedo.tif (dem.tif: 4x), m; None: the frames' nadir ground sampling distance.
    albedo_cell: float | None = None
    # --- Under relief only (RELIEF_FIELDS; docs/synth.md): the sea-surface datum and the altimeter. ---
    #: Depth of the mean plane below the sea surface, m: the navigation's ``depth`` is this minus the
    #: reference point's height, and dem.tif's elevations are relative to the sea surface.
    seafloor_depth: float = 1700.0
    #: Gaussian noise (sigma, m) on the recorded depth (navigation.txt; navigation_true.txt keeps the truth).
    depth_noise: float = 0.0
    #: What the recorded altitude is: a key of :data:`lsgis.core.altimeter.ALTIMETERS` ("vertical": the
    #: vertical range to the seafloor; "dvl": a 4-beam Janus DVL's mean slant range x cos 30°).
    altimeter: str = "vertical"
    #: Steep features on the relief (:data:`RELIEF_FEATURES`; only with relief, recorded only when set):
    #: "boulders" (6-12 rounded bumps 0.3-0.8 m tall) and "chimney" (one vent column 2-4 m tall).
    relief_features: tuple = ()

    def camera(self) -> Camera:
        """The survey's camera."""
        kw = {"lever_arm": tuple(self.lever_arm), "distortion": self.distortion}
        if self.fx is not None:
            return Camera(self.width, self.height, self.fx, self.fy or self.fx, self.cx, self.cy, **kw)
        return camera_from_fov(self.width, self.height, self.hfov_deg, self.vfov_deg, **kw)


#: SynthOptions fields of realistic rendering: any one away from its default selects it.
REALISTIC_FIELDS = ("lamps", "lamp_beam_deg", "lamp_tilt_deg", "lamp_power", "attenuation", "backscatter",
                    "vignetting", "auto_exposure", "exposure_target", "exposure", "noise", "jpeg_quality",
                    "seabed", "sand", "relief", "relief_seed", "albedo_cell")
#: SynthOptions fields that mean something only under relief (no realistic rendering of their own):
#: recorded in synth.json only with relief, refused off their defaults without it.
RELIEF_FIELDS = ("seafloor_depth", "depth_noise", "altimeter")
#: What ``relief_features`` may hold (docs/synth.md).
RELIEF_FEATURES = ("boulders", "chimney")
#: The chimney: wall (smootherstep shoulder) width and the range its radius is drawn from, m.
CHIMNEY_WALL = 0.25
CHIMNEY_RADIUS = (0.35, 0.5)


def is_realistic(opts: SynthOptions) -> bool:
    """Whether ``opts`` asks for realistic rendering (any realistic field off its default)."""
    base = SynthOptions()
    return any(_as_list(getattr(opts, f)) != _as_list(getattr(base, f)) for f in REALISTIC_FIELDS)


def _as_list(value):
    if isinstance(value, (tuple, list)):
        return [_as_list(v) for v in value]
    return value


def realistic_options(**overrides) -> SynthOptions:
    """A typical lamp-lit colour survey; keyword arguments override any field.

    Two lamps 0.4 m either side of the camera and 0.3 m forward of it, beams
    tipped 10° toward it; red-eating water with backscatter; vignetting,
    auto-exposure, sensor noise and JPEG at quality 85; basalt with 30 % sand
    patches; north-south lines crossed by east-west ones at ~5 m altitude,
    384 x 256 frames.
    """
    base = dict(frames=120, width=384, height=256, altitude=5.0, attitude_deg=2.0,
                crab_deg=3.0, spacing=1.2, line_spacing=3.0, pattern="grid", colour=True,
                lamps=((0.3, -0.4, 0.0), (0.3, 0.4, 0.0)), lamp_tilt_deg=10.0,
                attenuation=(0.25, 0.06, 0.045), backscatter=0.001, vignetting=0.5, auto_exposure=True,
                noise=2.0, jpeg_quality=85, seabed="basalt", sand=0.3)
    base.update(overrides)
    names = set(SynthOptions.__dataclass_fields__)
    unknown = sorted(set(base) - names)
    if unknown:
        raise OptionError("realistic_options", f"unknown option {unknown[0]!r}")
    return SynthOptions(**base)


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


def fine_texture(size: int, seed: int = 0, min_wavelength: float = 3.0, max_wavelength: float = 16.0) -> np.ndarray:
    """Periodic band-pass noise, float32 in [0, 1]: a flat spectrum between the two wavelengths (texels).

    The fine, high-contrast structure of rock (cracks, vesicles, grain) that
    feature detectors find in real frames; a 1/f texture alone has little of it.
    """
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(size)
    fr = np.hypot(f[:, None], f[None, :])
    gain = np.exp(-((fr * min_wavelength) ** 4)) * (1.0 - np.exp(-((fr * max_wavelength) ** 2)))
    band = np.fft.ifft2(np.fft.fft2(rng.standard_normal((size, size))) * gain).real
    lo, hi = np.percentile(band, [0.5, 99.5])
    return np.clip((band - lo) / (hi - lo), 0, 1).astype(np.float32)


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
        raise OptionError("pattern", "lawnmower or grid")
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


def check_relief_fields(opts: SynthOptions) -> None:
    """Refuse the relief-only options (:data:`RELIEF_FIELDS`) outside their meaning, naming the field."""
    if opts.altimeter not in ALTIMETERS:
        raise OptionError("altimeter", f"{opts.altimeter!r} is not one of {', '.join(ALTIMETERS)}")
    if not math.isfinite(opts.seafloor_depth):
        raise OptionError("seafloor_depth", f"{opts.seafloor_depth} is not a depth in metres")
    if not (math.isfinite(opts.depth_noise) and opts.depth_noise >= 0):
        raise OptionError("depth_noise", f"{opts.depth_noise} must be a sigma >= 0 m")
    features = relief_features(opts)
    if opts.relief <= 0:
        base = SynthOptions()
        for f in RELIEF_FIELDS:
            if getattr(opts, f) != getattr(base, f):
                raise OptionError(f, "needs `relief` > 0 (only a survey with relief has a depth column, a "
                                     "sea-surface datum and a choice of altimeter)")
        if features:
            raise OptionError("relief_features", f"{', '.join(features)}: needs `relief` > 0 (boulders and "
                                                 "the chimney stand on the relief's height field)")


def relief_features(opts: SynthOptions) -> tuple:
    """``opts.relief_features`` checked: a tuple of names from :data:`RELIEF_FEATURES` (a string: comma-separated)."""
    value = opts.relief_features
    names = tuple(n.strip() for n in value.split(",") if n.strip()) if isinstance(value, str) else tuple(value)
    for name in names:
        if name not in RELIEF_FEATURES:
            raise OptionError("relief_features", f"{name!r} is not one of {', '.join(RELIEF_FEATURES)}")
    return names


def altimeter_altitude(terrain: Terrain, pose: dict, altimeter: str = "vertical") -> np.ndarray:
    """What the altimeter at each frame's reference point reads over ``terrain``, m.

    ``pose`` holds the reference point's map position ``x``, ``y`` and its
    ``height`` above the mean plane, and the attitude (radians).
    ``"vertical"``: the height minus the terrain's height below the point
    (exact); otherwise :func:`lsgis.core.relief.altimeter_reading`: each beam
    ray-cast onto the terrain (:meth:`Terrain.intersect`), all frames at once,
    and the slant ranges turned into the instrument's reading.
    """
    x, y, height = (np.asarray(pose[k], float) for k in ("x", "y", "height"))
    if altimeter == "vertical":
        return height - terrain.height(x, y)
    # The library's model of the instrument (what lsgis cog --dem inverts), over the true terrain.
    return altimeter_reading(terrain, x, y, height, pose["heading"], pose["pitch"], pose["roll"], altimeter)


def ray_cast_image_to_map(camera: Camera, pose: dict, k: int):
    """Homography image (raster pixels) -> map offsets from a centre, for frame ``k``.

    Returns ``(G, centre)``: ``G`` maps raster pixels to map metres minus ``centre``,
    found by casting the four corner rays.

    Independent of :mod:`lsgis.core.geometry`: SciPy builds the attitude, and the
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
        raise OptionError("attitude_deg", f"frame {k} would see the horizon; lower it")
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


# Map (x east, y north, z up) from NED (north, east, down): its own inverse.
_NED_TO_MAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class Scene:
    """What a realistic survey's frames are rendered from (all in map coordinates).

    ``terrain`` is None for a flat seafloor (the plane z = 0).
    """

    seabed: Seabed
    terrain: Terrain | None
    opts: SynthOptions

    @property
    def bands(self) -> int:
        return self.seabed.bands

    def height(self, x, y) -> np.ndarray:
        """Seafloor height at map points, m (0 everywhere without relief)."""
        return np.zeros(np.shape(x)) if self.terrain is None else self.terrain.height(x, y)

    def intersect(self, origin, directions) -> np.ndarray:
        """Range along each unit ray (N, 3) from ``origin`` to the seafloor, m."""
        if self.terrain is None:
            return origin[2] / -directions[:, 2]
        return self.terrain.intersect(origin, directions)


def place_features(features, rseed: int, relief: float, centre, angle: float, width: float, survey_xy,
                   pad: float) -> tuple:
    """Boulders and chimney of :class:`Terrain` for ``features`` (names of :data:`RELIEF_FEATURES`).

    The chimney, ``min(4, max(2, 2 relief))`` m tall and 0.7-1 m across,
    stands on the scarp's low side ``3 width`` plus its radius from the
    scarp's line, within 1 m along it of ``centre``. 6-12 boulders (as many as
    fit, 0.3-0.8 m tall, 0.5-1.5 m across, no taller than 0.8 of their width)
    are scattered over the survey's box ``survey_xy`` widened by ``pad``, clear
    of each other and of the chimney. Seeded from ``rseed`` (one stream each).

    Returns
    -------
    (boulders, chimney): a tuple of ``(x, y, height, radius)`` and ``(x, y, height, radius, wall)`` or None
    """
    chimney = None
    along, across = (math.cos(angle), math.sin(angle)), (-math.sin(angle), math.cos(angle))
    if "chimney" in features:
        rng = np.random.default_rng([rseed, 5])
        radius = float(rng.uniform(*CHIMNEY_RADIUS))
        d, s = -(3.0 * width + radius), float(rng.uniform(-1.0, 1.0))
        chimney = (centre[0] + d * across[0] + s * along[0], centre[1] + d * across[1] + s * along[1],
                   min(4.0, max(2.0, 2.0 * relief)), radius, CHIMNEY_WALL)
    boulders = []
    if "boulders" in features:
        rng = np.random.default_rng([rseed, 4])
        x, y = (np.asarray(v, float) for v in survey_xy)
        lo, hi = (float(x.min()) - pad, float(y.min()) - pad), (float(x.max()) + pad, float(y.max()) + pad)
        wanted = int(rng.integers(6, 13))
        for _ in range(40 * wanted):
            if len(boulders) == wanted:
                break
            bx, by = float(rng.uniform(lo[0], hi[0])), float(rng.uniform(lo[1], hi[1]))
            height = float(rng.uniform(0.3, 0.8))
            radius = float(rng.uniform(max(0.25, height / 1.6), 0.75))
            # Clear of the others (10 cm apart) and of the chimney (20 cm).
            others = [(b[0], b[1], b[3] + 0.1) for b in boulders]
            if chimney is not None:
                others.append((chimney[0], chimney[1], chimney[3] + 0.2))
            if all(math.hypot(bx - ox, by - oy) >= radius + r for ox, oy, r in others):
                boulders.append((bx, by, height, radius))
    return tuple(boulders), chimney


def build_scene(opts: SynthOptions, seafloor: "Seafloor", survey_xy=None, terrain_params=None) -> Scene:
    """The seabed and terrain of a realistic survey.

    The scarp runs through the centre of ``survey_xy`` (x, y arrays), the
    features of ``opts.relief_features`` are placed (:func:`place_features`),
    and the terrain is shifted so that the survey area's mean height is 0; a
    survey's ``synth.json`` records all three (``terrain_params``) so
    :func:`load_scene` rebuilds the same scene.
    """
    bands = seafloor.texture.shape[2] if seafloor.texture.ndim == 3 else 1
    if opts.seabed not in ("texture", "basalt"):
        raise OptionError("seabed", f"{opts.seabed!r} is not one of texture, basalt")
    if not 0.0 <= opts.sand <= 1.0:
        raise OptionError("sand", f"{opts.sand} is not a fraction in [0, 1]")
    rock = Layer(seafloor.texture, seafloor.cell, seafloor.origin)
    seabed = Seabed(rock, bands, opts.seabed, opts.sand)
    if opts.seabed == "basalt":
        # A second, finer and differently sized layer: sharper rock detail, and the
        # combination repeats far less often than the texture alone.
        size = max(256, min(1024, opts.texture_size // 2))
        seabed.detail = Layer(fine_texture(size, opts.seed + 404), 2.07 * seafloor.cell, seafloor.origin)
    if opts.sand > 0:
        patches = make_texture(512, opts.seed + 202, 1, min_wavelength=12.0)
        seabed.patches = Layer(patches, 0.25, seafloor.origin)
        seabed.threshold = float(np.quantile(patches, 1.0 - opts.sand))
        seabed.grain = Layer(make_texture(512, opts.seed + 303, 1, min_wavelength=3.0), seafloor.cell,
                             seafloor.origin)
    terrain = None
    if opts.relief < 0:
        raise OptionError("relief", f"{opts.relief} must not be negative")
    if opts.relief > 0:
        features = relief_features(opts)
        rseed = opts.seed if opts.relief_seed is None else opts.relief_seed
        hills = Layer(make_texture(256, rseed + 101, 1, min_wavelength=16.0), 0.5, seafloor.origin)
        if terrain_params is None:
            x, y = survey_xy
            centre = (0.5 * (float(np.min(x)) + float(np.max(x))), 0.5 * (float(np.min(y)) + float(np.max(y))))
            angle = float(np.random.default_rng([rseed, 3]).uniform(0.0, math.pi))
            width = max(0.05, 0.25 * opts.relief)
            terrain = Terrain(hills, opts.relief, centre, angle, width)
            margin = 0.6 * opts.altitude + 2.0
            gx, gy = np.meshgrid(np.arange(np.min(x) - margin, np.max(x) + margin, 0.25),
                                 np.arange(np.min(y) - margin, np.max(y) + margin, 0.25))
            offset = float(terrain.height(gx, gy).mean())
            # Boulders within a third of the nadir footprint's half-width of the track: in view.
            boulders, chimney = place_features(features, rseed, opts.relief, centre, angle, width, survey_xy,
                                               0.3 * opts.altitude)
            if features:
                # The features' exact volume over the grid's area (its 25 cm samples would miss the chimney's).
                offset += feature_volume(boulders, chimney) / (gx.size * 0.25 ** 2)
            terrain = Terrain(hills, opts.relief, centre, angle, terrain.width, offset, boulders, chimney)
        else:
            chimney = terrain_params.get("chimney")
            terrain = Terrain(hills, opts.relief, tuple(terrain_params["centre"]), terrain_params["angle"],
                              terrain_params["width"], terrain_params["offset"],
                              tuple(tuple(b) for b in terrain_params.get("boulders", ())),
                              None if chimney is None else tuple(chimney))
    return Scene(seabed, terrain, opts)


def load_scene(survey_dir) -> Scene:
    """The scene of a realistic survey written by :func:`make_survey`, rebuilt from ``synth.json``."""
    meta = json.loads((Path(survey_dir) / "synth.json").read_text())
    fields = SynthOptions.__dataclass_fields__
    opts = SynthOptions(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta.items() if k in fields})
    return build_scene(opts, load_seafloor(survey_dir), terrain_params=meta.get("terrain"))


def _pixel_rays(camera: Camera, ideal, stride: int = 1):
    """Normalised ray coordinates (xn, yn) of pixel centres; ``stride`` > 1: a coarse grid for resizing."""
    if stride == 1:
        if ideal is None:
            v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
        else:
            u, v = ideal
        u, v = u + 0.5, v + 0.5
    else:
        cw, ch = max(2, camera.width // stride), max(2, camera.height // stride)
        u, v = np.meshgrid((np.arange(cw) + 0.5) * camera.width / cw, (np.arange(ch) + 0.5) * camera.height / ch)
        if camera.distortion is not None:
            uv = undistort_points(camera, np.column_stack([u.ravel() - 0.5, v.ravel() - 0.5])) + 0.5
            u, v = uv[:, 0].reshape(u.shape), uv[:, 1].reshape(u.shape)
    return (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy


def frame_rays(opts: SynthOptions, camera: Camera, pose: dict, k: int, xn, yn):
    """Camera centre (3,), unit ray directions (N, 3) and the body->map rotation of frame ``k``, map axes.

    ``pose["height"]`` (when present) is the reference point's height above
    the mean plane; otherwise ``pose["altitude"]`` is (flat seafloor).
    """
    R_nb = Rotation.from_euler("ZYX", [pose["heading"][k], pose["pitch"][k], pose["roll"][k]]).as_matrix()
    R = _NED_TO_MAP @ R_nb
    height = pose.get("height", pose["altitude"])[k]
    ref = np.array([pose["x"][k], pose["y"][k], height])
    centre = ref + R @ np.asarray(camera.lever_arm, float)
    # Camera axes (right, down, looking) are body (starboard, aft, down).
    xn, yn = np.ravel(xn), np.ravel(yn)
    # body (-yn, xn, 1) -> map; unit length.
    rays = np.empty((len(xn), 3))
    scale = 1.0 / np.sqrt(1.0 + xn * xn + yn * yn)
    for i in range(3):
        rays[:, i] = (R[i, 2] - R[i, 0] * yn + R[i, 1] * xn) * scale
    if np.any(rays[:, 2] >= -1e-6):
        raise OptionError("synth", f"frame {k} would see the horizon; lower attitude_deg")
    return centre, rays, R, ref


def frame_lighting(opts: SynthOptions, camera: Camera, bands: int, R, ref) -> Lighting:
    """The lamps (map positions, beam axes) and water of one frame."""
    lamps_b = np.asarray(opts.lamps, float).reshape(-1, 3)
    cam_b = np.asarray(camera.lever_arm, float)
    axes_b = np.tile([0.0, 0.0, 1.0], (len(lamps_b), 1))
    tilt = math.radians(opts.lamp_tilt_deg)
    for i, lamp in enumerate(lamps_b):
        toward = (cam_b - lamp)[:2]
        if tilt and np.hypot(*toward) > 0:
            toward = toward / np.hypot(*toward)
            axes_b[i] = [math.sin(tilt) * toward[0], math.sin(tilt) * toward[1], math.cos(tilt)]
    c = np.asarray(opts.attenuation, float)
    if len(c) != 3:
        raise OptionError("attenuation", f"three coefficients (R, G, B), not {len(c)}")
    att = c if bands == 3 else c[1:2]
    return Lighting(ref + lamps_b @ R.T, axes_b @ R.T, opts.lamp_power,
                    beam_exponent(opts.lamp_beam_deg) if len(lamps_b) else 1.0, att, opts.backscatter)


def pixel_rays(camera: Camera, ideal=None) -> tuple:
    """Each pixel's normalised ray coordinates ``(xn, yn)``, for :func:`render_radiance` to reuse over frames."""
    return _pixel_rays(camera, ideal)


def render_radiance(scene: Scene, camera: Camera, pose: dict, k: int, ideal=None, rays=None) -> np.ndarray:
    """Frame ``k``'s radiance at the lens, before exposure: float64 (rows, cols, bands).

    Every pixel's ray is cast onto the seafloor; the albedo there is lit by
    the lamps (or uniformly, irradiance 1, without lamps), attenuated on both
    legs, the backscatter veil (computed on a coarse grid and resized: it is
    smooth) added, and the result vignetted.
    """
    opts = scene.opts
    xn, yn = _pixel_rays(camera, ideal) if rays is None else rays
    centre, dirs, R, ref = frame_rays(opts, camera, pose, k, xn, yn)
    rng_ = scene.intersect(centre, dirs)
    points = centre + rng_[:, None] * dirs
    albedo = scene.seabed.albedo(points[:, 0], points[:, 1])
    lighting = frame_lighting(opts, camera, scene.bands, R, ref)
    if len(lighting.lamps):
        normals = (np.tile([0.0, 0.0, 1.0], (len(points), 1)) if scene.terrain is None
                   else scene.terrain.normal(points[:, 0], points[:, 1]))
        light = lighting.irradiance(points, normals, scene.terrain)
    else:
        light = np.ones((len(points), scene.bands))
    radiance = albedo * light * np.exp(-np.outer(rng_, lighting.attenuation))
    shape = (camera.height, camera.width, scene.bands)
    radiance = radiance.reshape(shape)
    if opts.backscatter > 0 and len(lighting.lamps):
        cx, cy = _pixel_rays(camera, ideal, stride=8)
        c_centre, c_rays, _, _ = frame_rays(opts, camera, pose, k, cx, cy)
        veil = lighting.veil(c_centre, c_rays, scene.intersect(c_centre, c_rays))
        veil = veil.reshape(cx.shape + (scene.bands,)).astype(np.float32)
        veil = cv2.resize(veil, camera.size, interpolation=cv2.INTER_LINEAR)
        radiance = radiance + veil.reshape(shape)
    return radiance * vignetting_factor(xn, yn, opts.vignetting).reshape(camera.height, camera.width, 1)


def expose(opts: SynthOptions, radiance: np.ndarray, k: int, scale: float, dtype) -> tuple:
    """Radiance -> frame pixels (gain, auto-exposure, noise, quantisation); returns (image, gain)."""
    mean = float(radiance.mean())
    gain = opts.exposure_target / mean if opts.auto_exposure and mean > 0 else opts.exposure
    dn = radiance * (gain * scale)
    if opts.noise > 0:
        # Read noise sigma/2 plus shot noise whose variance grows with the signal:
        # the two together give sigma at half scale.
        rng = np.random.default_rng([opts.seed, 2, k])
        var = (0.5 * opts.noise) ** 2 + 0.75 * opts.noise ** 2 * np.clip(dn, 0, None) / (0.5 * scale)
        dn = dn + rng.standard_normal(dn.shape) * np.sqrt(var)
    img = np.clip(np.rint(dn), 0, scale).astype(dtype)
    return (img[..., 0] if img.shape[-1] == 1 else img), gain


def check_realistic(opts: SynthOptions) -> None:
    """Refuse realistic options outside their meaning, naming the field."""
    try:
        lamps = np.asarray(opts.lamps, dtype=float)
    except (TypeError, ValueError):
        raise OptionError("lamps", f"{opts.lamps!r} is not a list of (forward, starboard, down) positions") from None
    if lamps.size and (lamps.ndim != 2 or lamps.shape[1] != 3 or not np.isfinite(lamps).all()):
        raise OptionError("lamps", f"{opts.lamps!r} is not a list of (forward, starboard, down) positions")
    if not 0 < opts.lamp_beam_deg < 90:
        raise OptionError("lamp_beam_deg", f"{opts.lamp_beam_deg} is not between 0 and 90 degrees")
    if not 0 <= opts.lamp_tilt_deg < 90:
        raise OptionError("lamp_tilt_deg", f"{opts.lamp_tilt_deg} is not between 0 and 90 degrees")
    if len(opts.attenuation) != 3 or min(opts.attenuation) < 0:
        raise OptionError("attenuation", f"{opts.attenuation!r} is not three coefficients >= 0 (R, G, B)")
    for name in ("lamp_power", "backscatter", "vignetting", "noise", "exposure"):
        if not getattr(opts, name) >= 0:
            raise OptionError(name, f"{getattr(opts, name)} must not be negative")
    if not 0 < opts.exposure_target <= 1:
        raise OptionError("exposure_target", f"{opts.exposure_target} is not a fraction of full scale in (0, 1]")
    if opts.albedo_cell is not None and not opts.albedo_cell > 0:
        raise OptionError("albedo_cell", f"{opts.albedo_cell} must be positive")


def _survey_bounds(opts: SynthOptions, pose: dict) -> tuple:
    margin = 0.6 * opts.altitude + 2.0
    return (pose["x"].min() - margin, pose["y"].min() - margin, pose["x"].max() + margin,
            pose["y"].max() + margin)


def write_albedo(path, scene: Scene, bounds, cell: float, crs, block_rows: int = 256) -> Path:
    """The true albedo on a north-up grid over ``bounds`` as a float32 GeoTIFF (bands = colour bands).

    Pixel centres sample :meth:`Seabed.albedo` exactly; nodata is NaN (the
    raster covers the survey's bounds; outside it nothing is known).
    """
    xmin, ymin, xmax, ymax = bounds
    w, h = int((xmax - xmin) / cell) + 1, int((ymax - ymin) / cell) + 1
    if w * h > 200e6:
        raise OptionError("albedo_cell", f"{cell} m makes a {w} x {h} albedo.tif; use a larger cell")
    transform = Affine(cell, 0, xmin, 0, -cell, ymax)
    xs = xmin + (np.arange(w) + 0.5) * cell
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", width=w, height=h, count=scene.bands, dtype="float32",
                           crs=crs, transform=transform, nodata=float("nan"), compress="DEFLATE", predictor=3,
                           tiled=True) as dst:
            for r0 in range(0, h, block_rows):
                rows = min(block_rows, h - r0)
                ys = ymax - (r0 + np.arange(rows) + 0.5) * cell
                gx, gy = np.meshgrid(xs, ys)
                a = scene.seabed.albedo(gx, gy).astype(np.float32)
                dst.write(np.moveaxis(a, -1, 0), window=rasterio.windows.Window(0, r0, w, rows))
    return Path(path)


def write_dem(path, scene: Scene, bounds, cell: float, crs, seafloor_depth: float) -> Path:
    """Seafloor elevation on a north-up grid, float32 GeoTIFF: m, positive up, 0 = the sea surface.

    The terrain's height above the mean plane minus ``seafloor_depth`` (the
    mean plane's depth below the sea surface). Tagged ``LSGIS_DEM_CONVENTION=elevation``,
    ``LSGIS_VERTICAL_UNITS=metre``, band unit ``m``: the DEM reader of
    ``lsgis cog --dem`` reads the tag. float32 holds -1700 m to 1.2e-4 m
    (rounding <= 6e-5 m), far below the terrain model's own accuracy.
    """
    xmin, ymin, xmax, ymax = bounds
    w, h = int((xmax - xmin) / cell) + 1, int((ymax - ymin) / cell) + 1
    transform = Affine(cell, 0, xmin, 0, -cell, ymax)
    gx, gy = np.meshgrid(xmin + (np.arange(w) + 0.5) * cell, ymax - (np.arange(h) + 0.5) * cell)
    z = (scene.height(gx, gy) - seafloor_depth).astype(np.float32)
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32", crs=crs,
                           transform=transform, nodata=float("nan"), compress="DEFLATE", predictor=3,
                           tiled=True) as dst:
            dst.write(z[None])
            dst.update_tags(**dem_tags("elevation"))
            dst.set_band_unit(1, "m")
            dst.set_band_description(1, "elevation (m, positive up, 0 = sea surface)")
    return Path(path)


def make_survey(out_dir, opts: SynthOptions | None = None, progress=None, overwrite: bool = True) -> dict:
    """Render a synthetic survey into ``out_dir``.

    Writes ``images/``, ``navigation.txt`` (Table A1 layout), ``camera.json``,
    ``truth.tif`` (the seafloor over the survey as a GeoTIFF, when
    ``opts.truth``) and ``synth.json`` (the options, from which
    :func:`load_seafloor` regenerates the seafloor exactly).

    A realistic survey (:func:`is_realistic`) writes ``albedo.tif`` (the true
    albedo, float32) instead of ``truth.tif``, and ``dem.tif`` (seafloor
    elevation) when it has relief; ``synth.json`` then also records each
    frame's exposure gain (``exposure_gains``) and the terrain.

    Under relief the vehicle's reference point flies at a smooth height above
    the mean plane (``altitude`` plus its wobble) and the navigation's
    ``altitude`` records what an altimeter at that point would
    (``opts.altimeter``, :func:`altimeter_altitude`: the vertical range down to
    the seafloor, or a DVL's reading); its ``depth`` column is the point's
    depth below the sea surface (``seafloor_depth`` minus its height, plus
    ``depth_noise`` in ``navigation.txt``), and ``dem.tif`` is in the same
    sea-surface datum (:func:`write_dem`).

    Returns
    -------
    dict with the paths written and the :class:`Seafloor` (plus ``scene``,
    ``gains`` for realistic surveys).
    """
    # Long: renders one survey's files in order (frames, navigation, camera, truths)
    # from one random state; each file is a call already.
    opts = opts or SynthOptions()
    if opts.frames < 1:
        raise OptionError("frames", "must be at least 1")
    if opts.image_format not in IMAGE_FORMATS:
        raise OptionError("image_format", f"one of {', '.join(IMAGE_FORMATS)}")
    if opts.bits not in (8, 16):
        raise OptionError("bits", "8 or 16")
    realistic = is_realistic(opts)
    if realistic:
        check_realistic(opts)
    check_relief_fields(opts)
    if opts.jpeg_quality is not None and not (1 <= opts.jpeg_quality <= 100 and opts.bits == 8):
        raise OptionError("jpeg_quality", f"{opts.jpeg_quality} needs 8-bit frames and a quality in 1..100")
    out = Path(out_dir)
    if not overwrite and out.is_dir() and any(out.iterdir()):
        raise OutputError(f"{out}: exists and is not empty (`overwrite` renders into it anyway)")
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
    scene = None
    if realistic:
        scene = build_scene(opts, seafloor, (pose["x"], pose["y"]))
        if scene.terrain is not None:
            pose["height"] = pose["altitude"].copy()
            clearance = pose["height"] - scene.terrain.height(pose["x"], pose["y"])
            lowest, what = clearance.min(), f"{opts.relief} m"
            if scene.terrain.has_features:
                # The chimney is narrow: check the track between the frames too.
                tx, ty, th = _track_between_frames(pose)
                lowest = min(lowest, float((th - scene.terrain.height(tx, ty)).min()))
                what += f" with {' and '.join(relief_features(opts))}"
            if lowest < 0.5:
                raise OptionError("relief", f"{what} brings the vehicle within "
                                  f"{lowest:.2f} m of the seafloor; raise altitude")
            pose["depth"] = opts.seafloor_depth - pose["height"]
            if pose["depth"].min() < 0 or pose["depth"].max() > DEPTH_RANGE[1]:
                raise OptionError("seafloor_depth", f"{opts.seafloor_depth} m puts the vehicle at depths "
                                  f"{pose['depth'].min():.2f} to {pose['depth'].max():.2f} m; it must be "
                                  f"under water (depth >= 0) and shallower than {DEPTH_RANGE[1]:g} m")
            pose["altitude"] = clearance if opts.altimeter == "vertical" else \
                altimeter_altitude(scene.terrain, pose, opts.altimeter)
    ext = "jpg" if opts.jpeg_quality is not None else opts.image_format
    names = [f"images/frame_{k:05d}.{ext}" for k in range(opts.frames)]
    flags = [cv2.IMWRITE_JPEG_QUALITY, opts.jpeg_quality] if opts.jpeg_quality is not None \
        else IMAGE_FORMATS[opts.image_format]
    gains = np.ones(opts.frames)
    rays = pixel_rays(camera, ideal) if realistic else None

    def render_one(k):
        if realistic:
            img, gains[k] = expose(opts, render_radiance(scene, camera, pose, k, ideal, rays), k, scale, dtype)
        else:
            img = _render(camera, seafloor, pose, k, ideal, scale, dtype)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(out / names[k]), img, flags):
            raise OptionError("synth", f"cannot write {out / names[k]}")

    with concurrent.futures.ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        for done, _ in enumerate(pool.map(render_one, range(opts.frames)), start=1):
            if progress is not None and (done % 50 == 0 or done == opts.frames):
                progress(done / opts.frames, f"rendered {done}/{opts.frames} frames")

    def navigation(p):
        return Navigation(names, p["x"], p["y"], p["altitude"], p["heading"], p["pitch"], p["roll"],
                          np.arange(opts.frames) + 2, degrees=opts.degrees, base_dir=out, depth=p.get("depth"))

    # A separate stream, so adding noise does not change the rendered frames.
    noise_rng = np.random.default_rng([opts.seed, 1])
    recorded = corrupt_navigation(opts, pose, noise_rng) if _noisy(opts) else pose
    depth_noisy = "depth" in pose and opts.depth_noise > 0
    if depth_noisy:
        # A stream of its own: depth noise changes neither the frames nor the other noise nor the fixes.
        recorded = dict(recorded)
        recorded["depth"] = pose["depth"] + np.random.default_rng([opts.seed, 1, 1]).normal(
            0.0, opts.depth_noise, opts.frames)
    write_navigation(out / "navigation.txt", navigation(recorded))
    (out / "camera.json").write_text(json.dumps(camera_to_dict(camera), indent=1) + "\n")
    crs = rasterio.crs.CRS.from_user_input(opts.crs)
    paths = {"dir": out, "navigation": out / "navigation.txt", "camera": out / "camera.json",
             "seafloor": seafloor, "pose": pose, "recorded": recorded}
    if _noisy(opts) or depth_noisy:
        write_navigation(out / "navigation_true.txt", navigation(pose))
        paths["navigation_true"] = out / "navigation_true.txt"
    if opts.fix_every > 0:
        paths["fixes"] = out / "fixes.txt"
        every = np.arange(0, opts.frames, opts.fix_every)
        noise = noise_rng.normal(0.0, opts.fix_sigma, (len(every), 2))
        write_fixes(paths["fixes"], [names[k] for k in every], pose["x"][every] + noise[:, 0],
                    pose["y"][every] + noise[:, 1], opts.fix_sigma)
    albedo_cell = opts.albedo_cell or gsd
    if opts.truth and realistic:
        bounds = _survey_bounds(opts, pose)
        paths["albedo"] = write_albedo(out / "albedo.tif", scene, bounds, albedo_cell, crs)
        if scene.terrain is not None:
            paths["dem"] = write_dem(out / "dem.tif", scene, bounds, 4 * albedo_cell, crs, opts.seafloor_depth)
    elif opts.truth:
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
    # Realistic fields are recorded only when set, so idealised surveys' synth.json is unchanged; the
    # relief-only ones always with relief (they state the datum), never without.
    base = asdict(SynthOptions())
    for f in REALISTIC_FIELDS:
        if _as_list(meta[f]) == _as_list(base[f]):
            del meta[f]
    if scene is None or scene.terrain is None:
        for f in RELIEF_FIELDS:
            del meta[f]
    if relief_features(opts):
        meta["relief_features"] = list(relief_features(opts))
    else:
        del meta["relief_features"]
    meta["texture_cell"] = cell
    meta["texture_origin"] = list(seafloor.origin)
    if realistic:
        meta["albedo_cell"] = albedo_cell
        meta["exposure_gains"] = [round(float(g), 6) for g in gains]
        if scene.terrain is not None:
            t = scene.terrain
            meta["terrain"] = {"centre": list(t.centre), "angle": t.angle, "width": t.width, "offset": t.offset}
            if t.boulders:
                meta["terrain"]["boulders"] = [list(b) for b in t.boulders]
            if t.chimney is not None:
                meta["terrain"]["chimney"] = list(t.chimney)
        paths["scene"], paths["gains"] = scene, gains
    (out / "synth.json").write_text(json.dumps(meta, indent=1) + "\n")
    return SurveyFiles(paths, synth=out / "synth.json")


def _track_between_frames(pose: dict, step: float = 0.05) -> tuple:
    """Points every ``step`` m or closer along the straight legs between consecutive frames: x, y, height."""
    x, y, h = (np.asarray(pose[k], float) for k in ("x", "y", "height"))
    if len(x) < 2:
        return x, y, h
    n = np.maximum(1, np.ceil(np.hypot(np.diff(x), np.diff(y)) / step)).astype(np.int64)
    k = np.repeat(np.arange(len(n)), n)
    f = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / n[k]
    return (x[k] + f * (x[k + 1] - x[k]), y[k] + f * (y[k + 1] - y[k]), h[k] + f * (h[k + 1] - h[k]))


class SurveyFiles(dict):
    """What :func:`make_survey` wrote and rendered: a dict (``"navigation"``, ``"camera"``, ``"pose"``, ...).

    A dict because the tests and examples index it by name; :meth:`to_dict`
    gives the files as JSON for ``lsgis synth --json``.
    """

    def to_dict(self) -> dict:
        """``lsgis synth --json``: the folder, the frame count and each file written (docs/json.md)."""
        files = {k: v for k, v in self.items() if isinstance(v, Path) and k != "dir"}
        return plain({"dir": self["dir"], "frames": len(self["pose"]["x"]), **files})


def load_seafloor(survey_dir) -> Seafloor:
    """The seafloor of a survey written by :func:`make_survey`, regenerated from ``synth.json``.

    The texture is a pure function of its seed and size, so it is not stored.
    """
    meta = json.loads((Path(survey_dir) / "synth.json").read_text())
    texture = make_texture(meta["texture_size"], meta["seed"], 3 if meta["colour"] else 1)
    return Seafloor(texture, meta["texture_cell"], tuple(meta["texture_origin"]))


def overlapping_pairs(camera: Camera, truth: Navigation, min_overlap: float = 0.2) -> np.ndarray:
    """Frame pairs whose TRUE footprints share at least ``min_overlap`` of a frame, shape (P, 2)."""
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
