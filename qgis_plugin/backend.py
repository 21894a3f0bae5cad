"""How the plugin runs lsgis: the library in QGIS's Python, or the ``lsgis`` executable.

Every operation the plugin offers is one function here, with the same
signature in both modes, so the Processing algorithms, the dialog and the map
tool never care which one runs:

- *library*: ``import lsgis`` works in QGIS's Python; the call is made in
  process, progress through lsgis's ``progress(fraction, message)`` callback,
  Cancel by raising :class:`lsgis.errors.CancelledError` from it.
- *executable*: an ``lsgis`` program (a separate install, e.g. pipx or a
  conda env) is run as a child process with ``--progress json``; its stderr
  JSON lines are the progress, Cancel interrupts it.

Either way an lsgis error surfaces as :class:`LsgisRunError`, whose str() is
lsgis's own one-line message, and a cancelled run as :class:`RunCancelled`
with no output left behind. Nothing here imports Qt or QGIS.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Callable, NamedTuple

#: The exit code of an lsgis internal error (a bug), as docs/json.md gives it.
EXIT_INTERNAL = 70

#: Values of the "Run lsgis" setting.
MODES = ("auto", "library", "executable")

#: Variables QGIS sets for its own Python, GDAL and PROJ. An ``lsgis`` from
#: another environment (pip wheels bundle their own GDAL and PROJ) breaks on
#: them: PYTHONPATH/PYTHONHOME load QGIS's site-packages into the wrong
#: interpreter, and GDAL_DATA / PROJ_* (OSGeo4W and the macOS bundle set
#: them) point at data files of another version (PROJ refuses a proj.db of
#: the wrong layout).
CHILD_ENV_DROP = ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "GDAL_DATA", "GDAL_DRIVER_PATH")
CHILD_ENV_DROP_PREFIXES = ("PROJ_",)

#: After asking the child to stop (SIGINT: lsgis then removes its temporary
#: files), how long to wait before terminating it outright.
INTERRUPT_GRACE_S = 10.0


class LsgisRunError(Exception):
    """lsgis did not do what was asked; str() is its one-line message."""


class RunCancelled(Exception):
    """The user cancelled the run; nothing was left behind."""


_LIBRARY_OK = None


def library_available() -> bool:
    """Whether lsgis works in this process: it imports, and its native libraries behave.

    Importing is not enough. The QGIS application links GEOS, PROJ and GDAL
    itself; pip wheels of shapely, pyproj and rasterio bundle their own copies
    under renamed files but with the same symbol names, and inside the
    ``qgis`` or ``qgis_process`` executable those symbols can bind to QGIS's
    versions (seen on Debian 12's qgis_process: shapely's ``to_wkb`` fails
    with "WKB output dimension must be 2 or 3"). So a small round trip
    through each library is run once; any failure means "use the executable".
    """
    global _LIBRARY_OK
    if _LIBRARY_OK is None:
        try:
            _LIBRARY_OK = _in_fresh_thread(_library_self_test)
        except Exception:  # noqa: BLE001  (ImportError, an ABI clash: anything)
            _LIBRARY_OK = False
    return _LIBRARY_OK


def _library_self_test() -> bool:
    # lsgis first: the order the native libraries load in decides whether qgis_process crashes (SIGSEGV).
    # isort: off
    import lsgis.mosaic.compositor  # noqa: F401  (numpy, rasterio, cv2, shapely)
    import lsgis.products.query  # noqa: F401  (pyogrio)
    import numpy as np
    import pyogrio
    import pyproj
    import shapely
    from rasterio import Affine
    from rasterio.io import MemoryFile
    # isort: on

    box = shapely.box(0.0, 0.0, 1.0, 1.0)
    ok = shapely.equals(shapely.from_wkb(shapely.to_wkb(box)), box)
    ok &= pyproj.CRS.from_user_input("EPSG:32625").to_epsg() == 32625
    with MemoryFile() as memory:
        with memory.open(driver="GTiff", width=2, height=2, count=1, dtype="uint8", crs="EPSG:32625",
                         transform=Affine(1.0, 0.0, 0.0, 0.0, -1.0, 2.0)) as dst:
            dst.write(np.full((1, 2, 2), 7, np.uint8))
        with memory.open() as src:
            ok &= src.crs.to_epsg() == 32625 and int(src.read(1)[1, 1]) == 7
    ok &= bool(pyogrio.list_drivers().get("GPKG"))
    return bool(ok)


def child_environment(environ=None) -> dict:
    """A copy of ``environ`` (default ``os.environ``) without QGIS's Python/GDAL/PROJ variables."""
    env = dict(os.environ if environ is None else environ)
    for key in list(env):
        if key in CHILD_ENV_DROP or key.startswith(CHILD_ENV_DROP_PREFIXES):
            del env[key]
    return env


def temporary_siblings(path) -> list:
    """Temporaries lsgis leaves beside ``path`` if it is killed.

    The pattern is ``lsgis.io.output.temporary_name``'s
    (``.{stem}.lsgis-XXXXXXXX.tmp{suffix}``, plus GDAL sidecars after it).
    """
    path = Path(path)
    if not path.parent.is_dir():
        return []
    return sorted(path.parent.glob(f".{path.stem}.lsgis-*.tmp{path.suffix}*"))


