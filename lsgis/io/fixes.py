"""Absolute constraints for ``lsgis optimize``: position fixes and fiducials.

Fixes file (the seed's LBL fixes), one frame a row::

    # image x y sigma_m
    images/frame_00025.png 564309.98 4127115.13 0.1

Fiducials file: landmarks with known map coordinates, and where frames see them::

    # landmark NAME x y sigma_m
    landmark vent-A 564310.20 4127120.50 0.05
    # seen NAME image u v      (raster pixels: top-left corner of the image is 0 0)
    seen vent-A images/frame_00012.png 120.5 80.2

Images are named exactly as in the navigation file's image column. Both
files are whitespace- or comma-separated; ``#`` comments and blank lines are
allowed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lsgis.errors import FixesError
from lsgis.io.navigation import _split, parse_number, read_rows
from lsgis.io.output import atomic_path


def _number(token, path, line, field, positive=False):
    value = parse_number(token, path, line, field, FixesError)
    if positive and value <= 0:
        raise FixesError(path, f"must be > 0, got {value:g}", line=line, field=field)
    return value


def _frame(images: dict, token, path, line):
    if token not in images:
        raise FixesError(path, f"image {token!r} is not in the navigation file", line=line, field="image")
    return images[token]


def _tokens(path, line, content, fields):
    tokens = _split(content)
    if len(tokens) != len(fields):
        raise FixesError(path, f"{len(tokens)} columns, expected {len(fields)} ({' '.join(fields)})", line=line,
                         field=fields[min(len(tokens), len(fields) - 1)])
    return tokens


def read_fixes(path, images) -> dict:
    """Read a fixes file.

    Parameters
    ----------
    path : path-like
    images : sequence of str
        The navigation file's image column, in file order.

    Returns
    -------
    dict of ndarray
        ``row`` (navigation row of each fix, 0-based), ``x``, ``y``,
        ``sigma`` and ``line`` (the fixes file's line numbers).

    Raises
    ------
    FixesError
        Naming the file, line and field: a missing file, wrong column count,
        a bad number, sigma <= 0, an image not in the navigation, or an image
        fixed twice.
    """
    lookup = {name: i for i, name in enumerate(images)}
    fields = ("image", "x", "y", "sigma_m")
    rows, seen = [], {}
    for line, content in read_rows(path, "text (image x y sigma_m)", FixesError):
        tokens = _tokens(path, line, content, fields)
        if not rows and tokens[1].lower() == "x":
            continue  # a header row
        frame = _frame(lookup, tokens[0], path, line)
        if frame in seen:
            raise FixesError(path, f"image {tokens[0]!r} is fixed twice (also line {seen[frame]})", line=line,
                             field="image")
        seen[frame] = line
        rows.append((frame, _number(tokens[1], path, line, "x"), _number(tokens[2], path, line, "y"),
                     _number(tokens[3], path, line, "sigma_m", positive=True), line))
    if not rows:
        raise FixesError(path, "no fixes: the file holds no rows")
    a = np.array(rows, dtype=float)
    return {"row": a[:, 0].astype(np.int64), "x": a[:, 1], "y": a[:, 2], "sigma": a[:, 3],
            "line": a[:, 4].astype(np.int64)}


def read_fiducials(path, images) -> dict:
    """Read a fiducials file: ``landmark`` rows and ``seen`` rows (module docstring).

    Returns
    -------
    dict of ndarray
        One entry per sighting: ``row`` (navigation row), ``u``, ``v``, the
        landmark's ``x``, ``y``, ``sigma``, its ``name`` and the ``line``.

    Raises
    ------
    FixesError
        As :func:`read_fixes`, and for a landmark defined twice, a sighting
        of an undefined landmark, or a landmark nobody sees.
    """
    lookup = {name: i for i, name in enumerate(images)}
    landmarks, sightings = {}, []
    for line, content in read_rows(path, "text (landmark NAME x y sigma_m / seen NAME image u v)", FixesError):
        kind = _split(content)[0].lower()
        if kind == "landmark":
            _, name, x, y, sigma = _tokens(path, line, content, ("landmark", "name", "x", "y", "sigma_m"))
            if name in landmarks:
                raise FixesError(path, f"landmark {name!r} defined twice (also line {landmarks[name][3]})",
                                 line=line, field="name")
            landmarks[name] = (_number(x, path, line, "x"), _number(y, path, line, "y"),
                               _number(sigma, path, line, "sigma_m", positive=True), line)
        elif kind == "seen":
            _, name, image, u, v = _tokens(path, line, content, ("seen", "name", "image", "u", "v"))
            sightings.append((name, _frame(lookup, image, path, line), _number(u, path, line, "u"),
                              _number(v, path, line, "v"), line))
        else:
            raise FixesError(path, f"rows start with 'landmark' or 'seen', not {kind!r}", line=line,
                             field="column 1")
    for name, _, _, _, line in sightings:
        if name not in landmarks:
            raise FixesError(path, f"landmark {name!r} is not defined by a 'landmark' row", line=line,
                             field="name")
    unseen = set(landmarks) - {s[0] for s in sightings}
    if unseen:
        name = sorted(unseen, key=lambda n: landmarks[n][3])[0]
        raise FixesError(path, f"landmark {name!r} is seen in no frame (add 'seen' rows)",
                         line=landmarks[name][3], field="name")
    if not sightings:
        raise FixesError(path, "no fiducials: the file holds no rows")
    return {"row": np.array([s[1] for s in sightings], np.int64),
            "u": np.array([s[2] for s in sightings]), "v": np.array([s[3] for s in sightings]),
            "x": np.array([landmarks[s[0]][0] for s in sightings]),
            "y": np.array([landmarks[s[0]][1] for s in sightings]),
            "sigma": np.array([landmarks[s[0]][2] for s in sightings]),
            "name": [s[0] for s in sightings], "line": np.array([s[4] for s in sightings], np.int64)}


def write_fixes(path, images, x, y, sigma) -> None:
    """Write a fixes file (atomically), one row per image."""
    rows = ["# image x y sigma_m"]
    rows += [f"{im} {a:.4f} {b:.4f} {s:g}" for im, a, b, s in zip(images, x, y, np.broadcast_to(sigma, len(x)))]
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(rows) + "\n", encoding="utf-8")
