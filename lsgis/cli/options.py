"""What every lsgis command shares: options, progress display, error reporting."""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import sys
import time
import traceback
import warnings

import click

from lsgis.errors import BadFrameWarning, LsgisError

#: OSError numbers that are the machine's answer, not a bug: a full disk or quota, a read-only
#: or forbidden place, too many open files, a name too long.
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EMFILE,
                       errno.ENFILE, errno.ENAMETOOLONG}

#: Exit code of an internal error (a bug): sysexits.h's EX_SOFTWARE, apart from click's usage errors (2).
EXIT_INTERNAL = 70

#: The handler ``-v`` adds to the ``lsgis`` logger (one, however many commands run in this process).
class _Formatter(logging.Formatter):
    def format(self, record):  # "lsgis: info: ...", as the CLI's own "lsgis: error: ..." lines
        return f"lsgis: {record.levelname.lower()}: {record.getMessage()}"


_LOG_HANDLER = logging.StreamHandler(sys.stderr)
_LOG_HANDLER.setFormatter(_Formatter())


def _set_verbosity(ctx, param, count):
    """``-v``: the library's log records (``logging.getLogger("lsgis")``) on stderr, INFO; ``-vv`` DEBUG."""
    logger = logging.getLogger("lsgis")
    if count:
        _LOG_HANDLER.setStream(sys.stderr)  # the stderr of this invocation (click's test runner swaps it)
        if _LOG_HANDLER not in logger.handlers:
            logger.addHandler(_LOG_HANDLER)
        logger.setLevel(logging.INFO if count == 1 else logging.DEBUG)
    else:
        logger.removeHandler(_LOG_HANDLER)
        logger.setLevel(logging.NOTSET)


def quiet_option(f):
    """``-q/--quiet`` (no progress bar) and ``-v/--verbose`` (what the run does, through logging)."""
    f = click.option("--verbose", "-v", count=True, expose_value=False, callback=_set_verbosity,
                     help="Say what the run does on stderr (Python logging): -v the steps, -vv details too.")(f)
    return click.option("--quiet", "-q", is_flag=True, help="No progress bar.")(f)
progress_option = click.option("--progress", "progress_mode", type=click.Choice(["bar", "json", "none"]),
                               default="bar", show_default=True,
                               help="Progress on stderr: a bar, JSON lines (for programs), or none.")
json_option = click.option("--json", "as_json", is_flag=True,
                           help="Print one JSON object on stdout instead of text; on failure "
                                '{"error": {...}} (docs/json.md).')


def _name_values(ctx, param, values) -> dict:
    """``NAME=VALUE`` items as ``{NAME: VALUE}`` (names upper-cased, as GDAL spells them)."""
    out = {}
    for item in values:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise click.BadParameter(f"expected NAME=VALUE, got {item!r}", ctx, param)
        out[name.strip().upper()] = value.strip()
    return out


co_option = click.option(
    "--co", "creation_options", multiple=True, metavar="NAME=VALUE", callback=_name_values,
    help="A GDAL creation option of the COG over --compress's profile (repeatable), e.g. --co BLOCKSIZE=256 "
         "--co LEVEL=6.")
config_option = click.option(
    "--config", "gdal_options", multiple=True, metavar="NAME=VALUE", callback=_name_values,
    help="A GDAL configuration option for the run, worker processes included (repeatable), e.g. "
         "--config GDAL_TIFF_OVR_BLOCKSIZE=256.")

overwrite_option = click.option(
    "--overwrite", is_flag=True,
    help="Replace outputs that exist (without it an existing output is refused, exit 1, before any work).")

coverage_tif_option = click.option(
    "--no-coverage-tif", is_flag=True,
    help="Do not write the coverage counts as a COG beside the GeoPackage (<gpkg stem>.coverage.tif).")


def dem_options(f):
    """The options that project frames onto a terrain model (``--dem``) instead of a flat seafloor."""
    for option in reversed([
        click.option("--dem", "dem_path", type=click.Path(dir_okay=False),
                     help="A terrain model (any GDAL raster, any CRS, e.g. lsgis bathymetry's): frames are "
                          "projected onto it instead of a flat seafloor (docs/relief.md)."),
        click.option("--dem-band", type=int, default=1, show_default=True, help="The DEM's band of elevations."),
        click.option("--dem-depth-positive/--dem-elevation", "dem_depth_positive", default=None,
                     help="The DEM holds depths, positive down / elevations, positive up [default: its "
                          "LSGIS_DEM_CONVENTION tag, as lsgis bathymetry writes; else one of these is needed]."),
        click.option("--altimeter", type=click.Choice(["dvl", "vertical"]), default="dvl", show_default=True,
                     help="Without a depth column, the instrument the altitude comes from: dvl = the mean "
                          "range of 4 beams at 30 deg (its footprint is as wide as the altitude), vertical = "
                          "the range straight down."),
        click.option("--altitude-smoothing", type=float, default=0.0, show_default=True, metavar="FRAMES",
                     help="Without a depth column, smooth the vehicle depth implied by the altitude along the "
                          "track (Gaussian sigma, frames)."),
        click.option("--altitude-tolerance", type=float, default=0.5, show_default=True, metavar="M",
                     help="With a depth column, warn about frames whose altitude disagrees with the DEM by more."),
    ]):
        f = option(f)
    return f


