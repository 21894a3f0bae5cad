"""Navigation joins: a navigation time series + image times -> one pose per image (Table A1).

Vehicles log navigation at their own rate (1 Hz or more) while the camera
fires every few seconds (every 13 s on ARGO II, seed section 2). The pose of
each image is interpolated in time from the series:

- positions, altitude, pitch and roll linearly, and the vehicle's depth
  when the series has a depth column (m below the sea surface, positive down);
- heading on the circle (along the shorter arc between the two samples),
  so 359 deg -> 1 deg passes through 0, not through 180;
- never across a gap in the series longer than ``max_gap`` seconds, nor
  outside the series' time span: such images are errors naming the image
  (or, with ``skip_bad_frames``, listed :class:`~lsgis.errors.BadFrameWarning`).

Longitude/latitude series are projected to UTM (``crs="auto"``: the zone of
the median position) or to any projected CRS, with pyproj.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyproj
import rasterio.crs

from lsgis.core.navigation import ANGLE_LIMITS, DEPTH_RANGE, Navigation
from lsgis.errors import BadFrameWarning, FrameError, NavigationError, OptionError
from lsgis.io.crs import resolve_crs
from lsgis.io.navigation import DEPTH_UNIT, read_rows, write_navigation
from lsgis.io.output import check_writable
from lsgis.results import crs_name, plain, skipped_dicts

#: Accepted header names (lower case, after stripping a trailing unit such as
#: ``(deg)`` or ``[m]``) for each quantity. Checked in this order. ``z`` is no depth: it may
#: as well be an elevation, positive up.
COLUMN_ALIASES = {
    "time": ("time", "timestamp", "t", "datetime", "date_time", "utc", "time_s", "unix_time"),
    "x": ("x", "easting", "utmx", "utm_x", "east"),
    "y": ("y", "northing", "utmy", "utm_y", "north"),
    "lon": ("lon", "longitude", "long", "lng"),
    "lat": ("lat", "latitude"),
    "altitude": ("altitude", "alt", "height", "altitude_m"),
    "depth": ("depth", "vehicle_depth", "depth_m"),
    "heading": ("heading", "yaw", "hdg"),
    "pitch": ("pitch",),
    "roll": ("roll",),
}

#: Image file name time stamps, e.g. ``ESC.960723_014628`` = 1996-07-23 01:46:28 (ARGO II, LUSTRE'96).
DEFAULT_TIME_FORMAT = "%y%m%d_%H%M%S"
DEFAULT_MAX_GAP = 5.0
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")

# strptime directive -> regex, to find a time stamp inside a file name from its format alone.
_DIRECTIVES = {"Y": r"\d{4}", "y": r"\d{2}", "m": r"\d{2}", "d": r"\d{2}", "H": r"\d{2}", "M": r"\d{2}",
               "S": r"\d{2}", "j": r"\d{3}", "f": r"\d{1,6}", "%": "%", "b": r"[A-Za-z]{3}",
               "z": r"[+-]\d{4}"}


@dataclass
class NavSeries:
    """A navigation time series, in file order (times strictly increasing).

    ``time`` is seconds since 1970-01-01 UTC; angles are radians; ``x``/``y``
    are projected metres, or None when the file gave ``lon``/``lat`` (degrees);
    ``depth`` is the vehicle's, m below the sea surface (positive down), None
    when the file has no depth column.
    """

    time: np.ndarray
    x: np.ndarray | None
    y: np.ndarray | None
    lon: np.ndarray | None
    lat: np.ndarray | None
    altitude: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    lines: np.ndarray
    source: str
    columns: dict = field(default_factory=dict)
    depth: np.ndarray | None = None

    def __len__(self):
        return len(self.time)


@dataclass
class ImageTimes:
    """Images to place: paths (as found), times (Unix seconds) and where each came from."""

    paths: list
    time: np.ndarray
    lines: np.ndarray
    source: str

    def location(self, k, column="image") -> dict:
        return {"path": self.source, "line": int(self.lines[k]), "field": column}


@dataclass
class JoinResult:
    """What :func:`join_navigation` wrote."""

    navigation: Path
    crs: object
    frames: int
    skipped: list
    max_gap_seen: float
    projected_from_lonlat: bool

    def to_dict(self) -> dict:
        """``lsgis navjoin --json`` (docs/json.md); ``crs`` None: the series' own x/y."""
        return plain({"navigation": self.navigation, "frames": self.frames, "crs": crs_name(self.crs),
                      "projected_from_lonlat": self.projected_from_lonlat, "max_gap_seen": self.max_gap_seen,
                      "skipped": skipped_dicts(self.skipped)})