class Backend:
    """Runs lsgis operations in one mode.

    Parameters
    ----------
    mode : str
        ``"library"`` or ``"executable"`` (see :func:`make_backend` for ``auto``).
    executable : str, optional
        The ``lsgis`` program for ``executable`` mode.
    log : callable, optional
        ``log(message)`` for warnings and child output worth showing.
    """

    def __init__(self, mode: str, executable: str | None = None, log=None):
        if mode not in ("library", "executable"):
            raise ValueError(f"mode {mode!r}")
        self.mode = mode
        self.executable = executable
        self.log = log or (lambda message: None)

    def __repr__(self):
        return f"Backend({self.mode!r}, {self.executable!r})"

    # -- operations ----------------------------------------------------------
    # Each is one entry of OPERATIONS (below the class): the lsgis command and
    # its arguments, the library call, and what the plugin keeps of the
    # result's to_dict() -- the same dict in both modes (docs/json.md).

    def build_mosaic(self, navigation, mosaic, gpkg, crs, camera=None, fov=None, pixel_size=None,
                     blend="multiband", degrees=False, skip_bad_frames=False, coverage_cell=0.1,
                     progress=None, cancelled=None, correction="lamp", dem=None, dem_band=1,
                     dem_depth_positive=None, altimeter="dvl", altitude_smoothing=0.0) -> dict:
        """``lsgis cog``: the mosaic COG and the survey GeoPackage.

        ``correction`` ``"lamp"`` (the default) or ``"none"`` (``--no-correction``, raw pixels).
        ``dem``: a terrain model file the frames are projected onto (``--dem``), read as
        ``dem_band``, ``dem_depth_positive`` (None: the file's tag; True: depths; False:
        elevations), ``altimeter`` and ``altitude_smoothing`` (frames) say (:data:`DEM_KEYS`).

        Returns ``{"mosaic": path, "gpkg": path, "pixel_size": metres}``.
        """
        p = dict(locals())
        try:
            return self._run("cog", p)
        except RunCancelled:
            # lsgis keeps a cancelled run's finished parts for ``--resume``; the
            # plugin offers no resume, so Cancel must leave nothing behind.
            shutil.rmtree(_work_folder(mosaic), ignore_errors=True)
            raise

    def footprints(self, navigation, gpkg, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                   coverage_cell=0.1, progress=None, cancelled=None, dem=None, dem_band=1, dem_depth_positive=None,
                   altimeter="dvl", altitude_smoothing=0.0) -> dict:
        """``lsgis footprints``: the survey GeoPackage alone (``dem`` & co. as :meth:`build_mosaic`'s).

        Returns ``{"gpkg": path}``.
        """
        return self._run("footprints", dict(locals()))

    def find_frames(self, gpkg, wkt, base_dir=None, limit=None, layer="footprints") -> list:
        """Frames whose footprint sees the geometry ``wkt`` (the GeoPackage's CRS), nearest first.

        The dicts of :func:`lsgis.products.query.find_frames`.
        """
        return self._run("frames", dict(locals(), progress=None, cancelled=None))

    def frame_geotiff(self, gpkg, index, out_dir, navigation, crs, camera=None, fov=None, degrees=False,
                      pixel_size=None, progress=None, cancelled=None, dem=None, dem_band=1, dem_depth_positive=None,
                      altimeter="dvl", altitude_smoothing=0.0) -> str:
        """One frame as a GeoTIFF on the mosaic's grid (built once, then reused); its path.

        ``dem`` & co. as :meth:`build_mosaic`'s: the terrain model the mosaic was projected onto
        (``lsgis frames --dem``), so the frame lands where the mosaic put it.
        """
        return self._run("frame_geotiff", dict(locals()))

    def export_area(self, mosaic, output, bbox=None, polygon=None, window=None, quality=90, progress=None,
                    cancelled=None) -> dict:
        """``lsgis export``: an area of a mosaic with its world file and CRS sidecar.

        Give one of ``bbox`` (xmin, ymin, xmax, ymax in the mosaic's CRS),
        ``polygon`` (``FILE[:LAYER]``) or ``window`` (col, row, width, height).
        Returns ``{"path": output, "files": [output, world file, CRS file],
        "window": (col, row, width, height), "valid_pixels": n}``.
        """
        return self._run("export", dict(locals()))

    def select_frames(self, navigation, output, max_overlap, crs=None, camera=None, fov=None, degrees=False,
                      skip_bad_frames=False, progress=None, cancelled=None) -> dict:
        """``lsgis select``: the navigation rows of the frames overlapping kept earlier ones at most ``max_overlap``.

        Returns ``{"navigation": output, "selected": n kept, "frames": n in the survey}``.
        """
        return self._run("select", dict(locals()))

    def compare_mosaics(self, a, b, output, changes=None, k_sigma=4.0, threshold=None, shift=None, clean_px=1,
                        progress=None, cancelled=None) -> dict:
        """``lsgis compare``: ``b`` co-registered onto ``a``, their difference COG and change mask.

        Returns ``{"difference", "changes", "shift": (dx, dy) metres (b minus a),
        "shift_px", "sigma", "threshold", "changed_fraction", "changed_area",
        "common_area"}``.
        """
        output = Path(output)
        changes = Path(changes) if changes else output.with_name(output.stem + ".changes.tif")
        return self._run("compare", dict(locals()))

    def write_gmml(self, navigation, output, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                   pixel_size=None, progress=None, cancelled=None) -> dict:
        """``lsgis gmml``: the survey's GMML file (the mosaic's blueprint).

        Returns ``{"gmml": output, "frames": nodes, "pixel_size": metres, "width": px, "height": px}``.
        """
        return self._run("gmml", dict(locals()))

    def join_navigation(self, navigation, images, output, crs="auto", max_gap=5.0, degrees=False,
                        time_format="%y%m%d_%H%M%S", time_regex=None, nav_time_format=None, columns=None,
                        skip_bad_frames=False, progress=None, cancelled=None) -> dict:
        """``lsgis navjoin``: each image's pose interpolated from a navigation time series at its time.

        ``images`` is a folder of images (times from their names) or an image
        list file; ``columns`` maps quantities to header names. Returns
        ``{"navigation": output, "frames": n, "crs": "EPSG:..." or None (the
        series' own x/y)}``.
        """
        return self._run("navjoin", dict(locals()))

    def optimize(self, navigation, output, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                 fixes=None, fiducials=None, report=None, nav_sigma=2.0, heading_sigma=5.0, attitude_sigma=0.5,
                 altitude_sigma=0.05, motion_sigma=0.1, detector="sift", rounds=4, workers=None, force=False,
                 progress=None, cancelled=None) -> dict:
        """``lsgis optimize``: the navigation globally aligned from registered frame pairs.

        ``fixes`` and ``fiducials`` are the optional constraint files, ``report``
        the optional report GeoPackage; ``heading_sigma`` None trusts the
        compass not at all (``--no-heading-prior``); ``motion_sigma`` None: no
        relative-motion constraints (``--no-motion``); ``workers`` None: all cores.
        Returns ``lsgis optimize --json``'s object: ``{"navigation": output,
        "report": path or None, "report_layers": [names], "tried", "accepted",
        "rms_before", "rms_after", "median_before", "median_after" (pair
        residuals, m), "cost_before", "cost_after", "shift_median", "shift_max"
        (m), "nav_only" (frames no registration reaches), "fix_ratio_max" (the
        worst fix's distance after, in sigmas), "warnings" (the consistency
        check's lines), "summary": [lines lsgis prints]}``.
        """
        return self._run("optimize", dict(locals()))

    def heading(self, navigation, output, camera=None, fov=None, crs=None, degrees=False, skip_bad_frames=False,
                window=None, step=1, fit="track", detector="sift", max_gap=5, keep_unrecovered=False, workers=None,
                progress=None, cancelled=None) -> dict:
        """``lsgis heading``: the navigation with each frame's heading rebuilt from the images and the track.

        ``window`` None: lsgis's default set size; ``workers`` None: lsgis's
        default (one thread). Returns ``{"navigation": output, "frames": n
        usable, "recovered", "interpolated", "unrecovered" (frames kept as
        recorded), "registered", "pairs" (consecutive pairs registered, tried),
        "residual_median", "residual_max" (sets against the track, m)}``.
        """
        return self._run("heading", dict(locals()))

    def bathymetry(self, navigation, output, crs, cell=0.5, camera=None, degrees=False, depth_column=None,
                   max_distance=None, smooth=0.0, method="linear", progress=None, cancelled=None) -> dict:
        """``lsgis bathymetry``: the seafloor elevation COG gridded from the navigation's depth and altitude.

        ``depth_column`` None: the header's ``depth`` column; ``max_distance`` None: lsgis's
        default. Returns ``lsgis bathymetry --json``'s keys (docs/json.md) but ``convention``:
        ``{"output": path, "soundings", "width", "height", "cell", "bounds": (xmin, ymin, xmax,
        ymax), "method", "max_distance" (m, the one used), "smooth", "elevation_min",
        "elevation_max", "elevation_mean" (m, positive up), "nodata_fraction"}``.
        """
        return self._run("bathymetry", dict(locals()))

    def _run(self, name, p):
        """Operation ``name`` of :data:`OPERATIONS` with parameters ``p``, in this backend's mode."""
        op = OPERATIONS[name]
        p.pop("self", None)
        outputs = [Path(o) for o in op.outputs(p)]
        if self.mode == "library":
            found = self._library(lambda report: op.call(p, report).to_dict(), outputs, p["progress"],
                                  p["cancelled"], op.command)
        else:
            # The user chose these outputs (QGIS asks before replacing a file); frames reuses its GeoTIFFs.
            overwrite = ["--overwrite"] if op.command != "frames" else []
            found = self._process([op.command, *op.args(p), *overwrite, "--json"], outputs, p["progress"],
                                  p["cancelled"])
        return op.read(found, p)

    # -- the two ways of running ---------------------------------------------

    def _library(self, call, outputs, progress, cancelled, command=None):
        import warnings

        from lsgis.cli.main import cli
        from lsgis.cli.options import flag_spelling
        from lsgis.errors import BadFrameWarning, CancelledError, LsgisError

        existed = {p: p.exists() for p in outputs}

        def report(fraction, message):
            if cancelled is not None and cancelled():
                raise CancelledError("cancelled")
            if progress is not None:
                progress(float(fraction), str(message))

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BadFrameWarning)
            try:
                result = _in_fresh_thread(call, report)
            except CancelledError:
                # lsgis removes its temporaries; an output it finished before its last report goes too.
                _remove_new(existed)
                raise RunCancelled() from None
            except LsgisError as exc:
                # The parameters named as the command's flags: the same words as the executable's message.
                raise LsgisRunError(exc.spelled(flag_spelling(cli.commands.get(command)))) from None
            except Exception as exc:  # a bug in lsgis: one line for the user, the traceback for the log
                self.log(traceback.format_exc())
                raise LsgisRunError(f"internal error: {type(exc).__name__}: {exc}") from None
            finally:
                for w in caught:
                    self.log(f"warning: {w.message}")
        if cancelled is not None and cancelled():
            # Cancel came after lsgis's last progress report: undo what it made.
            _remove_new(existed)
            raise RunCancelled()
        return result

    def _process(self, args, outputs, progress, cancelled) -> dict:
        """Run the executable with ``--json``; returns the JSON object it prints. Raises LsgisRunError / RunCancelled.

        Its failure is its stdout's ``{"error": {"message", "exit_code", ...}}``
        (docs/json.md), else (a program that died before printing it) the last
        ``lsgis: error:`` line on its stderr.
        """
        exe = self.executable
        if not exe:
            raise LsgisRunError("no lsgis executable is set (Settings > Options > Processing > Providers > lsgis)")
        if not (os.path.isfile(exe) and os.access(exe, os.X_OK)):
            raise LsgisRunError(f"the lsgis executable {exe} does not exist or cannot be run "
                                "(Settings > Options > Processing > Providers > lsgis)")
        argv = [exe, *args, "--progress", "json"]
        existed = {p: p.exists() for p in outputs}
        kwargs = {}
        if sys.platform == "win32":
            kwargs["creationflags"] = subprocess.CREATE_NO_WINDOW | subprocess.CREATE_NEW_PROCESS_GROUP
        else:
            kwargs["start_new_session"] = True  # a Ctrl-C in QGIS's terminal is not for the child
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, env=child_environment(), text=True,
                                    encoding="utf-8", errors="replace", **kwargs)
        except OSError as exc:
            raise LsgisRunError(f"cannot run {exe}: {exc.strerror or exc}") from None

        lines: queue.Queue = queue.Queue()
        stdout_chunks = []
        readers = [threading.Thread(target=_pump, args=(proc.stderr, lines.put), daemon=True),
                   threading.Thread(target=_pump, args=(proc.stdout, stdout_chunks.append), daemon=True)]
        for t in readers:
            t.start()
        errors, was_cancelled = [], False
        while True:
            try:
                line = lines.get(timeout=0.1)
            except queue.Empty:
                line = None
            if line is not None:
                self._stderr_line(line.rstrip("\n"), progress, errors)
            if not was_cancelled and cancelled is not None and cancelled():
                was_cancelled = True
                _stop(proc)
            if line is None and proc.poll() is not None and not readers[0].is_alive():
                break
        proc.wait()
        for t in readers:
            t.join()
        while not lines.empty():
            self._stderr_line(lines.get().rstrip("\n"), progress, errors)
        if was_cancelled:
            # Whatever the child managed: no partial (or even complete) output of a cancelled run.
            for p in outputs:
                for tmp in temporary_siblings(p):
                    _unlink(tmp)
            _remove_new(existed)
            raise RunCancelled()
        found = _json_object("".join(stdout_chunks))
        if proc.returncode != 0:
            error = found.get("error") if isinstance(found, dict) else None
            if isinstance(error, dict) and error.get("message"):
                internal = error.get("exit_code") == EXIT_INTERNAL
                raise LsgisRunError(("internal error: " if internal else "") + str(error["message"]))
            if proc.returncode == 2 and any("No such option: --json" in line for line in errors):
                raise LsgisRunError(f"the lsgis executable {exe} is older than this plugin (it has no --json): "
                                    "update it")
            message = errors[-1] if errors else f"{Path(exe).name} exited with status {proc.returncode}"
            raise LsgisRunError(message)
        if not isinstance(found, dict):
            raise LsgisRunError(f"{Path(exe).name} {args[0]} printed no JSON object: is it the lsgis executable?")
        return found

    def _stderr_line(self, line, progress, errors):
        if line.startswith("{"):
            try:
                item = json.loads(line)
            except ValueError:
                item = None
            if isinstance(item, dict) and "progress" in item:
                if progress is not None:
                    progress(float(item["progress"]), str(item.get("message", "")))
                return
        if line.startswith("lsgis: error: "):
            errors.append(line[len("lsgis: error: "):])
        elif line.startswith(("lsgis: internal error: ", "lsgis: interrupted")):
            errors.append(line[len("lsgis: "):])
        elif line.startswith("Error: No such option"):  # click's answer: an older lsgis
            errors.append(line)
        elif line.strip():
            self.log(line)


