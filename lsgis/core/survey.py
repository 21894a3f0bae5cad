"""A survey ready to mosaic: navigation + camera (+ a terrain model) -> projections and footprints."""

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
from lsgis.core.relief import (
    altimeter_reading,
    frame_projections,
    plane_homography,
    smooth_along_track,
    terrain_footprints,
    vehicle_elevations,
)
from lsgis.errors import BadFrameWarning, FrameError, HorizonError, ImageError, ReliefWarning


@dataclass(frozen=True)
class Relief:
    """How frames meet the seafloor's real shape (``lsgis cog --dem``).

    Attributes
    ----------
    terrain : lsgis.core.relief.TerrainModel
    altimeter : str
        The instrument the navigation's altitude comes from (a key of
        :data:`lsgis.core.altimeter.ALTIMETERS`); used when the navigation has
        no ``depth``.
    smoothing : float
        Standard deviation, in frames, of the Gaussian smoothing of the vehicle
        elevations implied by the altitude (they change slowly; 0: none).
    tolerance : float
        With a ``depth``, frames whose recorded altitude and the altimeter's
        reading over the terrain differ by more than this (m) are listed in a warning.
    """

    terrain: object
    altimeter: str = "dvl"
    smoothing: float = 0.0
    tolerance: float = 0.5


@dataclass
class Survey:
    """Frames that can be mosaicked, with their geometry.

    ``nav`` holds only usable frames; ``index`` maps each back to its row in
    the navigation file (0-based, file order); ``skipped`` lists the frames
    dropped with ``skip_bad_frames`` as (index, message).

    Over a terrain model (``relief``), ``P`` holds each frame's 3x4 map ->
    image projection (:mod:`lsgis.core.relief`), ``footprints`` the border
    rays' hits on the terrain, and ``H`` the homography onto the level plane
    at the mean elevation of those hits (an approximation for the uses that
    want one); ``centres[:, 2]`` is then the camera's height above that plane.
    """

    nav: Navigation
    camera: Camera
    index: np.ndarray
    H: np.ndarray
    footprints: np.ndarray
    centres: np.ndarray
    skipped: list = field(default_factory=list)
    relief: Relief | None = None
    P: np.ndarray | None = None

    def __len__(self):
        return len(self.nav)

    def projection(self, i) -> np.ndarray:
        """Frame ``i``'s map -> image matrix: ``P[i]`` (3x4) over relief, else ``H[i]`` (3x3)."""
        return self.H[i] if self.P is None else self.P[i]

    def subset(self, positions, skipped=None) -> "Survey":
        """The frames at ``positions`` (into this survey), order kept; ``skipped`` replaces the list."""
        positions = np.asarray(positions)
        pick = None if self.P is None else self.P[positions]
        return Survey(self.nav.subset(positions), self.camera, self.index[positions], self.H[positions],
                      self.footprints[positions], self.centres[positions],
                      list(self.skipped if skipped is None else skipped), self.relief, pick)

    @property
    def areas(self) -> np.ndarray:
        """Footprint areas, m^2."""
        return polygon_areas(self.footprints)

    def moved(self, nav: Navigation) -> "Survey":
        """The same frames at other poses (``nav`` row for row), geometry recomputed."""
        H, footprints, centres, P = _geometry(self.camera, nav, self.relief)
        return Survey(nav, self.camera, self.index, H, footprints, centres, list(self.skipped), self.relief, P)

    def drop(self, positions, reasons) -> "Survey":
        """A survey without the frames at ``positions`` (into this survey)."""
        positions = np.asarray(positions, dtype=int)
        keep = np.ones(len(self), bool)
        keep[positions] = False
        skipped = self.skipped + [(int(self.index[p]), r) for p, r in zip(positions, reasons)]
        return self.subset(np.flatnonzero(keep), sorted(skipped))


def _geometry(camera: Camera, nav: Navigation, relief: Relief | None = None, elevations=None):
    """``(H, footprints, centres, P)`` of every frame of ``nav`` (``P`` None without ``relief``);
    ``elevations``: the vehicle's, when known (default :func:`vehicle_elevation`).
    """
    if relief is None:
        H = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
        centres = np.column_stack(camera_centres(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch,
                                                 nav.roll))
        return H, frame_footprints(camera, H), centres, None
    P, centres = frame_projections(camera, nav, vehicle_elevation(nav, relief) if elevations is None else elevations)
    footprints, levels = terrain_footprints(camera, nav, centres, relief.terrain)
    centres[:, 2] -= levels
    return plane_homography(P, levels), footprints, centres, P


def vehicle_elevation(nav: Navigation, relief: Relief) -> np.ndarray:
    """The vehicle reference points' elevations: ``-depth`` when the navigation has it, else from the
    altitude over the terrain (:func:`lsgis.core.relief.vehicle_elevations`, smoothed along the track).
    """
    if nav.depth is not None:
        return -np.asarray(nav.depth, float)
    return smooth_along_track(vehicle_elevations(relief.terrain, nav, relief.altimeter), relief.smoothing)


def _skip_or_raise(errors, skip_bad_frames):
    if errors and not skip_bad_frames:
        raise errors[0][1]
    for _, err in errors:
        warnings.warn(str(err), BadFrameWarning, stacklevel=3)


