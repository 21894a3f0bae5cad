"""A survey ready to mosaic: navigation + camera -> homographies and footprints."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from .camera import Camera, camera_from_fov, camera_from_resolution, read_camera
from .errors import BadFrameWarning, FrameError, HorizonError, ImageError, OptionError
from .geometry import (camera_centres, frame_footprints, frame_homography, horizon_frames,
                       polygon_areas, ray_down_components, image_corners, MAX_RAY_ANGLE_DEG)
from .images import read_frame
from .navigation import Navigation


@dataclass
class Survey:
    """Frames that can be mosaicked, with their geometry.

    ``nav`` holds only usable frames; ``index`` maps each back to its row in
    the navigation file (0-based, file order); ``skipped`` lists the frames
    dropped with ``skip_bad_frames`` as (index, message).
    """

    nav: Navigation
    camera: Camera
    index: np.ndarray
    H: np.ndarray
    footprints: np.ndarray
    centres: np.ndarray
    skipped: list = field(default_factory=list)

    def __len__(self):
        return len(self.nav)

    @property
    def areas(self) -> np.ndarray:
        """Footprint areas, m^2."""
        return polygon_areas(self.footprints)

    def moved(self, nav: Navigation) -> "Survey":
        """The same frames at other poses (``nav`` row for row), geometry recomputed."""
        return Survey(nav, self.camera, self.index, *_geometry(self.camera, nav), list(self.skipped))

    def drop(self, positions, reasons) -> "Survey":
        """A survey without the frames at ``positions`` (into this survey)."""
        positions = np.asarray(positions, dtype=int)
        keep = np.ones(len(self), bool)
        keep[positions] = False
        skipped = self.skipped + [(int(self.index[p]), r) for p, r in zip(positions, reasons)]
        return Survey(self.nav.subset(keep), self.camera, self.index[keep], self.H[keep],
                      self.footprints[keep], self.centres[keep], sorted(skipped))


def _geometry(camera: Camera, nav: Navigation):
    """``(H, footprints, centres)`` of every frame of ``nav``."""
    H = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    centres = np.column_stack(camera_centres(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll))
    return H, frame_footprints(camera, H), centres


def survey_camera(nav: Navigation, camera_path=None, fov=None, resolution_at_1m=None,
                  lever_arm=(0.0, 0.0, 0.0)) -> Camera:
    """The camera from a file, or from a shortcut with the size of the first frame.

    Exactly one of ``camera_path``, ``fov`` (hfov_deg, vfov_deg) and
    ``resolution_at_1m`` must be given.

    Raises
    ------
    OptionError, CameraError, ImageError
    """
    given = [name for name, v in (("--camera", camera_path), ("--fov", fov),
                                  ("--resolution-at-1m", resolution_at_1m)) if v is not None]
    if len(given) != 1:
        raise OptionError("give one of --camera FILE, --fov H V or --resolution-at-1m R"
                          + (f" (got {' and '.join(given)})" if given else ""))
    if camera_path is not None:
        return read_camera(camera_path)
    first = read_frame(nav.paths[0], where=nav.location(0, "image"))
    height, width = first.shape[:2]
    if fov is not None:
        return camera_from_fov(width, height, float(fov[0]), float(fov[1]), lever_arm=lever_arm)
    return camera_from_resolution(width, height, float(resolution_at_1m), lever_arm=lever_arm)


def read_survey_inputs(navigation, outputs, camera_path=None, fov=None, resolution_at_1m=None, degrees=False,
                       crs=None, inputs=()):
    """What a command reads before any work: ``(crs, nav, camera)``.

    Checks every output can be written and is none of the inputs (the
    navigation, the camera, ``inputs``, any frame), resolves ``crs`` when given
    (None when not), reads the navigation and the camera. Decodes no frame
    (except the first, for a ``fov``/``resolution_at_1m`` camera).

    Raises
    ------
    OutputError, OptionError, NavigationError, CameraError, ImageError
    """
    from .crs import resolve_crs
    from .navigation import read_navigation
    from .output import check_writable, refuse_inputs

    outputs = [o for o in outputs if o is not None]
    given = [navigation, camera_path, *inputs]
    for k, path in enumerate(outputs):
        check_writable(path, inputs=given + outputs[:k])
    crs = resolve_crs(crs) if crs is not None else None
    nav = read_navigation(navigation, degrees=degrees)
    frames = [str(p) for p in nav.paths]
    for path in outputs:
        refuse_inputs(path, frames, "frame")
    return crs, nav, survey_camera(nav, camera_path, fov, resolution_at_1m)


def _skip_or_raise(errors, skip_bad_frames):
    if errors and not skip_bad_frames:
        raise errors[0][1]
    for _, err in errors:
        warnings.warn(str(err), BadFrameWarning, stacklevel=3)


def prepare_survey(nav: Navigation, camera: Camera, skip_bad_frames: bool = False) -> Survey:
    """Homographies and footprints of every frame, checked (vectorised): the one place every command
    that works on frames prepares them, so every command makes the same checks.

    Frames whose camera is not above the seafloor (the navigation's altitude
    less the lever arm's downward part: a lever arm pointing further down than
    the altitude, a sign error in ``down``, puts it under the seafloor, where a
    footprint means nothing), frames whose view reaches the horizon, and frames
    whose image file is missing, are errors naming the navigation line and
    field; with ``skip_bad_frames`` they are dropped and listed in
    ``Survey.skipped``, each with a :class:`~lsgis.errors.BadFrameWarning`.

    Raises
    ------
    FrameError, HorizonError, ImageError
    """
    horizon = horizon_frames(camera, nav.heading, nav.pitch, nav.roll)
    heights = camera_centres(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)[2]
    below = ~(np.asarray(heights) > 0)  # NaN too
    errors = [(i, FrameError(nav.source, f"frame {nav.images[i]}: the camera is {-heights[i]:.3g} m under the "
                             f"seafloor (altitude {nav.altitude[i]:g} m, less the lever arm's "
                             f"{nav.altitude[i] - heights[i]:.3g} m down): is the lever arm's 'down' the right sign?",
                             line=int(nav.lines[i]), field="altitude"))
              for i in np.flatnonzero(below)]
    for i in np.flatnonzero(horizon & ~below):
        down = ray_down_components(camera, nav.heading[i], nav.pitch[i], nav.roll[i], image_corners(camera))
        angle = np.degrees(np.arccos(np.clip(down.min(), -1, 1)))
        column = "pitch" if abs(nav.pitch[i]) >= abs(nav.roll[i]) else "roll"
        errors.append((i, HorizonError(nav.source, f"frame {nav.images[i]} sees the horizon (a corner ray is "
                                       f"{angle:.1f} deg from the vertical, limit {MAX_RAY_ANGLE_DEG:g})",
                                       line=int(nav.lines[i]), field=column)))
    for i, p in enumerate(nav.paths):
        if not horizon[i] and not below[i] and not p.is_file():
            errors.append((i, ImageError(nav.source, f"image {p}: not found", line=int(nav.lines[i]),
                                         field="image")))
    errors.sort(key=lambda e: e[0])
    _skip_or_raise(errors, skip_bad_frames)

    keep = np.ones(len(nav), bool)
    keep[[i for i, _ in errors]] = False
    index = np.flatnonzero(keep)
    if not len(index):
        raise FrameError(nav.source, "no usable frames left after skipping bad frames")
    sub = nav.subset(index)
    skipped = [(int(i), str(err)) for i, err in errors]
    return Survey(sub, camera, index, *_geometry(camera, sub), skipped)