def make_backend(mode="auto", executable=None, log=None) -> Backend:
    """The backend for the plugin's settings.

    ``auto`` runs in process when ``import lsgis`` works, else the executable
    (the one set, else ``lsgis`` on PATH).

    Raises
    ------
    LsgisRunError
        Neither is available: the message says how to install lsgis.
    """
    mode = mode or "auto"
    if mode not in MODES:
        raise LsgisRunError(f"unknown lsgis mode {mode!r} (one of {', '.join(MODES)})")
    if mode in ("auto", "library") and library_available():
        return Backend("library", log=log)
    if mode == "library":
        raise LsgisRunError("lsgis cannot be imported in QGIS's Python: install it there, or set "
                            "Settings > Options > Processing > Providers > lsgis to run an executable")
    exe = executable or shutil.which("lsgis")
    if not exe:
        raise LsgisRunError("lsgis is not installed: install it in QGIS's Python, or give the path of an "
                            "lsgis executable in Settings > Options > Processing > Providers > lsgis")
    return Backend("executable", exe, log=log)


def _in_fresh_thread(function, *args):
    """``function(*args)`` in a new Python thread, waited for; its exception re-raised here.

    QGIS runs tasks and Processing algorithms on pooled QThreads, whose Python
    thread state is created and destroyed around each call. pyproj >= 3.7
    keeps its PROJ context in OS-thread storage but frees it with the thread
    state, so the second run on a reused QThread crashes in ``proj_create``
    (pyproj issues #1509 and #1622). A thread Python creates is new each time.
    """
    box = {}

    def target():
        try:
            box["result"] = function(*args)
        except BaseException as exc:  # noqa: BLE001  re-raised in the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=target, name="lsgis", daemon=True)
    thread.start()
    thread.join()
    if "error" in box:
        raise box["error"]
    return box.get("result")