def _normalise_name(name: str) -> str:
    name = name.strip().strip('"').strip("'").lower()
    name = re.sub(r"\s*[\(\[][^\)\]]*[\)\]]\s*$", "", name)  # "heading (deg)" -> "heading"
    return name.replace(" ", "_").replace("-", "_")


def parse_time_token(token: str, time_format: str | None = None) -> float:
    """Seconds since 1970-01-01 UTC from a number, ISO 8601 or a strptime format.

    Naive date-times are UTC (navigation and camera clocks log UTC at sea).

    Raises
    ------
    ValueError
    """
    token = token.strip()
    if time_format:
        dt = datetime.strptime(token, time_format)
    else:
        try:
            return float(token)
        except ValueError:
            pass
        dt = datetime.fromisoformat(token.replace("Z", "+00:00"))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def _split_rows(path: Path):
    return read_rows(path, "CSV text with a header row")


def _tokens(content, comma):
    return [t.strip() for t in content.split(",")] if comma else content.split()


def read_nav_series(path, degrees: bool = False, columns: dict | None = None,
                    time_format: str | None = None) -> NavSeries:
    """Read a navigation time series (CSV or whitespace text with a header row).

    Parameters
    ----------
    path : str or Path
    degrees : bool
        Heading, pitch and roll are degrees (default radians). Longitude and
        latitude are always degrees.
    columns : dict, optional
        Quantity -> header name, for names the aliases do not know, e.g.
        ``{"altitude": "dvl_range"}`` or ``{"depth": "ctd_depth"}``.
    time_format : str, optional
        strptime format of the time column (default: Unix seconds or ISO 8601).

    Returns
    -------
    NavSeries
        With the vehicle's depth when the file has a depth column (``depth``,
        ``vehicle_depth``; m below the sea surface, positive down).

    Raises
    ------
    NavigationError
        Naming the file, the line and the column: a missing column (the header
        is line 1 or the first non-comment line), a bad number or time, times
        not strictly increasing, altitude <= 0, an angle or a depth out of range.
    """
    # Long: one streaming pass over the file: header, column aliases, units and
    # every row's checks, so that an error names its line without a second read.
    path = Path(path)
    rows = _split_rows(path)
    if not rows:
        raise NavigationError(path, "empty file: expected a header row naming the columns")
    header_line, header = rows[0]
    comma = "," in header
    names = [_normalise_name(t) for t in _tokens(header, comma)]
    try:
        float(names[0])
        raise NavigationError(path, "no header row: the first line must name the columns "
                              "(time, x/y or lon/lat, altitude, heading, pitch, roll)", line=header_line)
    except ValueError:
        pass
    header_names = _tokens(header, comma)
    index = {}
    explicit = {k: _normalise_name(v) for k, v in (columns or {}).items()}
    bad_keys = sorted(set(explicit) - set(COLUMN_ALIASES))
    if bad_keys:
        raise OptionError("columns", f"unknown quantity {bad_keys[0]!r} (one of {', '.join(COLUMN_ALIASES)})")
    for quantity, aliases in COLUMN_ALIASES.items():
        wanted = (explicit[quantity],) if quantity in explicit else aliases
        for alias in wanted:
            if alias in names:
                index[quantity] = names.index(alias)
                break
        else:
            if quantity in explicit:
                raise NavigationError(path, f"no column named {columns[quantity]!r} (from `columns` "
                                      f"{quantity}={columns[quantity]}); the header has: {', '.join(header_names)}",
                                      line=header_line, field=quantity)

    def missing(quantity, why=""):
        accepted = "/".join(COLUMN_ALIASES[quantity])
        return NavigationError(path, f"no {quantity} column (accepted names: {accepted}){why}; "
                               f"the header has: {', '.join(header_names)}", line=header_line, field=quantity)

    if "time" not in index:
        raise missing("time")
    projected = "x" in index or "y" in index
    if projected:
        for q in ("x", "y"):
            if q not in index:
                raise missing(q)
    else:
        for q in ("lon", "lat"):
            if q not in index:
                raise NavigationError(path, "no position columns: give x/y (easting/northing) or lon/lat; "
                                      f"the header has: {', '.join(header_names)}", line=header_line, field=q)
    if "altitude" not in index:
        why = (" -- the file has a depth column, but depth (below the sea surface) cannot give the "
               "altitude above the seafloor; add the altimeter/DVL altitude column or name it with "
               "`columns` altitude=NAME") if "depth" in index else ""
        raise missing("altitude", why)
    for q in ("heading", "pitch", "roll"):
        if q not in index:
            raise missing(q)

    wanted = ["time"] + (["x", "y"] if projected else ["lon", "lat"]) + ["altitude", "heading", "pitch", "roll"]
    wanted += ["depth"] if "depth" in index else []
    ncol = len(names)
    data_rows = rows[1:]
    if not data_rows:
        raise NavigationError(path, "no data rows after the header")
    cells = {q: [] for q in wanted}
    lines = np.empty(len(data_rows), dtype=np.int64)
    for k, (lineno, content) in enumerate(data_rows):
        tokens = _tokens(content, comma)
        if len(tokens) != ncol:
            raise NavigationError(path, f"{len(tokens)} columns, the header names {ncol}", line=lineno,
                                  field=header_names[min(len(tokens), ncol - 1)])
        lines[k] = lineno
        for q in wanted:
            cells[q].append(tokens[index[q]])

    def column_name(q):
        return header_names[index[q]]

    def numbers(q):
        try:
            values = np.array(cells[q], dtype=np.float64)
        except ValueError:
            values = None
        if values is None or not np.all(np.isfinite(values)):
            for k, token in enumerate(cells[q]):
                try:
                    v = float(token)
                except ValueError:
                    raise NavigationError(path, f"not a number: {token!r}", line=int(lines[k]),
                                          field=column_name(q)) from None
                if not math.isfinite(v):
                    raise NavigationError(path, f"not a finite number: {token!r}", line=int(lines[k]),
                                          field=column_name(q))
        return values

    try:
        time = np.array(cells["time"], dtype=np.float64) if not time_format else None
    except ValueError:
        time = None
    if time is None:
        time = np.empty(len(lines))
        for k, token in enumerate(cells["time"]):
            try:
                time[k] = parse_time_token(token, time_format)
            except ValueError:
                how = f"format {time_format!r}" if time_format else "seconds or ISO 8601"
                raise NavigationError(path, f"not a time ({how}): {token!r}", line=int(lines[k]),
                                      field=column_name("time")) from None
    if not np.all(np.isfinite(time)):
        k = int(np.flatnonzero(~np.isfinite(time))[0])
        raise NavigationError(path, f"not a finite time: {cells['time'][k]!r}", line=int(lines[k]),
                              field=column_name("time"))
    steps = np.diff(time)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise NavigationError(path, f"time {cells['time'][k]} is not after the previous row's "
                              f"{cells['time'][k - 1]} (times must increase)", line=int(lines[k]),
                              field=column_name("time"))

    values = {q: numbers(q) for q in wanted if q != "time"}
    alt = values["altitude"]
    if np.any(alt <= 0):
        k = int(np.flatnonzero(alt <= 0)[0])
        raise NavigationError(path, f"altitude must be > 0 m, got {alt[k]:g}", line=int(lines[k]),
                              field=column_name("altitude"))
    limits = ANGLE_LIMITS[bool(degrees)]
    for q in ("heading", "pitch", "roll"):
        over = np.abs(values[q]) > limits[q]
        if np.any(over):
            k = int(np.flatnonzero(over)[0])
            unit = "degrees" if degrees else "radians"
            hint = "" if degrees else " (are the angles in degrees? pass `degrees`)"
            raise NavigationError(path, f"{values[q][k]:g} is out of range for {unit}{hint}", line=int(lines[k]),
                                  field=column_name(q))
        if degrees:
            values[q] = np.radians(values[q])
    if "depth" in values:
        low, high = DEPTH_RANGE
        beyond = (values["depth"] < low) | (values["depth"] > high)
        if np.any(beyond):
            k = int(np.flatnonzero(beyond)[0])
            raise NavigationError(path, f"depth {values['depth'][k]:g} m is not a vehicle's depth in {DEPTH_UNIT} "
                                  f"({low:g} to {high:g} m): a typo or a unit error?", line=int(lines[k]),
                                  field=column_name("depth"))
    if not projected:
        for q, lim in (("lat", 90.0), ("lon", 360.0)):
            over = np.abs(values[q]) > lim
            if np.any(over):
                k = int(np.flatnonzero(over)[0])
                raise NavigationError(path, f"{values[q][k]:g} is not a {q} in degrees", line=int(lines[k]),
                                      field=column_name(q))
    return NavSeries(time, values.get("x"), values.get("y"), values.get("lon"), values.get("lat"), alt,
                     values["heading"], values["pitch"], values["roll"], lines, str(path),
                     {q: column_name(q) for q in wanted}, values.get("depth"))