def prepare_survey(nav: Navigation, camera: Camera, skip_bad_frames: bool = False,
                   relief: Relief | None = None) -> Survey:
    """Homographies and footprints of every frame, checked (vectorised): the one place every command
    that works on frames prepares them, so every command makes the same checks.

    Frames whose camera is not above the seafloor (the navigation's altitude
    less the lever arm's downward part: a lever arm pointing further down than
    the altitude, a sign error in ``down``, puts it under the seafloor, where a
    footprint means nothing), frames whose view reaches the horizon, and frames
    whose image file is missing, are errors naming the navigation line and
    field; with ``skip_bad_frames`` they are dropped and listed in
    ``Survey.skipped``, each with a :class:`~lsgis.errors.BadFrameWarning`.

    Over a terrain model (``relief``) the camera must be above the terrain
    (with a ``depth``: the vehicle's depth puts it there, else an error naming
    the line and field ``depth``); frames whose recorded altitude disagrees
    with the terrain by more than ``relief.tolerance``, and frames over holes
    in the terrain model, are listed in a :class:`~lsgis.errors.ReliefWarning`.

    Raises
    ------
    FrameError, HorizonError, ImageError
    """
    horizon = horizon_frames(camera, nav.heading, nav.pitch, nav.roll)
    if relief is None:
        heights = camera_centres(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)[2]
        below = ~(np.asarray(heights) > 0)  # NaN too
        errors = [(i, FrameError(nav.source, f"frame {nav.images[i]}: the camera is {-heights[i]:.3g} m under the "
                                 f"seafloor (altitude {nav.altitude[i]:g} m, less the lever arm's "
                                 f"{nav.altitude[i] - heights[i]:.3g} m down): is the lever arm's 'down' the "
                                 "right sign?", line=int(nav.lines[i]), field="altitude"))
                  for i in np.flatnonzero(below)]
    else:
        elevations = vehicle_elevation(nav, relief)
        below, errors = _under_terrain(nav, camera, relief, elevations)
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
    H, footprints, centres, P = _geometry(camera, sub, relief, None if relief is None else elevations[index])
    survey = Survey(sub, camera, index, H, footprints, centres, skipped, relief, P)
    if relief is not None:
        _warn_relief(survey)
    return survey


def _under_terrain(nav, camera, relief, z):
    """Frames whose camera (the vehicle at elevations ``z``) is not above the terrain:
    ``(mask, [(position, FrameError)])``.
    """
    xc, yc, hc = camera_centres(camera, nav.x, nav.y, np.zeros(len(nav)), nav.heading, nav.pitch, nav.roll)
    clearance = z + hc - relief.terrain.height(xc, yc)
    below = ~(clearance > 0)
    field = "depth" if nav.depth is not None else "altitude"
    what = (lambda i: f"depth {nav.depth[i]:g} m") if nav.depth is not None else \
        (lambda i: f"altitude {nav.altitude[i]:g} m")
    where = f"the terrain model {relief.terrain.source}" if relief.terrain.source else "the terrain model"
    errors = [(i, FrameError(nav.source, f"frame {nav.images[i]}: the camera is {-clearance[i]:.3g} m under "
                             f"the seafloor of {where} ({what(i)}): are the navigation and the terrain "
                             "model in the same vertical datum?", line=int(nav.lines[i]), field=field))
              for i in np.flatnonzero(below)]
    return below, errors


def _listed(nav, positions, limit=5) -> str:
    shown = ", ".join(f"{nav.images[i]} (line {int(nav.lines[i])})" for i in positions[:limit])
    return shown + (f" and {len(positions) - limit} more" if len(positions) > limit else "")


def _warn_relief(survey: Survey):
    """Warnings over a terrain model: altitudes that disagree with it (with a depth), frames over its holes."""
    nav, relief = survey.nav, survey.relief
    terrain = relief.terrain
    if nav.depth is not None:
        reading = altimeter_reading(terrain, nav.x, nav.y, -nav.depth, nav.heading, nav.pitch, nav.roll,
                                    relief.altimeter)
        off = np.abs(reading - nav.altitude)
        bad = np.flatnonzero(~(off <= relief.tolerance))
        if bad.size:
            warnings.warn(f"{nav.source}: {bad.size} of {len(nav)} frames' altitude disagrees with the terrain "
                          f"model under their depth by more than {relief.tolerance:g} m (median "
                          f"{np.median(off[bad]):.3g} m, the {relief.altimeter} altimeter modelled): "
                          f"{_listed(nav, bad)}; are both in the same vertical datum?", ReliefWarning, stacklevel=3)
    fp = survey.footprints
    holes = np.flatnonzero(terrain.filled_in_boxes(fp[..., 0].min(1), fp[..., 1].min(1), fp[..., 0].max(1),
                                                   fp[..., 1].max(1)))
    if holes.size:
        warnings.warn(f"{terrain.source or 'the terrain model'}: no data under {holes.size} of {len(nav)} frames "
                      f"(there, a level plane at the terrain's local mean): {_listed(nav, holes)}",
                      ReliefWarning, stacklevel=3)