def _work_folder(mosaic) -> Path:
    """The work folder ``lsgis.mosaic.engine.work_folder`` names (spelled out: executable mode cannot import lsgis)."""
    mosaic = Path(mosaic)
    return mosaic.with_name(f".{mosaic.name}.lsgis-work")


def _survey_args(camera, fov, crs, degrees, skip_bad_frames):
    args = ["--crs", crs] if crs else []
    if camera:
        args += ["--camera", str(camera)]
    if fov:
        args += ["--fov", *(repr(float(v)) for v in fov)]
    if degrees:
        args.append("--degrees")
    if skip_bad_frames:
        args.append("--skip-bad-frames")
    return args


#: ``lsgis export``'s sidecars by extension: (world file suffix, CRS file beside the stem or the name).
_EXPORT_SIDECARS = {".tif": (".tfw", ".prj"), ".tiff": (".tfw", ".prj"), ".png": (".pgw", None),
                    ".jpg": (".jgw", None), ".jpeg": (".jgw", None)}


def export_files(output) -> list:
    """The files ``lsgis export -o output`` writes: the image, its world file, its CRS (.prj or .aux.xml).

    As :func:`lsgis.products.export.export_area` names them; an unknown extension (which
    lsgis refuses) gives the image alone.
    """
    output = Path(output)
    if output.suffix.lower() not in _EXPORT_SIDECARS:
        return [output]
    world, prj = _EXPORT_SIDECARS[output.suffix.lower()]
    base = output.with_suffix("")
    meta = base.with_name(base.name + prj) if prj else output.with_name(output.name + ".aux.xml")
    return [output, base.with_name(base.name + world), meta]