def time_regex_for(time_format: str) -> str:
    """A regex that finds a time stamp written with strptime ``time_format`` inside a name.

    Examples
    --------
    >>> import re
    >>> re.search(time_regex_for("%y%m%d_%H%M%S"), "ESC.960723_014628.tif").group(1)
    '960723_014628'
    """
    out, k = [], 0
    while k < len(time_format):
        ch = time_format[k]
        if ch == "%" and k + 1 < len(time_format):
            d = time_format[k + 1]
            if d not in _DIRECTIVES:
                raise OptionError("time_format", f"directive %{d} not supported in file names "
                                  f"(use %{', %'.join(k for k in _DIRECTIVES if k != '%')}, or give `time_regex`)")
            out.append(_DIRECTIVES[d] if d != "%" else "%")
            k += 2
        else:
            out.append(re.escape(ch))
            k += 1
    return "(" + "".join(out) + ")"


def time_from_name(name: str, time_format: str = DEFAULT_TIME_FORMAT, time_regex: str | None = None) -> float:
    """The time stamp in an image file name, Unix seconds (UTC).

    The regex's first group (or whole match) is parsed with ``time_format``;
    the last match in the name wins (folders may hold dates too).

    Examples
    --------
    >>> time_from_name("ESC.960723_014628.tif")  # 1996-07-23 01:46:28 UTC
    838086388.0

    Raises
    ------
    ValueError
        No time stamp found or it does not parse.
    """
    pattern = re.compile(time_regex or time_regex_for(time_format))
    matches = list(pattern.finditer(Path(name).name))
    if not matches:
        raise ValueError(f"no time stamp matching {pattern.pattern!r} in the name")
    m = matches[-1]
    token = m.group(1) if m.groups() else m.group(0)
    try:
        return parse_time_token(token, time_format)
    except ValueError as exc:
        raise ValueError(f"time stamp {token!r} does not match {time_format!r}: {exc}") from None


