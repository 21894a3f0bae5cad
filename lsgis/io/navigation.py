"""Navigation files: the seed's Table A1 layout (docs/geometry.md, "Navigation file").

One image a row: image path, UTM X, UTM Y, altitude (m), heading, pitch,
roll, and optionally a time. Whitespace- or comma-separated; an optional header
row, blank lines and ``#`` comments are allowed.
"""

from __future__ import annotations

import array
import io
import itertools
import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lsgis.core.navigation import ALTITUDE_RANGE, ANGLE_LIMITS, COLUMNS, MAX_COORDINATE, OPTIONAL_COLUMNS, Navigation
from lsgis.errors import NavigationError
from lsgis.io.output import atomic_path, write_error

_HEADER_WORDS = ("image", "path", "file", "name")
#: Rows checked and converted at a time (vectorised); the reader holds at most one block of text.
BLOCK_ROWS = 65536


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


def iter_rows(path, expected: str, error=NavigationError):
    """``(line number, content)`` of a text file's rows, streamed: ``#`` comments and blank lines dropped.

    Lines end at ``\\n``, ``\\r\\n`` or ``\\r``; a UTF-8 byte-order mark is skipped. The
    file is read a block at a time, so memory does not grow with its length.

    Raises
    ------
    NavigationError (or ``error``)
        A missing or unreadable file, a binary one, or one that is not UTF-8
        (naming the line); ``expected`` says what the file should hold.
    """
    path = Path(path)
    try:
        f = open(path, "rb", buffering=1 << 16)
    except FileNotFoundError:
        raise error(path, "file not found") from None
    except IsADirectoryError:
        raise error(path, f"is a folder, expected {expected}") from None
    except OSError as exc:
        raise error(path, f"cannot read: {exc.strerror or exc}") from None
    with f:
        try:
            head = f.peek(1 << 16)  # the first block, left in the buffer (a pipe cannot seek back)
        except OSError as exc:
            raise error(path, f"cannot read: {exc.strerror or exc}") from None
        if b"\0" in head:
            raise error(path, f"binary file, expected {expected}")
        text = io.TextIOWrapper(f, encoding="utf-8-sig", newline=None)
        lineno = 0
        try:
            for lineno, line in enumerate(text, start=1):
                content = line.split("#", 1)[0].strip()
                if content:
                    yield lineno, content
        except UnicodeDecodeError:
            raise error(path, "not UTF-8 text", line=_first_undecodable_line(path)) from None
        except OSError as exc:
            raise error(path, f"cannot read: {exc.strerror or exc}", line=lineno + 1) from None


def _first_undecodable_line(path) -> int | None:
    # Only on the error path: the text reader decodes whole blocks and cannot say where.
    with open(path, "rb") as f:
        for lineno, raw in enumerate(f, start=1):
            try:
                raw.decode("utf-8-sig" if lineno == 1 else "utf-8")
            except UnicodeDecodeError:
                return lineno
    return None


def read_rows(path, expected: str, error=NavigationError) -> list:
    """:func:`iter_rows` as a list."""
    return list(iter_rows(path, expected, error))


class _Columns:
    """Navigation values accumulated a block of rows at a time into compact arrays."""

    def __init__(self):
        self.images = []
        self.values = [array.array("d") for _ in COLUMNS[1:]]
        self.lines = array.array("q")
        self.times = array.array("d")
        self.first_timed = self.first_untimed = None  # lines of the first row with, without a time

    def arrays(self) -> list:
        # Views, not copies: the arrays keep their buffers alive.
        return [np.frombuffer(v, dtype=float) for v in self.values]


def parse_number(token, path, line, field, error=NavigationError) -> float:
    """A finite number from a text field, or ``error`` naming the file, line and field."""
    try:
        value = float(token)
    except ValueError:
        raise error(path, f"not a number: {token!r}", line=line, field=field) from None
    if not math.isfinite(value):
        raise error(path, f"not a finite number: {token!r}", line=line, field=field)
    return value


def _check_row(path, lineno, tokens, limits, degrees) -> list:
    """The six numbers of one row, or the error naming its first bad value (as the file reads)."""
    row = []
    for name, token in zip(COLUMNS[1:], tokens[1:len(COLUMNS)]):
        value = parse_number(token, path, lineno, name)
        if name in limits and abs(value) > limits[name]:
            unit = "degrees" if degrees else "radians"
            hint = "" if degrees else " (are the angles in degrees? pass `degrees`)"
            raise NavigationError(path, f"{value:g} is out of range for {unit}{hint}", line=lineno, field=name)
        if name in ("x", "y") and abs(value) > MAX_COORDINATE:
            raise NavigationError(path, f"{value:g} m is not a position in a projected CRS (|{name}| <= "
                                  f"{MAX_COORDINATE:g} m): a typo or a unit error?", line=lineno, field=name)
        row.append(value)
    if row[2] <= 0:
        raise NavigationError(path, f"altitude must be > 0 m, got {row[2]:g}", line=lineno, field="altitude")
    low, high = ALTITUDE_RANGE
    if not low <= row[2] <= high:
        raise NavigationError(path, f"altitude {row[2]:g} m is not an altitude above the seafloor "
                              f"({low:g} to {high:g} m): a typo or a unit error?", line=lineno, field="altitude")
    return row