def _json_object(stdout):
    """The JSON object ``--json`` printed (its last line that parses), or None."""
    for line in reversed(stdout.strip().splitlines()):
        try:
            return json.loads(line)
        except ValueError:
            continue
    return None


def _number(value) -> str:
    return repr(float(value))


def _flags(p, *pairs) -> list:
    """``[flag, value]`` for each ``(flag, key)`` whose ``p[key]`` is given."""
    return [a for flag, key in pairs if p.get(key) not in (None, "") for a in (flag, str(p[key]))]


class Operation(NamedTuple):
    """One lsgis operation as the plugin runs it.

    ``args(p)``: the command's arguments for the executable (``--json`` and
    ``--progress json`` are added); ``call(p, progress)``: the library call,
    returning the result object whose ``to_dict()`` the command prints;
    ``read(found, p)``: what the :class:`Backend` method returns from that
    dict; ``outputs(p)``: the files it writes (removed on Cancel).
    """

    command: str
    args: Callable
    call: Callable
    read: Callable
    outputs: Callable = lambda p: []


#: The terrain model's parameters of :meth:`Backend.build_mosaic` and :meth:`Backend.footprints`.
DEM_KEYS = ("dem", "dem_band", "dem_depth_positive", "altimeter", "altitude_smoothing")


