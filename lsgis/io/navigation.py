"""Navigation files: the seed's Table A1 layout (docs/geometry.md, "Navigation file").

One image a row: image path, UTM X, UTM Y, altitude (m), heading, pitch,
roll, and optionally a time and the vehicle's depth (m below the sea surface,
positive down). Whitespace- or comma-separated; an optional header row, blank
lines and ``#`` comments are allowed. A header whose last words are ``time``
and/or ``depth`` names the extra columns; without one, one extra column is a time.
"""

from __future__ import annotations

import array
import io
import itertools
import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lsgis.core.navigation import (
    ALTITUDE_RANGE,
    ANGLE_LIMITS,
    COLUMNS,
    DEPTH_RANGE,
    MAX_COORDINATE,
    OPTIONAL_COLUMNS,
    Navigation,
)
from lsgis.errors import NavigationError, OptionError
from lsgis.io.output import atomic_path, write_error

_HEADER_WORDS = ("image", "path", "file", "name")
#: What a depth is, for the messages about one.
DEPTH_UNIT = "metres below the sea surface, positive down"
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


def _named_extras(header) -> tuple:
    """The extra columns a header row names by its last words (``time``/``depth``, each once), in order."""
    names = []
    for word in reversed(header[len(COLUMNS):]):  # the first seven words name (at least) the fixed columns
        word = word.lower()
        if word not in OPTIONAL_COLUMNS or word in names or len(names) == len(OPTIONAL_COLUMNS):
            break
        names.insert(0, word)
    return tuple(names)


def _layout(path, header, header_line, depth_column) -> tuple:
    """The names of columns 8, 9... : from ``depth_column``, else the header's last words, else one time."""
    named = _named_extras(header) if header is not None else ()
    if depth_column is None:
        return named or ("time",)
    if isinstance(depth_column, bool) or not isinstance(depth_column, (int, np.integer)) \
            or not len(COLUMNS) < depth_column <= len(COLUMNS) + len(OPTIONAL_COLUMNS):
        raise OptionError("depth_column", f"the depth's column number (1-based, after the {len(COLUMNS)} fixed "
                          f"columns): {len(COLUMNS) + 1} or {len(COLUMNS) + 2}, got {depth_column!r}")
    layout = ("depth", "time") if depth_column == len(COLUMNS) + 1 else ("time", "depth")
    for k, name in enumerate(named):
        if layout[k] != name:
            raise OptionError("depth_column", f"column {depth_column} is the depth, but the header row of {path} "
                              f"(line {header_line}) names column {len(COLUMNS) + 1 + k} {name}")
    return layout


def _header_word_error(path, header, header_line, lineno, n):
    """The error for a row with more extra columns than the header names, when the header names some."""
    extra = n - len(COLUMNS)
    if header is None or extra > len(OPTIONAL_COLUMNS):
        return None
    words = header[-extra:]
    if len(words) < extra or not any(w.lower() in OPTIONAL_COLUMNS for w in words):
        return None  # the header names no extra column: the usual "too many columns"
    seen = set()
    for k, word in enumerate(words):
        if word.lower() not in OPTIONAL_COLUMNS or word.lower() in seen:
            column = len(COLUMNS) + 1 + k
            return NavigationError(path, f"the header's word for column {column} is {word!r}, not time or depth "
                                   f"(or a repeat): line {lineno} has {n} columns, whose extra ones the header's "
                                   "last words must name; or give `depth_column`", line=header_line,
                                   field=f"column {column}")
        seen.add(word.lower())
    return None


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

    def __init__(self, layout):
        self.layout = layout  # the names of the optional columns 8, 9..., in order
        self.images = []
        self.values = [array.array("d") for _ in COLUMNS[1:]]
        self.lines = array.array("q")
        self.extras = {name: array.array("d") for name in layout}
        # Lines of the first row with, and without, each optional column.
        self.first_with = dict.fromkeys(layout)
        self.first_without = dict.fromkeys(layout)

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


def _check_depth(path, lineno, token) -> float:
    """One depth, or the error naming it."""
    try:
        value = float(token)
    except ValueError:
        raise NavigationError(path, f"not a number: {token!r} (the vehicle's depth, {DEPTH_UNIT})",
                              line=lineno, field="depth") from None
    if not math.isfinite(value):
        raise NavigationError(path, f"not a finite number: {token!r} (the vehicle's depth, {DEPTH_UNIT})",
                              line=lineno, field="depth")
    low, high = DEPTH_RANGE
    if not low <= value <= high:
        raise NavigationError(path, f"depth {value:g} m is not a vehicle's depth in {DEPTH_UNIT} ({low:g} to "
                              f"{high:g} m): a typo or a unit error?", line=lineno, field="depth")
    return value


