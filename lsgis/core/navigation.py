"""Navigation data: the poses of a survey's frames, and the ranges a navigation value must be in.

One image a row: image path, projected X, Y, altitude (m), heading, pitch,
roll, and optionally a time and the vehicle's depth (the file layout:
:mod:`lsgis.io.navigation`).
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

COLUMNS = ("image", "x", "y", "altitude", "heading", "pitch", "roll")
OPTIONAL_COLUMNS = ("time", "depth")
#: Vehicle depths below the sea surface (metres, positive down) outside this range are typos or
#: unit errors: the deepest ocean is under 11,000 m, and a camera cannot fly far above the water.
DEPTH_RANGE = (-100.0, 12000.0)
#: |x| and |y| beyond this (metres) are on no projected CRS of the Earth (its circumference
#: is 4e7 m): a typo or a unit error, that would otherwise make a mosaic of absurd size.
MAX_COORDINATE = 1e8
#: Altitudes above the seafloor outside this range (metres) are typos or unit errors; they
#: would otherwise give footprints of no size or of infinite size.
ALTITUDE_RANGE = (1e-3, 1e5)

#: Angle ranges accepted per unit; a heading of 187 "radians" is a degree
#: file read without --degrees, which must not pass silently.
ANGLE_LIMITS = {
    False: {"heading": 2 * math.pi + 1e-6, "pitch": math.pi / 2, "roll": math.pi / 2},
    True: {"heading": 360.0 + 1e-6, "pitch": 90.0, "roll": 90.0},
}


@dataclass
class Navigation:
    """Poses of a survey's frames, one entry per navigation row, in file order.

    Angles are radians whatever the file's unit; ``degrees`` remembers the
    file's unit so that a rewritten file keeps it.
    """

    images: list
    x: np.ndarray
    y: np.ndarray
    altitude: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    lines: np.ndarray
    time: np.ndarray | None = None
    source: str | None = None
    degrees: bool = False
    base_dir: Path = field(default_factory=Path.cwd)
    #: The vehicle reference point's depth below the sea surface, m (positive down), when known.
    depth: np.ndarray | None = None

    def __len__(self):
        return len(self.images)

    @functools.cached_property
    def paths(self) -> list:
        """Image paths resolved against the navigation file's folder (computed once)."""
        return [Path(p) if os.path.isabs(p) else self.base_dir / p for p in self.images]

    def subset(self, index) -> "Navigation":
        """The rows selected by an integer or boolean index array, order kept."""
        index = np.asarray(index)
        if index.dtype == bool:
            index = np.flatnonzero(index)
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return Navigation([self.images[i] for i in index], self.x[index], self.y[index],
                          self.altitude[index], self.heading[index], self.pitch[index],
                          self.roll[index], self.lines[index], pick(self.time), self.source,
                          self.degrees, self.base_dir, pick(self.depth))

    def relocated(self, folder) -> "Navigation":
        """A copy for a file in ``folder``: relative image paths rewritten to find the same images.

        Absolute paths, and every path when ``folder`` is this navigation's
        own folder, are kept as they are.
        """
        folder = Path(folder).resolve()
        out = self.subset(np.arange(len(self)))
        if folder != self.base_dir.resolve():
            out.images = [p if os.path.isabs(p) else Path(os.path.relpath(self.base_dir / p, folder)).as_posix()
                          for p in self.images]
            out.base_dir = folder
        return out

    def location(self, i, column=None) -> dict:
        """Keyword arguments naming row ``i`` for an :class:`~lsgis.errors.InputError`."""
        return {"path": self.source, "line": int(self.lines[i]), "field": column}