def _dem_args(p) -> list:
    """``--dem FILE`` and its options (none without a DEM: lsgis's defaults then mean nothing)."""
    if not p["dem"]:
        return []
    args = ["--dem", str(p["dem"]), "--dem-band", str(p["dem_band"]), "--altimeter", str(p["altimeter"]),
            "--altitude-smoothing", _number(p["altitude_smoothing"])]
    if p["dem_depth_positive"] is not None:
        args.append("--dem-depth-positive" if p["dem_depth_positive"] else "--dem-elevation")
    return args


def _dem_source(p):
    """The library's ``dem`` argument: a :class:`lsgis.io.dem.DemSource`, or None (the flat seafloor)."""
    from lsgis.io.dem import DemSource

    if not p["dem"]:
        return None
    # Passed as given: lsgis checks them and names a bad one (`dem_band`, ...) as the executable does.
    return DemSource(str(p["dem"]), p["dem_band"], p["dem_depth_positive"], p["altimeter"], p["altitude_smoothing"])


def _cog_args(p):
    args = [str(p["navigation"]), *_survey_args(p["camera"], p["fov"], p["crs"], p["degrees"], p["skip_bad_frames"]),
            "-o", str(p["mosaic"]), "--gpkg", str(p["gpkg"]), "--blend", p["blend"],
            "--coverage-cell", _number(p["coverage_cell"])]
    if p["correction"] == "none":
        args.append("--no-correction")
    if p["pixel_size"]:
        args += ["--pixel-size", _number(p["pixel_size"])]
    return args + _dem_args(p)


def _cog_call(p, report):
    from lsgis.workflows import mosaic_from_files

    return mosaic_from_files(p["navigation"], p["mosaic"], p["crs"], camera_path=p["camera"], fov=p["fov"],
                             degrees=p["degrees"], skip_bad_frames=p["skip_bad_frames"], gpkg_path=p["gpkg"],
                             pixel_size=p["pixel_size"], blend=p["blend"], coverage_cell=p["coverage_cell"],
                             correction=p["correction"], dem=_dem_source(p), progress=report)


def _footprints_args(p):
    return _survey_command_args(("-o", "gpkg"), ("--coverage-cell", "coverage_cell"))(p) + _dem_args(p)


def _footprints_call(p, report):
    from lsgis.workflows import footprints_from_files

    return footprints_from_files(p["navigation"], p["gpkg"], p["crs"], camera_path=p["camera"], fov=p["fov"],
                                 degrees=p["degrees"], skip_bad_frames=p["skip_bad_frames"],
                                 coverage_cell=p["coverage_cell"], dem=_dem_source(p), progress=report)


def _bathymetry_args(p):
    args = [str(p["navigation"]), "-o", str(p["output"]), "--crs", p["crs"], "--cell", _number(p["cell"]),
            "--smooth", _number(p["smooth"]), "--method", p["method"]]
    args += _flags(p, ("--camera", "camera"), ("--depth-column", "depth_column"))
    if p["max_distance"] is not None:
        args += ["--max-distance", _number(p["max_distance"])]
    return args + (["--degrees"] if p["degrees"] else [])


def _bathymetry_call(p, report):
    from lsgis.workflows import bathymetry_from_files

    return bathymetry_from_files(p["navigation"], p["output"], p["crs"], cell=p["cell"], camera_path=p["camera"],
                                 degrees=p["degrees"], depth_column=p["depth_column"],
                                 max_distance=p["max_distance"], smooth=p["smooth"], method=p["method"],
                                 progress=report)


def _frames_call(p, report):
    from lsgis.products.query import geometry_from_wkt
    from lsgis.workflows import query_frames

    return query_frames(p["gpkg"], geometry_from_wkt(p["wkt"]), layer=p["layer"], base_dir=p["base_dir"],
                        limit=p["limit"])


def _frame_geotiff_args(p):
    args = [str(p["gpkg"]), "--index", str(int(p["index"])), "--frames-dir", str(p["out_dir"]),
            "--navigation", str(p["navigation"]), "--crs", p["crs"]]
    args += ["--camera", str(p["camera"])] if p["camera"] else ["--fov", *(_number(v) for v in p["fov"])]
    if p["degrees"]:
        args.append("--degrees")
    if p["pixel_size"]:
        args += ["--pixel-size", _number(p["pixel_size"])]
    return args + _dem_args(p)


def _frame_geotiff_call(p, report):
    from lsgis.workflows import query_frames

    return query_frames(p["gpkg"], indices=[int(p["index"])], frames_dir=p["out_dir"], navigation=p["navigation"],
                        crs=p["crs"], camera_path=p["camera"], fov=p["fov"], degrees=p["degrees"],
                        pixel_size=p["pixel_size"], progress=report, dem=_dem_source(p))


def _export_args(p):
    args = [str(p["mosaic"]), "-o", str(p["output"]), "--quality", str(int(p["quality"]))]
    for flag, key, convert in (("--bbox", "bbox", _number), ("--window", "window", lambda v: str(int(v)))):
        if p[key] is not None:
            args += [flag, *(convert(v) for v in p[key])]
    return args + _flags(p, ("--polygon", "polygon"))


def _export_call(p, report):
    from lsgis.products.export import export_area

    return export_area(p["mosaic"], p["output"], bbox=p["bbox"], polygon=p["polygon"], window=p["window"],
                       quality=int(p["quality"]), progress=report)