def _number_or_nan(token) -> float:
    try:
        return float(token)
    except ValueError:
        return math.nan


def _depths(tokens):
    """``(values, position of the first bad one or None)`` of a block's depth tokens, vectorised."""
    try:
        values = np.array(tokens, dtype=float)
    except ValueError:
        values = np.array([_number_or_nan(t) for t in tokens], dtype=float)  # the bad one is named row by row
    ok = (values >= DEPTH_RANGE[0]) & (values <= DEPTH_RANGE[1])  # NaN is not in range
    return values, (None if ok.all() else int(np.argmin(ok)))


def _flush(path, block, out, limits, degrees):
    """Check a block of ``(line, tokens)`` rows at once and append them to ``out``.

    Errors come in file order, as a row-by-row reader would raise them: the
    block is converted and checked vectorised, and only a block holding a bad
    value (or times, parsed one by one) is gone through row by row up to it.
    """
    if not block:
        return
    ncol = len(COLUMNS)
    at = {name: ncol + k for k, name in enumerate(out.layout)}  # 0-based token of each optional column
    try:
        # One flat list converts ~3x faster than a list of rows.
        a = np.array(list(itertools.chain.from_iterable(t[1:ncol] for _, t in block)), dtype=float)
        a = a.reshape(len(block), ncol - 1)
    except ValueError:
        a = None  # some token is not a number: found below, row by row
    stop = len(block)  # the first row known to hold a bad value
    if a is not None:
        ok = np.isfinite(a).all(axis=1)
        for k, name in enumerate(COLUMNS[1:]):
            if name in limits:
                ok &= np.abs(a[:, k]) <= limits[name]
        ok &= (np.abs(a[:, 0]) <= MAX_COORDINATE) & (np.abs(a[:, 1]) <= MAX_COORDINATE)
        ok &= (a[:, 2] >= ALTITUDE_RANGE[0]) & (a[:, 2] <= ALTITUDE_RANGE[1])
        stop = len(block) if ok.all() else int(np.argmin(ok))
    widths = np.fromiter((len(t) for _, t in block), dtype=np.int64, count=len(block))
    depth = None
    if "depth" in at:
        rows = np.flatnonzero(widths > at["depth"])
        depth, bad = _depths([block[i][1][at["depth"]] for i in rows])
        if bad is not None:
            stop = min(stop, int(rows[bad]))
    times, parsed = [], []
    if a is not None and stop == len(block):
        if "time" in at and (widths > at["time"]).any():  # the times, one by one (ISO 8601 or seconds)
            k = at["time"]
            times = [_parse_time(t[k], path, lineno) for lineno, t in block if len(t) > k]
    else:
        for i, (lineno, tokens) in enumerate(block[:stop + 1]):  # row by row, to the bad value
            if a is None or i == stop:
                parsed.append(_check_row(path, lineno, tokens, limits, degrees))
            for name, k in at.items():  # in column order
                if len(tokens) > k:
                    if name == "time":
                        times.append(_parse_time(tokens[k], path, lineno))
                    elif i == stop:
                        _check_depth(path, lineno, tokens[k])  # raises
    for name, k in at.items():
        has = widths > k
        if out.first_with[name] is None and has.any():
            out.first_with[name] = block[int(np.argmax(has))][0]
        if out.first_without[name] is None and not has.all():
            out.first_without[name] = block[int(np.argmin(has))][0]
    out.images.extend(t[0] for _, t in block)
    out.lines.extend(lineno for lineno, _ in block)
    if a is None:
        a = np.array(parsed, dtype=float)  # Python's float read them all (numpy did not)
    for k, column in enumerate(out.values):
        column.frombytes(np.ascontiguousarray(a[:, k]).tobytes())
    if times:
        out.extras["time"].extend(times)
    if depth is not None:
        out.extras["depth"].frombytes(depth.tobytes())
    block.clear()


