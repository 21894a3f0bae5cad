"""A survey ready to mosaic: navigation + camera -> homographies and footprints."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from lsgis.core.camera import Camera
from lsgis.core.geometry import (
    MAX_RAY_ANGLE_DEG,
    camera_centres,
    frame_footprints,
    frame_homography,
    horizon_frames,
    image_corners,
    polygon_areas,
    ray_down_components,
)
from lsgis.core.navigation import Navigation
from lsgis.errors import BadFrameWarning, FrameError, HorizonError, ImageError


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
