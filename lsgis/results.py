"""Plain values for the ``to_dict()`` of lsgis's result objects (``lsgis <command> --json``).

Every command's result turns into JSON types only: paths are strings,
numpy scalars Python numbers, tuples and arrays lists, and a number that is
not finite (NaN, inf: "no value") is ``None``, because JSON has no NaN.
The schema of each command is in docs/json.md.
"""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np


def plain(value):
    """``value`` as JSON types (recursively through dicts, lists, tuples and arrays).

    Examples
    --------
    >>> plain({"a": np.float64(1.5), "b": (np.int64(2), float("nan")), "c": PurePath("x")})
    {'a': 1.5, 'b': [2, None], 'c': 'x'}
    """
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def crs_name(crs):
    """``"EPSG:n"`` when the CRS has an EPSG code, else its WKT; None for None."""
    if crs is None:
        return None
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg else crs.to_string()


def grid_dict(grid) -> dict:
    """A mosaic grid's size (px), pixel size (m) and bounds (map units)."""
    return {"width": int(grid.width), "height": int(grid.height), "pixel_size": float(grid.pixel_size),
            "bounds": plain(grid.bounds)}


def skipped_dicts(skipped) -> list:
    """Bad frames left out (a survey's ``skipped``), as ``[{"index": navigation row, "message": why}]``."""
    return [{"index": int(i), "message": str(m)} for i, m in skipped]