def read_navigation(path, degrees: bool = False, depth_column: int | None = None) -> Navigation:
    """Read a navigation file.

    The file is streamed a block of :data:`BLOCK_ROWS` rows at a time into
    compact arrays: reading it takes little more memory than the
    :class:`Navigation` it returns (docs/reliability.md).

    Parameters
    ----------
    path : str or Path
    degrees : bool
        Angles in the file are degrees (default radians, as in the seed).
    depth_column : int, optional
        The 1-based column (8 or 9) of the vehicle's depth, metres below the
        sea surface, positive down; the other extra column, if any, is the
        time. Default: a header row whose last words are ``time`` and/or
        ``depth`` (any case, any order) names the extra columns; without
        one, one extra column is a time.

    Returns
    -------
    Navigation
        With ``time`` and ``depth`` None when the file has no such column.

    Raises
    ------
    NavigationError
        Naming the file, line and column of the first bad value: missing or
        extra columns, a non-numeric, NaN or infinite number, altitude <= 0,
        an angle out of range for the unit, a position, an altitude or a
        depth no survey has (:data:`MAX_COORDINATE`, :data:`ALTITUDE_RANGE`,
        :data:`DEPTH_RANGE`), a time or a depth on some rows only, a header
        word for an extra column that is not ``time``/``depth``; or an empty
        or binary file.
    OptionError
        ``depth_column`` is not 8 or 9, or the header names that column otherwise.
    """
    # Long: one streaming pass: the header (which may name the extra columns), the
    # row-width errors in file order, and the checks that come after the last row.
    path = Path(path)
    limits = ANGLE_LIMITS[bool(degrees)]
    if depth_column is not None:
        _layout(path, None, None, depth_column)  # a bad value is refused before the file is read
    out, block = None, []
    header = header_line = None
    ncol = len(COLUMNS)
    for lineno, content in iter_rows(path, "text (image x y altitude heading pitch roll)"):
        tokens = _split(content)
        if out is None:
            if _is_header(tokens):
                header, header_line = tokens, lineno
            out = _Columns(_layout(path, header, header_line, depth_column))
            high = ncol + len(out.layout)
            if header is not None:
                continue
        n = len(tokens)
        if ncol <= n <= high and tokens[0]:
            block.append((lineno, tokens))
            if len(block) >= BLOCK_ROWS:
                _flush(path, block, out, limits, degrees)
            continue
        _flush(path, block, out, limits, degrees)  # an earlier bad value comes first
        if n < ncol:
            raise NavigationError(path, f"{n} columns, expected {ncol} "
                                  f"({' '.join(COLUMNS)})", line=lineno, field=COLUMNS[n])
        if n > high:
            if depth_column is None:
                err = _header_word_error(path, header, header_line, lineno, n)
                if err is not None:
                    raise err
            hint = (" (a header row whose last words are time and depth names them, or give `depth_column`)"
                    if n <= ncol + len(OPTIONAL_COLUMNS) else "")
            raise NavigationError(path, f"{n} columns, expected {ncol} ({' '.join(COLUMNS)}) and optionally "
                                  f"{' and '.join(out.layout)}{hint}", line=lineno, field=f"column {high + 1}")
        raise NavigationError(path, "empty image path", line=lineno, field="image")
    if out is not None:
        _flush(path, block, out, limits, degrees)
    if out is None or not out.images:
        raise NavigationError(path, "no frames: the file holds no navigation rows")

    mixed = [(out.first_without[name], name) for name in out.layout if out.first_with[name] and out.first_without[name]]
    if mixed:
        line, name = min(mixed)
        raise NavigationError(path, f"{name} is given on some rows but not this one", line=line, field=name)
    if depth_column is not None and not out.first_with["depth"]:
        raise NavigationError(path, f"no depth in column {depth_column} (`depth_column`): this row, as every row, "
                              f"has {depth_column - 1} columns or fewer", line=out.first_without["depth"],
                              field="depth")
    x, y, altitude, heading, pitch, roll = out.arrays()
    if degrees:
        heading, pitch, roll = np.radians(heading), np.radians(pitch), np.radians(roll)
    time, depth = (np.frombuffer(out.extras[name], dtype=float) if out.first_with.get(name) else None
                   for name in OPTIONAL_COLUMNS)
    return Navigation(out.images, x, y, altitude, heading, pitch, roll, np.frombuffer(out.lines, dtype=np.int64),
                      time, str(path), bool(degrees), path.parent, depth)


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