def list_images(images, time_format: str = DEFAULT_TIME_FORMAT, time_regex: str | None = None) -> ImageTimes:
    """The images to place and their times, from a folder or an image list file.

    Parameters
    ----------
    images : path-like
        A folder (its PNG/JPEG/TIFF files, sorted by name; times from the
        names) or a text file, one image a line: ``path [time]`` (whitespace or
        comma separated; paths relative to the list's folder; a time given as
        Unix seconds or ISO 8601, or parsed from the name when absent).
    time_format, time_regex : str
        How to find the time in a name (see :func:`time_from_name`).

    Raises
    ------
    NavigationError
        Naming the list file (and line) or the image whose time cannot be found.
    """
    images = Path(images)
    if images.is_dir():
        paths = sorted(p for p in images.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise NavigationError(images, f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        entries = [(k + 1, p, None) for k, p in enumerate(paths)]
        source = str(images)
    elif images.is_file():
        entries = []
        for lineno, content in _split_rows(images):
            tokens = _tokens(content, "," in content)
            if not entries and tokens[0].lower() in ("image", "path", "file", "name", "image_path", "filename"):
                continue  # a header row
            if len(tokens) > 2:
                raise NavigationError(images, f"{len(tokens)} columns, expected 'image [time]'", line=lineno,
                                      field="column 3")
            p = Path(tokens[0])
            entries.append((lineno, p if p.is_absolute() else images.parent / p,
                            tokens[1] if len(tokens) == 2 else None))
        if not entries:
            raise NavigationError(images, "no images listed")
        source = str(images)
    else:
        raise NavigationError(images, "not found (give a folder of images or an image list file)")
    times = np.empty(len(entries))
    for k, (lineno, p, token) in enumerate(entries):
        try:
            times[k] = parse_time_token(token) if token is not None else time_from_name(p.name, time_format,
                                                                                       time_regex)
        except ValueError as exc:
            field = "time" if token is not None else "image"
            where = images if images.is_file() else p
            raise NavigationError(where, f"image {p.name}: {exc}", line=lineno if images.is_file() else None,
                                  field=field) from None
    return ImageTimes([p for _, p, _ in entries], times, np.array([e[0] for e in entries]), source)


def utm_crs(lon, lat):
    """The WGS 84 UTM zone CRS holding the median of ``lon``/``lat`` (degrees), N or S.

    The standard zone exceptions (south-west Norway, Svalbard) apply.

    Examples
    --------
    >>> utm_crs([-32.28], [37.29]).to_epsg()  # Lucky Strike, zone 25N
    32625
    """
    lon0 = float(np.median(np.asarray(lon, float)))
    lat0 = float(np.median(np.asarray(lat, float)))
    lon0 = (lon0 + 180.0) % 360.0 - 180.0
    zone = int(math.floor((lon0 + 180.0) / 6.0)) + 1
    zone = min(max(zone, 1), 60)
    if 56.0 <= lat0 < 64.0 and 3.0 <= lon0 < 12.0:
        zone = 32
    if 72.0 <= lat0 < 84.0 and lon0 >= 0.0:
        for lo, hi, z in ((0, 9, 31), (9, 21, 33), (21, 33, 35), (33, 42, 37)):
            if lo <= lon0 < hi:
                zone = z
    return pyproj.CRS.from_epsg((32600 if lat0 >= 0 else 32700) + zone)


def project_series(series: NavSeries, crs="auto"):
    """``(crs, x, y)``: the series' positions in a projected CRS (rasterio CRS).

    ``crs="auto"`` is the UTM zone of the median lon/lat; x/y series are
    returned as they are, with ``crs`` (``auto`` gives None: the file's own).

    Raises
    ------
    OptionError
        ``auto`` on an x/y series is fine; an unknown or geographic ``crs`` is not.
    """
    auto = crs is None or str(crs).lower() == "auto"
    if series.x is not None:
        return (None if auto else resolve_crs(crs)), series.x, series.y
    target = rasterio.crs.CRS.from_epsg(utm_crs(series.lon, series.lat).to_epsg()) if auto else resolve_crs(crs)
    tr = pyproj.Transformer.from_crs("EPSG:4326", pyproj.CRS.from_user_input(target.to_wkt()), always_xy=True)
    x, y = tr.transform(series.lon, series.lat)
    return target, np.asarray(x, float), np.asarray(y, float)


def interpolate_poses(series: NavSeries, times, x=None, y=None, max_gap: float = DEFAULT_MAX_GAP):
    """The pose at each of ``times``, and why a time has none.

    Parameters
    ----------
    series : NavSeries
    times : array of float
        Unix seconds.
    x, y : arrays, optional
        Projected positions of the series' rows (default ``series.x/y``).
    max_gap : float
        Seconds: no interpolation between samples further apart than this.

    Returns
    -------
    poses : dict of arrays ``x, y, altitude, heading, pitch, roll`` (radians, heading in [0, 2 pi)),
        and ``depth`` when the series has one
    problem : array of str, ``""`` where the pose is good, else the reason.

    Examples
    --------
    Heading interpolates on the circle: halfway between 359 deg and 1 deg is 0.

    >>> import numpy as np
    >>> s = NavSeries(np.array([0.0, 2.0]), np.zeros(2), np.zeros(2), None, None, np.ones(2),
    ...               np.radians([359.0, 1.0]), np.zeros(2), np.zeros(2), np.array([2, 3]), "nav.csv")
    >>> p, bad = interpolate_poses(s, [1.0])
    >>> round(float(np.degrees(p["heading"][0])) % 360, 6) % 360
    0.0
    """
    t = np.asarray(series.time, float)
    times = np.asarray(times, float)
    x = series.x if x is None else x
    y = series.y if y is None else y
    # Right neighbour index j in [1, n-1]; exact hits on the last sample interpolate with w = 1.
    j = np.clip(np.searchsorted(t, times, side="right"), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(times), int)
    i = np.maximum(j - 1, 0)
    dt = t[j] - t[i]
    w = np.where(dt > 0, (times - t[i]) / np.where(dt > 0, dt, 1.0), 0.0)
    problem = np.full(len(times), "", dtype=object)
    before, after = times < t[0], times > t[-1]
    span = f"[{_fmt_time(t[0])}, {_fmt_time(t[-1])}]"
    for k in np.flatnonzero(before | after):
        problem[k] = f"time {_fmt_time(times[k])} is outside the navigation's time span {span}"
    # A time on a sample needs no interpolation, whatever the gap beside it.
    gap = (dt > max_gap) & ~(before | after) & (times != t[i]) & (times != t[j])
    for k in np.flatnonzero(gap):
        problem[k] = (f"time {_fmt_time(times[k])} falls in a {dt[k]:g} s gap in the navigation "
                      f"(lines {series.lines[i[k]]}-{series.lines[j[k]]}; `max_gap` is {max_gap:g} s)")
    if len(t) == 1:
        exact = times == t[0]
        problem[~exact] = np.where(problem[~exact] == "", "the navigation has one sample only", problem[~exact])

    def lin(a):
        return a[i] + w * (a[j] - a[i])

    # Along the shorter arc between the two samples (359 -> 1 deg passes through 0),
    # linear in angle: unit-vector interpolation would be slightly non-uniform.
    h = np.asarray(series.heading, float)
    step = np.mod(h[j] - h[i] + math.pi, 2 * math.pi) - math.pi
    heading = np.mod(h[i] + w * step, 2 * math.pi)
    poses = {"x": lin(np.asarray(x, float)), "y": lin(np.asarray(y, float)), "altitude": lin(series.altitude),
             "heading": heading, "pitch": lin(series.pitch), "roll": lin(series.roll)}
    if series.depth is not None:
        poses["depth"] = lin(np.asarray(series.depth, float))
    return poses, problem


def _fmt_time(t: float) -> str:
    dt = datetime.fromtimestamp(float(t), tz=timezone.utc)
    return dt.strftime("%Y-%m-%dT%H:%M:%S") + (f".{dt.microsecond // 1000:03d}" if dt.microsecond else "") + "Z"


def join_navigation(nav_path, images, output, crs="auto", max_gap: float = DEFAULT_MAX_GAP, degrees: bool = False,
                    time_format: str = DEFAULT_TIME_FORMAT, time_regex: str | None = None,
                    nav_time_format: str | None = None, columns: dict | None = None,
                    skip_bad_frames: bool = False, progress=None, overwrite=True) -> JoinResult:
    """Join a navigation time series and a set of images into a Table A1 navigation file.

    Parameters
    ----------
    nav_path : path-like
        The time series (see :func:`read_nav_series`).
    images : path-like
        A folder of images or an image list (see :func:`list_images`).
    output : path-like
        The navigation file to write (Table A1 + a time column, + a depth
        column when the series has one; angles in radians; image paths
        relative to its folder when they can be).
    crs : str
        ``auto`` (UTM zone of the median lon/lat) or a projected CRS, for a
        lon/lat series. An x/y series is written as it is.
    max_gap : float
        Seconds; images in a longer gap of the series have no pose.
    degrees : bool
        The series' heading/pitch/roll are degrees.
    time_format, time_regex : str
        How image names carry their time (default ``%y%m%d_%H%M%S``, as in ``ESC.960723_014628``).
    nav_time_format : str, optional
        strptime format of the series' time column (default Unix seconds or ISO 8601).
    columns : dict, optional
        Quantity -> header name overrides.
    skip_bad_frames : bool
        Images with no pose (outside the span, in a gap) become
        :class:`~lsgis.errors.BadFrameWarning` and are left out of the file.

    Returns
    -------
    JoinResult

    Raises
    ------
    NavigationError, FrameError, OptionError, OutputError
    """
    if not (isinstance(max_gap, (int, float)) and max_gap > 0 and math.isfinite(max_gap)):
        raise OptionError("max_gap", f"must be a positive number of seconds, got {max_gap!r}")
    # Checked before any file is read: inside the join they would surface per image.
    if time_regex is not None:
        try:
            re.compile(time_regex)
        except (re.error, TypeError) as exc:
            raise OptionError("time_regex", f"{time_regex!r} is not a regular expression: {exc}") from None
    else:
        time_regex_for(time_format)
    output = check_writable(output, inputs=[nav_path] + ([images] if Path(images).is_file() else []),
                            overwrite=overwrite)
    series = read_nav_series(nav_path, degrees=degrees, columns=columns, time_format=nav_time_format)
    found = list_images(images, time_format, time_regex)
    target, x, y = project_series(series, crs)
    poses, problem = interpolate_poses(series, found.time, x, y, max_gap)
    bad = np.flatnonzero(problem != "")
    skipped = []
    for k in bad:
        where = found.location(k)
        err = FrameError(where["path"], f"image {found.paths[k].name}: {problem[k]}",
                         line=where["line"] if Path(found.source).is_file() else None, field="image")
        if not skip_bad_frames:
            raise err
        warnings.warn(str(err), BadFrameWarning, stacklevel=2)
        skipped.append((int(k), str(err)))
    keep = np.flatnonzero(problem == "")
    if not len(keep):
        raise FrameError(found.source, "no image has a pose: every one is outside the navigation or in a gap")
    base = output.resolve().parent
    names = []
    for k in keep:
        p = Path(found.paths[k]).resolve()
        try:
            rel = os.path.relpath(p, base)
        except ValueError:  # another drive on Windows
            rel = str(p)
        names.append(rel)
    if any(any(ch.isspace() for ch in n) for n in names):
        n = next(n for n in names if any(ch.isspace() for ch in n))
        raise OptionError(f"image path {n!r} holds a space: Table A1 is whitespace-separated; rename it")
    nav = Navigation(names, poses["x"][keep], poses["y"][keep], poses["altitude"][keep], poses["heading"][keep],
                     poses["pitch"][keep], poses["roll"][keep], found.lines[keep], found.time[keep],
                     str(output), False, base, poses["depth"][keep] if "depth" in poses else None)
    write_navigation(output, nav, degrees=False)
    gaps = np.diff(series.time)
    if progress is not None:
        progress(1.0, f"{len(keep)} frames joined")
    return JoinResult(output, target, len(keep), skipped, float(gaps.max()) if len(gaps) else 0.0,
                      series.x is None)
