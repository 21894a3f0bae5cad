"""Navigation files: the seed's Table A1 layout (spec "Navigation file").

One image a row: image path, UTM X, UTM Y, altitude (m), heading, pitch,
roll, and optionally a time. Whitespace- or comma-separated; an optional header
row, blank lines and ``#`` comments are allowed.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .errors import NavigationError

COLUMNS = ("image", "x", "y", "altitude", "heading", "pitch", "roll")
OPTIONAL_COLUMNS = ("time",)
_HEADER_WORDS = ("image", "path", "file", "name")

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
                          self.degrees, self.base_dir)

    def location(self, i, column=None) -> dict:
        """Keyword arguments naming row ``i`` for an :class:`~lsgis.errors.InputError`."""
        return {"path": self.source, "line": int(self.lines[i]), "field": column}


def _split(line: str) -> list:
    if "," in line:
        return [tok.strip() for tok in line.split(",")]
    return line.split()


def _is_header(tokens) -> bool:
    first = tokens[0].lower()
    if not first.startswith(_HEADER_WORDS):
        return False
    try:
        float(tokens[1])
    except (ValueError, IndexError):
        return True
    return False


def _parse_time(token, path, lineno):
    try:
        return float(token)
    except ValueError:
        pass
    try:
        dt = datetime.fromisoformat(token.replace("Z", "+00:00"))
    except ValueError:
        raise NavigationError(path, f"not a time (seconds or ISO 8601): {token!r}",
                              line=lineno, field="time") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def read_rows(path, expected: str, error=NavigationError) -> list:
    """``(line number, content)`` of a text file's rows, ``#`` comments and blank lines dropped.

    Raises
    ------
    NavigationError (or ``error``)
        A missing or unreadable file, a binary one, or one that is not UTF-8
        (naming the line); ``expected`` says what the file should hold.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise error(path, "file not found") from None
    except OSError as exc:
        raise error(path, f"cannot read: {exc.strerror or exc}") from None
    if b"\0" in raw[:65536]:
        raise error(path, f"binary file, expected {expected}")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(path, "not UTF-8 text", line=raw[: exc.start].count(b"\n") + 1) from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if content:
            rows.append((lineno, content))
    return rows


def read_navigation(path, degrees: bool = False) -> Navigation:
    """Read a navigation file.

    Parameters
    ----------
    path : str or Path
    degrees : bool
        Angles in the file are degrees (default radians, as in the seed).

    Returns
    -------
    Navigation

    Raises
    ------
    NavigationError
        Naming the file, line and column of the first bad value: missing or
        extra columns, a non-numeric, NaN or infinite number, altitude <= 0, an
        angle out of range for the unit; or an empty or binary file.
    """
    path = Path(path)
    limits = ANGLE_LIMITS[bool(degrees)]
    images, numbers, lines, times = [], [], [], []
    seen_data = False
    for lineno, content in read_rows(path, "text (image x y altitude heading pitch roll)"):
        tokens = _split(content)
        if not seen_data and _is_header(tokens):
            seen_data = True
            continue
        seen_data = True
        n = len(tokens)
        if n < len(COLUMNS):
            raise NavigationError(path, f"{n} columns, expected {len(COLUMNS)} "
                                  f"({' '.join(COLUMNS)})", line=lineno, field=COLUMNS[n])
        if n > len(COLUMNS) + len(OPTIONAL_COLUMNS):
            raise NavigationError(path, f"{n} columns, expected {len(COLUMNS)} "
                                  f"({' '.join(COLUMNS)}) and optionally time", line=lineno,
                                  field=f"column {len(COLUMNS) + len(OPTIONAL_COLUMNS) + 1}")
        if not tokens[0]:
            raise NavigationError(path, "empty image path", line=lineno, field="image")
        row = []
        for name, token in zip(COLUMNS[1:], tokens[1:len(COLUMNS)]):
            try:
                value = float(token)
            except ValueError:
                raise NavigationError(path, f"not a number: {token!r}", line=lineno, field=name) from None
            if not math.isfinite(value):
                raise NavigationError(path, f"not a finite number: {token!r}", line=lineno, field=name)
            if name in limits and abs(value) > limits[name]:
                unit = "degrees" if degrees else "radians"
                hint = "" if degrees else " (are the angles in degrees? pass --degrees)"
                raise NavigationError(path, f"{value:g} is out of range for {unit}{hint}",
                                      line=lineno, field=name)
            row.append(value)
        if row[2] <= 0:
            raise NavigationError(path, f"altitude must be > 0 m, got {row[2]:g}", line=lineno, field="altitude")
        images.append(tokens[0])
        numbers.append(row)
        lines.append(lineno)
        times.append(_parse_time(tokens[7], path, lineno) if n > len(COLUMNS) else None)

    if not images:
        raise NavigationError(path, "no frames: the file holds no navigation rows")
    have_time = [t is not None for t in times]
    if any(have_time) and not all(have_time):
        i = have_time.index(False)
        raise NavigationError(path, "time is given on some rows but not this one", line=lines[i], field="time")
    a = np.array(numbers, dtype=float)
    angles = np.radians(a[:, 3:6]) if degrees else a[:, 3:6]
    return Navigation(images, a[:, 0], a[:, 1], a[:, 2], angles[:, 0].copy(), angles[:, 1].copy(),
                      angles[:, 2].copy(), np.array(lines), np.array(times, dtype=float) if all(have_time) else None,
                      str(path), bool(degrees), path.parent)


def write_navigation(path, nav: Navigation, degrees: bool | None = None) -> None:
    """Write ``nav`` in the Table A1 layout (with a header row), atomically.

    Parameters
    ----------
    degrees : bool, optional
        Unit of the written angles; default the unit ``nav`` was read in.
    """
    from .output import atomic_path

    degrees = nav.degrees if degrees is None else degrees
    conv = np.degrees if degrees else (lambda v: v)
    h, p, r = conv(nav.heading), conv(nav.pitch), conv(nav.roll)
    header = "Image Path UTMX UTMY Altitude Heading Pitch Roll" + (" Time" if nav.time is not None else "")
    rows = [header]
    for i, image in enumerate(nav.images):
        row = f"{image} {nav.x[i]:.4f} {nav.y[i]:.4f} {nav.altitude[i]:.6f} {h[i]:.9f} {p[i]:.9f} {r[i]:.9f}"
        if nav.time is not None:
            row += f" {nav.time[i]:.3f}"
        rows.append(row)
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(rows) + "\n", encoding="utf-8")