def _flush(path, block, out, limits, degrees):
    """Check a block of ``(line, tokens)`` rows at once and append them to ``out``.

    Errors come in file order, as a row-by-row reader would raise them: the
    block is converted and checked vectorised, and only a block holding a bad
    value is gone through row by row up to it.
    """
    if not block:
        return
    ncol = len(COLUMNS)
    try:
        # One flat list converts ~3x faster than a list of rows.
        a = np.array(list(itertools.chain.from_iterable(t[1:ncol] for _, t in block)), dtype=float)
        a = a.reshape(len(block), ncol - 1)
    except ValueError:
        a = None  # some token is not a number: found below, row by row
    if a is not None:
        ok = np.isfinite(a).all(axis=1)
        for k, name in enumerate(COLUMNS[1:]):
            if name in limits:
                ok &= np.abs(a[:, k]) <= limits[name]
        ok &= (np.abs(a[:, 0]) <= MAX_COORDINATE) & (np.abs(a[:, 1]) <= MAX_COORDINATE)
        ok &= (a[:, 2] >= ALTITUDE_RANGE[0]) & (a[:, 2] <= ALTITUDE_RANGE[1])
        first_bad = int(np.argmin(ok)) if not ok.all() else len(block)
    else:
        first_bad = None
    good = block if first_bad is None else block[:first_bad]
    if first_bad is None or any(len(t) > ncol for _, t in good):
        for lineno, tokens in good:  # row by row: the value check, or the times
            if first_bad is None:
                _check_row(path, lineno, tokens, limits, degrees)
            if len(tokens) > ncol:
                out.times.append(_parse_time(tokens[ncol], path, lineno))
                out.first_timed = out.first_timed or lineno
            else:
                out.first_untimed = out.first_untimed or lineno
    elif good:
        out.first_untimed = out.first_untimed or good[0][0]
    if first_bad is not None and first_bad < len(block):
        _check_row(path, *block[first_bad], limits, degrees)  # raises
    out.images.extend(t[0] for _, t in block)
    out.lines.extend(lineno for lineno, _ in block)
    if a is None:
        a = np.array([t[1:ncol] for _, t in block], dtype=float)
    for k, column in enumerate(out.values):
        column.frombytes(np.ascontiguousarray(a[:, k]).tobytes())
    block.clear()


def read_navigation(path, degrees: bool = False) -> Navigation:
    """Read a navigation file.

    The file is streamed a block of :data:`BLOCK_ROWS` rows at a time into
    compact arrays: reading it takes little more memory than the
    :class:`Navigation` it returns (docs/reliability.md).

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
        extra columns, a non-numeric, NaN or infinite number, altitude <= 0,
        an angle out of range for the unit, a position or an altitude no
        survey has (:data:`MAX_COORDINATE`, :data:`ALTITUDE_RANGE`); or an
        empty or binary file.
    """
    path = Path(path)
    limits = ANGLE_LIMITS[bool(degrees)]
    out, block = _Columns(), []
    seen_data = False
    low, high = len(COLUMNS), len(COLUMNS) + len(OPTIONAL_COLUMNS)
    for lineno, content in iter_rows(path, "text (image x y altitude heading pitch roll)"):
        tokens = _split(content)
        if not seen_data:
            seen_data = True
            if _is_header(tokens):
                continue
        n = len(tokens)
        if low <= n <= high and tokens[0]:
            block.append((lineno, tokens))
            if len(block) >= BLOCK_ROWS:
                _flush(path, block, out, limits, degrees)
            continue
        _flush(path, block, out, limits, degrees)  # an earlier bad value comes first
        if n < len(COLUMNS):
            raise NavigationError(path, f"{n} columns, expected {len(COLUMNS)} "
                                  f"({' '.join(COLUMNS)})", line=lineno, field=COLUMNS[n])
        if n > len(COLUMNS) + len(OPTIONAL_COLUMNS):
            raise NavigationError(path, f"{n} columns, expected {len(COLUMNS)} "
                                  f"({' '.join(COLUMNS)}) and optionally time", line=lineno,
                                  field=f"column {len(COLUMNS) + len(OPTIONAL_COLUMNS) + 1}")
        raise NavigationError(path, "empty image path", line=lineno, field="image")
    _flush(path, block, out, limits, degrees)

    if not out.images:
        raise NavigationError(path, "no frames: the file holds no navigation rows")
    if out.first_timed and out.first_untimed:
        raise NavigationError(path, "time is given on some rows but not this one", line=out.first_untimed,
                              field="time")
    x, y, altitude, heading, pitch, roll = out.arrays()
    if degrees:
        heading, pitch, roll = np.radians(heading), np.radians(pitch), np.radians(roll)
    time = np.frombuffer(out.times, dtype=float) if out.first_timed else None
    return Navigation(out.images, x, y, altitude, heading, pitch, roll, np.frombuffer(out.lines, dtype=np.int64),
                      time, str(path), bool(degrees), path.parent)


def write_navigation(path, nav: Navigation, degrees: bool | None = None) -> None:
    """Write ``nav`` in the Table A1 layout (with a header row), atomically.

    Parameters
    ----------
    degrees : bool, optional
        Unit of the written angles; default the unit ``nav`` was read in.
    """
    degrees = nav.degrees if degrees is None else degrees
    conv = np.degrees if degrees else (lambda v: v)
    h, p, r = conv(nav.heading), conv(nav.pitch), conv(nav.roll)
    header = ("Image Path UTMX UTMY Altitude Heading Pitch Roll" + (" Time" if nav.time is not None else "")
              + (" Depth" if nav.depth is not None else ""))
    rows = [header]
    for i, image in enumerate(nav.images):
        row = f"{image} {nav.x[i]:.4f} {nav.y[i]:.4f} {nav.altitude[i]:.6f} {h[i]:.9f} {p[i]:.9f} {r[i]:.9f}"
        if nav.time is not None:
            row += f" {nav.time[i]:.3f}"
        if nav.depth is not None:
            row += f" {nav.depth[i]:.4f}"
        rows.append(row)
    with atomic_path(path) as tmp:
        try:
            Path(tmp).write_text("\n".join(rows) + "\n", encoding="utf-8")
        except OSError as exc:
            raise write_error(path, exc) from None