def _select_call(p, report):
    from lsgis.workflows import select_from_files

    return select_from_files(p["navigation"], p["output"], float(p["max_overlap"]), camera_path=p["camera"],
                             fov=p["fov"], degrees=p["degrees"], skip_bad_frames=p["skip_bad_frames"], crs=p["crs"])


def _compare_args(p):
    args = [str(p["a"]), str(p["b"]), "-o", str(p["output"]), "--changes", str(p["changes"]),
            "--k-sigma", _number(p["k_sigma"]), "--clean", str(int(p["clean_px"]))]
    if p["threshold"] is not None:
        args += ["--threshold", _number(p["threshold"])]
    if p["shift"] is not None:
        args += ["--shift", *(_number(v) for v in p["shift"])]
    return args


def _compare_call(p, report):
    from lsgis.products.compare import compare_mosaics

    return compare_mosaics(p["a"], p["b"], p["output"], changes_path=p["changes"], k_sigma=float(p["k_sigma"]),
                           threshold=p["threshold"], shift=p["shift"], clean_px=int(p["clean_px"]), progress=report)


def _gmml_call(p, report):
    from lsgis.workflows import gmml_from_files

    return gmml_from_files(p["navigation"], p["output"], p["crs"], camera_path=p["camera"], fov=p["fov"],
                           degrees=p["degrees"], skip_bad_frames=p["skip_bad_frames"], pixel_size=p["pixel_size"])


def _navjoin_args(p):
    args = [str(p["navigation"]), "--images", str(p["images"]), "-o", str(p["output"]), "--crs", p["crs"] or "auto",
            "--max-gap", _number(p["max_gap"]), "--time-pattern", p["time_format"]]
    args += _flags(p, ("--time-regex", "time_regex"), ("--nav-time-format", "nav_time_format"))
    for quantity, name in (p["columns"] or {}).items():
        args += ["--column", f"{quantity}={name}"]
    return args + [flag for flag, key in (("--degrees", "degrees"), ("--skip-bad-frames", "skip_bad_frames"))
                   if p[key]]


def _navjoin_call(p, report):
    from lsgis.io.navjoin import join_navigation

    return join_navigation(p["navigation"], p["images"], p["output"], crs=p["crs"] or "auto",
                           max_gap=float(p["max_gap"]), degrees=p["degrees"], time_format=p["time_format"],
                           time_regex=p["time_regex"], nav_time_format=p["nav_time_format"],
                           columns=p["columns"] or None, skip_bad_frames=p["skip_bad_frames"], progress=report)


def _optimize_args(p):
    args = [str(p["navigation"]), *_survey_args(p["camera"], p["fov"], p["crs"], p["degrees"], p["skip_bad_frames"]),
            "-o", str(p["output"]), "--nav-sigma", _number(p["nav_sigma"]),
            "--attitude-sigma", _number(p["attitude_sigma"]), "--altitude-sigma", _number(p["altitude_sigma"]),
            "--detector", p["detector"], "--rounds", str(int(p["rounds"]))]
    args += ["--no-heading-prior"] if p["heading_sigma"] is None else ["--heading-sigma", _number(p["heading_sigma"])]
    args += ["--no-motion"] if p["motion_sigma"] is None else ["--motion-sigma", _number(p["motion_sigma"])]
    args += _flags(p, ("--fixes", "fixes"), ("--fiducials", "fiducials"), ("--report", "report"))
    if p["workers"]:
        args += ["--threads", str(int(p["workers"]))]
    return args + (["--force"] if p["force"] else [])


def _optimize_call(p, report):
    from lsgis.workflows import optimize_from_files

    def optional(v):
        return None if v is None else float(v)

    return optimize_from_files(p["navigation"], p["output"], p["crs"], camera_path=p["camera"], fov=p["fov"],
                               degrees=p["degrees"], fixes_path=p["fixes"], fiducials_path=p["fiducials"],
                               report_path=p["report"], skip_bad_frames=p["skip_bad_frames"], progress=report,
                               nav_sigma=float(p["nav_sigma"]), heading_sigma=optional(p["heading_sigma"]),
                               attitude_sigma=float(p["attitude_sigma"]), altitude_sigma=float(p["altitude_sigma"]),
                               motion_sigma=optional(p["motion_sigma"]), detector=p["detector"],
                               max_rounds=int(p["rounds"]), threads=int(p["workers"]) if p["workers"] else None,
                               force=p["force"])


def _heading_args(p):
    args = [str(p["navigation"]), *_survey_args(p["camera"], p["fov"], p["crs"], p["degrees"], p["skip_bad_frames"]),
            "-o", str(p["output"]), "--step", str(int(p["step"])), "--fit", p["fit"], "--detector", p["detector"],
            "--max-gap", str(int(p["max_gap"]))]
    for flag, key in (("--window", "window"), ("--threads", "workers")):
        if p[key]:
            args += [flag, str(int(p[key]))]
    return args + (["--keep-unrecovered"] if p["keep_unrecovered"] else [])