def dem_source(dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance):
    """The library's :class:`lsgis.io.dem.DemSource` of the ``--dem`` options (None without ``--dem``)."""
    if dem_path is None:
        return None
    from lsgis.io.dem import DemSource  # lazy: lsgis --help loads no library

    return DemSource(dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance)


def survey_options(f):
    """The options that say how to read a survey: camera, CRS, angle unit, depth column."""
    for option in reversed([
        click.option("--camera", "camera_path", type=click.Path(dir_okay=False), help="Camera JSON file."),
        click.option("--fov", nargs=2, type=float, metavar="H V",
                     help="Instead of --camera: horizontal and vertical field of view, degrees."),
        click.option("--resolution-at-1m", type=float, metavar="R",
                     help="Instead of --camera: metres per pixel at 1 m altitude."),
        click.option("--crs", help="Projected CRS of the navigation's x, y (anything pyproj reads, e.g. EPSG:32625)."),
        click.option("--degrees", is_flag=True, help="The navigation's angles are degrees (default radians)."),
        click.option("--depth-column", type=int, metavar="N",
                     help="Column number (1-based) of the vehicle's depth, m positive down, when the header "
                          "does not name it 'depth'."),
        click.option("--skip-bad-frames", is_flag=True,
                     help="Skip bad frames (listed at the end) instead of failing."),
    ]):
        f = option(f)
    return f


class ProgressDisplay:
    """A ``progress(fraction, message)`` callback drawing on stderr."""

    def __init__(self, mode: str):
        self.mode = mode
        self.bar = None
        self.start = time.monotonic()

    def __call__(self, fraction: float, message: str):
        if self.mode == "json":
            sys.stderr.write(json.dumps({"progress": round(float(fraction), 4), "message": message,
                                         "elapsed": round(time.monotonic() - self.start, 3)}) + "\n")
            sys.stderr.flush()
        elif self.mode == "bar":
            if self.bar is None:
                from tqdm import tqdm  # lazy: lsgis --help loads no library

                self.bar = tqdm(total=1000, file=sys.stderr, leave=False, dynamic_ncols=True,
                                bar_format="{l_bar}{bar}| {elapsed}<{remaining}")
            self.bar.n = int(fraction * 1000)
            self.bar.set_description_str(message[:40], refresh=False)
            self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def renamed_option(old: str, param: str, new: str):
    """Accept the flag ``old`` for one release, hidden, as ``deprecated_<param>``: see :func:`chosen`."""
    return click.option(old, f"deprecated_{param}", hidden=True, help=f"Deprecated: {new}.")


def chosen(value, deprecated, old: str, new: str, note: str = ""):
    """The value of an option and of its :func:`renamed_option`; the old flag given warns on stderr."""
    if deprecated is not None:
        click.echo(f"lsgis: warning: {old} is deprecated, use {new}{note}", err=True)
        if value is None:
            value = deprecated
    return value


def threads_option(default: str):
    """``--threads N``: threads of a command that runs in one process (``optimize``, ``heading``).

    ``--workers`` meant these threads here and processes in ``lsgis cog``; it
    is still accepted here for one release, hidden, with a warning
    (:func:`chosen_threads`).
    """
    def decorate(f):
        f = click.option("--workers", "deprecated_workers", type=click.IntRange(min=1), hidden=True,
                         help="Deprecated here: --threads (--workers counts processes in lsgis cog).")(f)
        return click.option("--threads", type=click.IntRange(min=1), help=f"Registration threads [{default}].")(f)
    return decorate


def chosen_threads(threads, deprecated_workers, default=None):
    """The value of :func:`threads_option`'s options; a ``--workers`` given warns on stderr."""
    threads = chosen(threads, deprecated_workers, "--workers", "--threads",
                     " (in lsgis cog, --workers counts processes)")
    return default if threads is None else threads


#: Library parameters whose command-line flag is not their name with dashes (nor the name of the click
#: parameter that takes it): a value the CLI converts before the call.
FLAG_NAMES = {"columns": "--column", "max_rounds": "--rounds"}