def _heading_call(p, report):
    from lsgis.align.heading import HeadingOptions
    from lsgis.align.registration import RegistrationOptions
    from lsgis.workflows import heading_from_files

    options = HeadingOptions(step=int(p["step"]), fit=p["fit"], max_gap=int(p["max_gap"]),
                             keep_unrecovered=bool(p["keep_unrecovered"]),
                             registration=RegistrationOptions(detector=p["detector"]))
    extra = {name: int(p[k]) for name, k in (("window", "window"), ("threads", "workers")) if p[k]}
    return heading_from_files(p["navigation"], p["output"], camera_path=p["camera"], fov=p["fov"],
                              degrees=p["degrees"], skip_bad_frames=p["skip_bad_frames"], crs=p["crs"],
                              options=options, progress=report, **extra)


def _keep(*keys, **renamed):
    """A reader keeping these keys of the result's dict (lists as tuples), and the given paths of ``p``."""
    def read(found, p):
        kept = {k: tuple(found[k]) if isinstance(found[k], list) else found[k] for k in keys}
        return {**{name: None if p[key] is None else str(p[key]) for name, key in renamed.items()}, **kept}
    return read


def _survey_command_args(*extra):
    """Arguments of a command taking NAVIGATION, the survey options, ``-o`` and these ``(flag, key)``."""
    def args(p):
        out = [str(p["navigation"]), *_survey_args(p["camera"], p["fov"], p.get("crs"), p["degrees"],
                                                  p["skip_bad_frames"])]
        for flag, key in extra:
            if p.get(key) not in (None, ""):
                out += [flag, str(p[key]) if flag == "-o" else _number(p[key])]
        return out
    return args


#: Every operation the plugin runs, by :meth:`Backend._run` name.
OPERATIONS = {
    "cog": Operation("cog", _cog_args, _cog_call, _keep("pixel_size", mosaic="mosaic", gpkg="gpkg"),
                     lambda p: [p["mosaic"], p["gpkg"]]),
    "footprints": Operation("footprints", _footprints_args, _footprints_call, _keep(gpkg="gpkg"),
                            lambda p: [p["gpkg"]]),
    "frames": Operation("frames", lambda p: [str(p["gpkg"]), "--wkt", p["wkt"], "--layer", p["layer"],
                                             *_flags(p, ("--images-dir", "base_dir"), ("--limit", "limit"))],
                        _frames_call, lambda found, p: found["frames"]),
    "frame_geotiff": Operation("frames", _frame_geotiff_args, _frame_geotiff_call,
                               lambda found, p: found["frames"][0]["geotiff"]),
    "export": Operation("export", _export_args, _export_call,
                        lambda found, p: {"path": str(p["output"]),
                                          "files": [str(f) for f in export_files(p["output"])],
                                          "window": tuple(found["window"]), "valid_pixels": found["valid_pixels"]},
                        lambda p: export_files(p["output"])),
    "select": Operation("select", _survey_command_args(("--max-overlap", "max_overlap"), ("-o", "output")),
                        _select_call, _keep("selected", "frames", navigation="output"), lambda p: [p["output"]]),
    "compare": Operation("compare", _compare_args, _compare_call,
                         _keep("shift", "shift_px", "sigma", "threshold", "changed_fraction", "changed_area",
                               "common_area", difference="output", changes="changes"),
                         lambda p: [p["output"], p["changes"]]),
    "gmml": Operation("gmml", _survey_command_args(("-o", "output"), ("--pixel-size", "pixel_size")), _gmml_call,
                      _keep("frames", "pixel_size", "width", "height", gmml="output"), lambda p: [p["output"]]),
    "navjoin": Operation("navjoin", _navjoin_args, _navjoin_call, _keep("frames", "crs", navigation="output"),
                         lambda p: [p["output"]]),
    "optimize": Operation("optimize", _optimize_args, _optimize_call, lambda found, p: found,
                          lambda p: [p["output"]] + ([p["report"]] if p["report"] else [])),
    "bathymetry": Operation("bathymetry", _bathymetry_args, _bathymetry_call,
                            _keep("soundings", "width", "height", "cell", "bounds", "method", "max_distance",
                                  "smooth", "elevation_min", "elevation_max", "elevation_mean", "nodata_fraction",
                                  output="output"), lambda p: [p["output"]]),
    "heading": Operation("heading", _heading_args, _heading_call,
                         _keep("frames", "recovered", "interpolated", "unrecovered", "registered", "pairs",
                               "residual_median", "residual_max", navigation="output"), lambda p: [p["output"]]),
}


def _pump(stream, put):
    for line in iter(stream.readline, ""):
        put(line)
    stream.close()


def _stop(proc):
    """Ask the child to stop cleanly, then make it."""
    if proc.poll() is not None:
        return
    if sys.platform != "win32":
        # SIGINT is KeyboardInterrupt in lsgis: its OutputSet removes the temporaries, exit 130.
        proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + INTERRUPT_GRACE_S
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()


def _unlink(path):
    try:
        Path(path).unlink()
    except OSError:
        pass


def _remove_new(existed: dict):
    for path, was_there in existed.items():
        if not was_there and path.exists():
            _unlink(path)