def flag_spelling(command=None):
    """``spell(name)``: a library parameter named as the running command's flag (``camera_path`` -> ``--camera``).

    The library's messages name parameters (:meth:`lsgis.errors.LsgisError.spelled`);
    a click parameter of the same name, or of the name without ``_path``,
    gives its long flag, else :data:`FLAG_NAMES`, else the name stays.
    """
    if command is None:
        ctx = click.get_current_context(silent=True)
        command = ctx.command if ctx is not None else None
    flags = dict(FLAG_NAMES)
    for param in getattr(command, "params", ()):
        long = [o for o in getattr(param, "opts", ()) if o.startswith("--")]
        if long:
            flags[param.name] = long[0]

    def spell(name):
        return flags.get(name) or flags.get(name.removesuffix("_path")) or name

    return spell


def run(task, quiet=False, progress_mode="bar", as_json=False):
    """Run ``task(progress)``: report errors on one line, list skipped frames, set the exit code.

    Exit codes: 0 done, 1 bad input or a failed step (one-line message; also
    a full disk or a forbidden write the library did not name), 2 a usage
    error (click's: an unknown option, a missing argument), :data:`EXIT_INTERNAL`
    an internal error (a bug: the traceback only with ``LSGIS_DEBUG=1``), 130
    interrupted.
    With ``as_json`` the failure is also printed on stdout as one JSON object,
    ``{"error": ...}`` (:func:`error_dict`).
    """
    display = ProgressDisplay("none" if quiet else progress_mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BadFrameWarning)
        try:
            result = task(display)
        except LsgisError as exc:
            display.close()
            _emit_warnings(caught)
            _fail("error", one_line(exc.spelled(flag_spelling())), 1, as_json, exc)
        except KeyboardInterrupt as exc:
            display.close()
            click.echo("lsgis: interrupted", err=True)
            _fail(None, "interrupted", 130, as_json, exc)
        except Exception as exc:  # a bug: say so in one line, keep the traceback for debugging
            display.close()
            if isinstance(exc, OSError) and exc.errno in _ENVIRONMENT_ERRNOS:
                # Not a bug: the disk, the permissions or the system said no.
                _emit_warnings(caught)
                where = f"{exc.filename}: " if exc.filename else ""
                _fail("error", one_line(where + str(exc.strerror)), 1, as_json, exc)
            if os.environ.get("LSGIS_DEBUG"):
                traceback.print_exc()
            _fail("internal error", f"{type(exc).__name__}: {one_line(exc)}", EXIT_INTERNAL, as_json, exc,
                  " (set LSGIS_DEBUG=1 for the traceback)")
    display.close()
    _emit_warnings(caught)
    return result


def _fail(kind, message, code, as_json, exc=None, hint=""):
    """Say why on stderr (``lsgis: <kind>: <message>``), with --json also on stdout; exit ``code``."""
    if kind is not None:
        click.echo(f"lsgis: {kind}: {message}{hint}", err=True)
    if as_json:
        click.echo(json.dumps({"error": error_dict(message, code, exc)}))
    sys.exit(code)


def error_dict(message, code, exc=None) -> dict:
    """The ``"error"`` object of ``--json`` (docs/json.md): what went wrong and where.

    ``file``, ``line`` (1-based) and ``field`` are those of an
    :class:`~lsgis.errors.InputError` (or an OS error's file name), else None;
    ``parameter`` the library parameter of an :class:`~lsgis.errors.OptionError`.
    """
    file = getattr(exc, "path", None) or getattr(exc, "filename", None)
    return {"message": message, "type": type(exc).__name__ if exc is not None else None, "exit_code": code,
            "file": None if file is None else os.fsdecode(file), "line": getattr(exc, "line", None),
            "field": getattr(exc, "field", None), "parameter": getattr(exc, "parameter", None)}


def report(result, as_json, human):
    """Print ``result``: ``json.dumps(result.to_dict())`` with --json, else ``human(result)``'s lines."""
    if as_json:
        click.echo(json.dumps(result.to_dict()))
    else:
        human(result)


#: Longer messages (GDAL quotes whole SQL scripts) keep their start and their end.
MAX_MESSAGE = 600


def one_line(message) -> str:
    """``message`` on one line, its middle elided past :data:`MAX_MESSAGE` characters.

    Examples
    --------
    >>> one_line("a\\nb")
    'a b'
    >>> len(one_line("x" * 5000)) <= MAX_MESSAGE
    True
    """
    text = re.sub(r"\s*[\r\n]+\s*", " ", str(message)).strip()
    if len(text) > MAX_MESSAGE:
        half = (MAX_MESSAGE - 5) // 2
        text = f"{text[:half]} ... {text[-half:]}"
    return text


def _emit_warnings(caught):
    skipped = [w for w in caught if issubclass(w.category, BadFrameWarning)]
    others = [w for w in caught if not issubclass(w.category, BadFrameWarning)]
    for w in others:
        click.echo(f"lsgis: warning: {one_line(w.message)}", err=True)
    if skipped:
        click.echo(f"lsgis: skipped {len(skipped)} bad frame(s):", err=True)
        for w in skipped:
            click.echo(f"  {one_line(w.message)}", err=True)
