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
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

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
    import lsgis.mosaic  # noqa: F401  (numpy, rasterio, cv2, shapely)
    import lsgis.query  # noqa: F401  (pyogrio)
    import numpy as np
    import pyogrio
    import pyproj
    import shapely
    from rasterio import Affine
    from rasterio.io import MemoryFile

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

    The pattern is ``lsgis.output.temporary_name``'s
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

    def build_mosaic(self, navigation, mosaic, gpkg, crs, camera=None, fov=None, pixel_size=None,
                     blend="multiband", degrees=False, skip_bad_frames=False, coverage_cell=0.1,
                     progress=None, cancelled=None, correction="lamp") -> dict:
        """``lsgis cog``: the mosaic COG and the survey GeoPackage.

        ``correction`` ``"lamp"`` (the default) or ``"none"`` (``--no-correction``, raw pixels).

        Returns ``{"mosaic": path, "gpkg": path, "pixel_size": metres}``.
        """
        try:
            return self._build_mosaic(navigation, mosaic, gpkg, crs, camera, fov, pixel_size, blend, degrees,
                                      skip_bad_frames, coverage_cell, progress, cancelled, correction)
        except RunCancelled:
            # lsgis keeps a cancelled run's finished parts for ``--resume``; the
            # plugin offers no resume, so Cancel must leave nothing behind.
            shutil.rmtree(_work_folder(mosaic), ignore_errors=True)
            raise

    def _build_mosaic(self, navigation, mosaic, gpkg, crs, camera, fov, pixel_size, blend, degrees,
                      skip_bad_frames, coverage_cell, progress, cancelled, correction="lamp") -> dict:
        outputs = [Path(mosaic), Path(gpkg)]
        if self.mode == "library":
            def call(report):
                from lsgis.mosaic import mosaic_from_files

                result = mosaic_from_files(navigation, mosaic, crs, camera_path=camera, fov=fov,
                                           degrees=degrees, skip_bad_frames=skip_bad_frames, gpkg_path=gpkg,
                                           pixel_size=pixel_size, blend=blend, coverage_cell=coverage_cell,
                                           correction=correction, progress=report)
                return result.grid.pixel_size
            size = self._library(call, outputs, progress, cancelled)
        else:
            args = ["cog", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "-o", str(mosaic), "--gpkg", str(gpkg), "--blend", blend,
                    "--coverage-cell", repr(float(coverage_cell))]
            if correction == "none":
                args.append("--no-correction")
            if pixel_size:
                args += ["--pixel-size", repr(float(pixel_size))]
            out = self._process(args, outputs, progress, cancelled)
            size = _pixel_size_from_output(out, pixel_size)
        return {"mosaic": str(mosaic), "gpkg": str(gpkg), "pixel_size": size}

    def footprints(self, navigation, gpkg, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                   coverage_cell=0.1, progress=None, cancelled=None) -> dict:
        """``lsgis footprints``: the survey GeoPackage alone. Returns ``{"gpkg": path}``."""
        outputs = [Path(gpkg)]
        if self.mode == "library":
            def call(report):
                from lsgis.mosaic import footprints_from_files

                footprints_from_files(navigation, gpkg, crs, camera_path=camera, fov=fov, degrees=degrees,
                                      skip_bad_frames=skip_bad_frames, coverage_cell=coverage_cell,
                                      progress=report)
            self._library(call, outputs, progress, cancelled)
        else:
            args = ["footprints", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "-o", str(gpkg), "--coverage-cell", repr(float(coverage_cell))]
            self._process(args, outputs, progress, cancelled)
        return {"gpkg": str(gpkg)}

    def find_frames(self, gpkg, wkt, base_dir=None, limit=None, layer="footprints") -> list:
        """Frames whose footprint sees the geometry ``wkt`` (the GeoPackage's CRS), nearest first.

        The dicts of :func:`lsgis.query.find_frames`.
        """
        if self.mode == "library":
            def call(report):
                import shapely

                from lsgis.errors import OptionError
                from lsgis.query import find_frames

                try:
                    geometry = shapely.from_wkt(wkt)
                except shapely.errors.GEOSException as exc:
                    raise OptionError(f"not a geometry: {exc}") from None
                return find_frames(gpkg, geometry, layer=layer, base_dir=base_dir, limit=limit)
            return self._library(call, [], None, None)
        args = ["frames", str(gpkg), "--wkt", wkt, "--json", "--layer", layer, "--progress", "none"]
        if base_dir is not None:
            args += ["--images-dir", str(base_dir)]
        if limit is not None:
            args += ["--limit", str(int(limit))]
        return json.loads(self._process(args, [], None, None, progress_flag=False))

    def frame_geotiff(self, gpkg, index, out_dir, navigation, crs, camera=None, fov=None, degrees=False,
                      pixel_size=None, progress=None, cancelled=None) -> str:
        """One frame as a GeoTIFF on the mosaic's grid (built once, then reused); its path."""
        if self.mode == "library":
            def call(report):
                from lsgis.query import frame_geotiffs

                [path] = frame_geotiffs(navigation, [int(index)], out_dir, crs, camera_path=camera, fov=fov,
                                        degrees=degrees, pixel_size=pixel_size, progress=report)
                return str(path)
            return self._library(call, [], progress, cancelled)
        args = ["frames", str(gpkg), "--index", str(int(index)), "--json", "--geotiff-dir", str(out_dir),
                "--navigation", str(navigation), "--crs", crs]
        args += ["--camera", str(camera)] if camera else ["--fov", *(repr(float(v)) for v in fov)]
        if degrees:
            args.append("--degrees")
        if pixel_size:
            args += ["--pixel-size", repr(float(pixel_size))]
        [found] = json.loads(self._process(args, [], progress, cancelled))
        return found["geotiff"]

    def export_area(self, mosaic, output, bbox=None, polygon=None, window=None, quality=90, progress=None,
                    cancelled=None) -> dict:
        """``lsgis export``: an area of a mosaic with its world file and CRS sidecar.

        Give one of ``bbox`` (xmin, ymin, xmax, ymax in the mosaic's CRS),
        ``polygon`` (``FILE[:LAYER]``) or ``window`` (col, row, width, height).
        Returns ``{"path": output, "files": [output, world file, CRS file],
        "window": (col, row, width, height), "valid_pixels": n}``.
        """
        files = export_files(output)
        if self.mode == "library":
            def call(report):
                from lsgis.export import export_area

                r = export_area(mosaic, output, bbox=bbox, polygon=polygon, window=window, quality=int(quality),
                                progress=report)
                return {"window": tuple(int(v) for v in r.window), "valid_pixels": int(r.valid_pixels)}
            found = self._library(call, files, progress, cancelled)
        else:
            args = ["export", str(mosaic), "-o", str(output), "--quality", str(int(quality))]
            if bbox is not None:
                args += ["--bbox", *(repr(float(v)) for v in bbox)]
            if polygon is not None:
                args += ["--polygon", str(polygon)]
            if window is not None:
                args += ["--window", *(str(int(v)) for v in window)]
            out = self._process(args, files, progress, cancelled)
            found = {"window": None, "valid_pixels": None}
            match = re.search(r"\((\d+) x (\d+) px from column (\d+), row (\d+); (\d+) valid\)", out)
            if match:
                w, h, col, row, valid = (int(v) for v in match.groups())
                found = {"window": (col, row, w, h), "valid_pixels": valid}
        return {"path": str(output), "files": [str(p) for p in files], **found}

    def select_frames(self, navigation, output, max_overlap, crs=None, camera=None, fov=None, degrees=False,
                      skip_bad_frames=False, progress=None, cancelled=None) -> dict:
        """``lsgis select``: the navigation rows of the frames overlapping kept earlier ones at most ``max_overlap``.

        Returns ``{"navigation": output, "selected": n kept, "frames": n in the survey}``.
        """
        outputs = [Path(output)]
        if self.mode == "library":
            def call(report):
                from lsgis.select import select_from_files

                survey, kept = select_from_files(navigation, output, float(max_overlap), camera_path=camera,
                                                 fov=fov, degrees=degrees, skip_bad_frames=skip_bad_frames,
                                                 crs=crs)
                return {"selected": int(len(kept)), "frames": int(len(survey))}
            counts = self._library(call, outputs, progress, cancelled)
        else:
            args = ["select", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "--max-overlap", repr(float(max_overlap)), "-o", str(output)]
            out = self._process(args, outputs, progress, cancelled)
            match = re.search(r"selected (\d+) of (\d+) frames", out)
            counts = ({"selected": int(match.group(1)), "frames": int(match.group(2))} if match
                      else {"selected": None, "frames": None})
        return {"navigation": str(output), **counts}

    def compare_mosaics(self, a, b, output, changes=None, k_sigma=4.0, threshold=None, shift=None, clean_px=1,
                        progress=None, cancelled=None) -> dict:
        """``lsgis compare``: ``b`` co-registered onto ``a``, their difference COG and change mask.

        Returns ``{"difference", "changes", "shift": (dx, dy) metres (b minus a),
        "shift_px", "sigma", "threshold", "changed_fraction", "changed_area",
        "common_area"}`` (numbers the executable does not print are None).
        """
        output = Path(output)
        changes = Path(changes) if changes else output.with_name(output.stem + ".changes.tif")
        outputs = [output, changes]
        if self.mode == "library":
            def call(report):
                from lsgis.compare import compare_mosaics

                r = compare_mosaics(a, b, output, changes_path=changes, k_sigma=float(k_sigma),
                                    threshold=threshold, shift=shift, clean_px=int(clean_px), progress=report)
                return {"shift": tuple(float(v) for v in r.shift), "shift_px": tuple(float(v) for v in r.shift_px),
                        "sigma": float(r.sigma), "threshold": float(r.threshold),
                        "changed_fraction": float(r.changed_fraction), "changed_area": float(r.changed_area),
                        "common_area": float(r.common_area)}
            found = self._library(call, outputs, progress, cancelled)
        else:
            args = ["compare", str(a), str(b), "-o", str(output), "--changes", str(changes),
                    "--k-sigma", repr(float(k_sigma)), "--clean", str(int(clean_px))]
            if threshold is not None:
                args += ["--threshold", repr(float(threshold))]
            if shift is not None:
                args += ["--shift", *(repr(float(v)) for v in shift)]
            found = _compare_from_output(self._process(args, outputs, progress, cancelled))
        return {"difference": str(output), "changes": str(changes), **found}

    def write_gmml(self, navigation, output, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                   pixel_size=None, progress=None, cancelled=None) -> dict:
        """``lsgis gmml``: the survey's GMML file (the mosaic's blueprint).

        Returns ``{"gmml": output, "frames": nodes, "pixel_size": metres, "width": px, "height": px}``.
        """
        outputs = [Path(output)]
        if self.mode == "library":
            def call(report):
                from lsgis.gmml import gmml_from_files

                survey, grid = gmml_from_files(navigation, output, crs, camera_path=camera, fov=fov, degrees=degrees,
                                               skip_bad_frames=skip_bad_frames, pixel_size=pixel_size)
                return {"frames": int(len(survey)), "pixel_size": float(grid.pixel_size), "width": int(grid.width),
                        "height": int(grid.height)}
            found = self._library(call, outputs, progress, cancelled)
        else:
            args = ["gmml", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "-o", str(output)]
            if pixel_size:
                args += ["--pixel-size", repr(float(pixel_size))]
            out = self._process(args, outputs, progress, cancelled)
            match = re.search(r"\((\d+) nodes; mosaic (\d+) x (\d+) px, ([0-9.eE+-]+) m\)", out)
            found = ({"frames": int(match.group(1)), "width": int(match.group(2)), "height": int(match.group(3)),
                      "pixel_size": float(match.group(4))} if match
                     else {"frames": None, "width": None, "height": None, "pixel_size": pixel_size})
        return {"gmml": str(output), **found}

    def join_navigation(self, navigation, images, output, crs="auto", max_gap=5.0, degrees=False,
                        time_format="%y%m%d_%H%M%S", time_regex=None, nav_time_format=None, columns=None,
                        skip_bad_frames=False, progress=None, cancelled=None) -> dict:
        """``lsgis navjoin``: each image's pose interpolated from a navigation time series at its time.

        ``images`` is a folder of images (times from their names) or an image
        list file; ``columns`` maps quantities to header names. Returns
        ``{"navigation": output, "frames": n, "crs": "EPSG:..." or None (the
        series' own x/y)}``.
        """
        outputs = [Path(output)]
        if self.mode == "library":
            def call(report):
                from lsgis.navjoin import join_navigation

                r = join_navigation(navigation, images, output, crs=crs or "auto", max_gap=float(max_gap),
                                    degrees=degrees, time_format=time_format, time_regex=time_regex,
                                    nav_time_format=nav_time_format, columns=columns or None,
                                    skip_bad_frames=skip_bad_frames, progress=report)
                epsg = r.crs.to_epsg() if r.crs is not None else None
                return {"frames": int(r.frames),
                        "crs": None if r.crs is None else (f"EPSG:{epsg}" if epsg else r.crs.to_string())}
            found = self._library(call, outputs, progress, cancelled)
        else:
            args = ["navjoin", str(navigation), "--images", str(images), "-o", str(output), "--crs", crs or "auto",
                    "--max-gap", repr(float(max_gap)), "--time-pattern", time_format]
            for flag, value in (("--time-regex", time_regex), ("--nav-time-format", nav_time_format)):
                if value:
                    args += [flag, value]
            for quantity, name in (columns or {}).items():
                args += ["--column", f"{quantity}={name}"]
            if degrees:
                args.append("--degrees")
            if skip_bad_frames:
                args.append("--skip-bad-frames")
            out = self._process(args, outputs, progress, cancelled)
            first = out.strip().splitlines()[0] if out.strip() else ""
            match = re.search(r"\((\d+) frames, x/y in (.*?)(?:, projected from lon/lat)?\)$", first)
            found = {"frames": None, "crs": None}
            if match:
                found = {"frames": int(match.group(1)),
                         "crs": None if match.group(2) == "the series' own x/y CRS" else match.group(2)}
        return {"navigation": str(output), **found}

    def optimize(self, navigation, output, crs, camera=None, fov=None, degrees=False, skip_bad_frames=False,
                 fixes=None, fiducials=None, report=None, nav_sigma=2.0, heading_sigma=5.0, attitude_sigma=0.5,
                 altitude_sigma=0.05, motion_sigma=0.1, detector="sift", rounds=4, workers=None, force=False,
                 progress=None, cancelled=None) -> dict:
        """``lsgis optimize``: the navigation globally aligned from registered frame pairs.

        ``fixes`` and ``fiducials`` are the optional constraint files, ``report``
        the optional report GeoPackage; ``heading_sigma`` None trusts the
        compass not at all (``--no-heading-prior``); ``motion_sigma`` None: no
        relative-motion constraints (``--no-motion``); ``workers`` None: all cores.
        Returns ``{"navigation": output, "report": path or None, "report_layers":
        [names], "tried", "accepted", "rms_before", "rms_after", "median_before",
        "median_after" (pair residuals, m), "cost_before", "cost_after",
        "shift_median", "shift_max" (m), "nav_only" (frames no registration
        reaches), "fix_ratio_max" (the worst fix's distance after, in sigmas),
        "warnings" (the consistency check's lines), "summary": [lines lsgis prints]}``
        (numbers the executable did not print are None).
        """
        outputs = [Path(output)] + ([Path(report)] if report else [])
        if self.mode == "library":
            def call(report_progress):
                from lsgis.optimize import optimize_from_files

                r = optimize_from_files(navigation, output, crs, camera_path=camera, fov=fov, degrees=degrees,
                                        fixes_path=fixes, fiducials_path=fiducials, report_path=report,
                                        skip_bad_frames=skip_bad_frames, progress=report_progress,
                                        nav_sigma=float(nav_sigma),
                                        heading_sigma=None if heading_sigma is None else float(heading_sigma),
                                        attitude_sigma=float(attitude_sigma), altitude_sigma=float(altitude_sigma),
                                        motion_sigma=None if motion_sigma is None else float(motion_sigma),
                                        detector=detector, max_rounds=int(rounds),
                                        workers=int(workers) if workers else None, force=force)

                return {**r.numbers(), "report_layers": r.report_layers if report else [],
                        "summary": list(r.summary())}
            found = self._library(call, outputs, progress, cancelled)
        else:
            args = ["optimize", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "-o", str(output), "--nav-sigma", repr(float(nav_sigma)),
                    "--attitude-sigma", repr(float(attitude_sigma)), "--altitude-sigma", repr(float(altitude_sigma)),
                    "--detector", detector, "--rounds", str(int(rounds))]
            args += ["--no-heading-prior"] if heading_sigma is None else ["--heading-sigma", repr(float(heading_sigma))]
            # only when not the default: an older lsgis executable knows neither option
            if motion_sigma is None:
                args.append("--no-motion")
            elif float(motion_sigma) != 0.1:
                args += ["--motion-sigma", repr(float(motion_sigma))]
            for flag, path in (("--fixes", fixes), ("--fiducials", fiducials), ("--report", report)):
                if path:
                    args += [flag, str(path)]
            if workers:
                args += ["--workers", str(int(workers))]
            if force:
                args.append("--force")
            args.append("--json")
            found = json.loads(self._process(args, outputs, progress, cancelled))
        return {"navigation": str(output), "report": str(report) if report else None, **found}

    def heading(self, navigation, output, camera=None, fov=None, crs=None, degrees=False, skip_bad_frames=False,
                window=None, step=1, fit="track", detector="sift", max_gap=5, keep_unrecovered=False, workers=None,
                progress=None, cancelled=None) -> dict:
        """``lsgis heading``: the navigation with each frame's heading rebuilt from the images and the track.

        ``window`` None: lsgis's default set size; ``workers`` None: lsgis's
        default (one thread). Returns ``{"navigation": output, "frames": n
        usable, "recovered", "interpolated", "unrecovered" (frames kept as
        recorded), "registered", "pairs" (consecutive pairs registered, tried),
        "residual_median", "residual_max" (sets against the track, m)}``
        (numbers the executable did not print are None).
        """
        outputs = [Path(output)]
        if self.mode == "library":
            def call(report):
                import numpy as np

                from lsgis.heading import HeadingOptions, heading_from_files
                from lsgis.registration import RegistrationOptions

                options = HeadingOptions(step=int(step), fit=fit, max_gap=int(max_gap),
                                         keep_unrecovered=bool(keep_unrecovered),
                                         registration=RegistrationOptions(detector=detector))
                extra = {"window": int(window)} if window else {}
                if workers:
                    extra["workers"] = int(workers)
                r, rows = heading_from_files(navigation, output, camera_path=camera, fov=fov, degrees=degrees,
                                             skip_bad_frames=skip_bad_frames, crs=crs, options=options,
                                             progress=report, **extra)
                counts = r.counts()
                residual = r.set_residual_m[r.set_used]
                return {"frames": int(len(rows)), **{s: int(counts.get(s, 0)) for s in _HEADING_STATUS},
                        "registered": int(r.registration.accepted.sum()), "pairs": int(len(r.registration)),
                        "residual_median": float(np.median(residual)) if residual.size else None,
                        "residual_max": float(residual.max()) if residual.size else None}
            found = self._library(call, outputs, progress, cancelled)
        else:
            args = ["heading", str(navigation), *_survey_args(camera, fov, crs, degrees, skip_bad_frames),
                    "-o", str(output), "--step", str(int(step)), "--fit", fit, "--detector", detector,
                    "--max-gap", str(int(max_gap))]
            if window:
                args += ["--window", str(int(window))]
            if workers:
                args += ["--workers", str(int(workers))]
            if keep_unrecovered:
                args.append("--keep-unrecovered")
            found = _heading_from_output(self._process(args, outputs, progress, cancelled))
        return {"navigation": str(output), **found}

    # -- the two ways of running ---------------------------------------------

    def _library(self, call, outputs, progress, cancelled):
        import warnings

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
                raise LsgisRunError(str(exc)) from None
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

    def _process(self, args, outputs, progress, cancelled, progress_flag=True) -> str:
        """Run the executable; returns its stdout. Raises LsgisRunError / RunCancelled."""
        exe = self.executable
        if not exe:
            raise LsgisRunError("no lsgis executable is set (Settings > Options > Processing > Providers > lsgis)")
        if not (os.path.isfile(exe) and os.access(exe, os.X_OK)):
            raise LsgisRunError(f"the lsgis executable {exe} does not exist or cannot be run "
                                "(Settings > Options > Processing > Providers > lsgis)")
        argv = [exe, *args] + (["--progress", "json"] if progress_flag else [])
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
        if proc.returncode != 0:
            message = errors[-1] if errors else f"{Path(exe).name} exited with status {proc.returncode}"
            raise LsgisRunError(message)
        return "".join(stdout_chunks)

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
    """The work folder ``lsgis.engine.work_folder`` names (spelled out: executable mode cannot import lsgis)."""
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

    As :func:`lsgis.export.export_area` names them; an unknown extension (which
    lsgis refuses) gives the image alone.
    """
    output = Path(output)
    if output.suffix.lower() not in _EXPORT_SIDECARS:
        return [output]
    world, prj = _EXPORT_SIDECARS[output.suffix.lower()]
    base = output.with_suffix("")
    meta = base.with_name(base.name + prj) if prj else output.with_name(output.name + ".aux.xml")
    return [output, base.with_name(base.name + world), meta]


#: A number as lsgis prints it (summary lines).
_NUMBER = r"([-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?|nan|inf)"


def _compare_from_output(stdout) -> dict:
    """The numbers ``lsgis compare`` prints (shift in metres and pixels, sigma, threshold, changed area)."""
    number = _NUMBER
    found = dict.fromkeys(("shift", "shift_px", "sigma", "threshold", "changed_fraction", "changed_area",
                           "common_area"))
    m = re.search(rf"dx {number} m, dy {number} m \({number}, {number} px", stdout)
    if m:
        found["shift"] = (float(m.group(1)), float(m.group(2)))
        found["shift_px"] = (float(m.group(3)), float(m.group(4)))
    m = re.search(rf"robust sigma {number}, threshold {number}\)", stdout)
    if m:
        found["sigma"], found["threshold"] = float(m.group(1)), float(m.group(2))
    m = re.search(rf"\({number} m2 changed, {number}% of {number} m2 in common\)", stdout)
    if m:
        found["changed_area"], found["common_area"] = float(m.group(1)), float(m.group(3))
        found["changed_fraction"] = float(m.group(2)) / 100.0
    return found


#: ``lsgis heading``'s frame states, as :meth:`Backend.heading` counts them.
_HEADING_STATUS = ("recovered", "interpolated", "unrecovered")


def _heading_from_output(stdout) -> dict:
    """The numbers ``lsgis heading`` prints: pairs registered, set residuals, frames by state."""
    found = dict.fromkeys(("frames", *_HEADING_STATUS, "registered", "pairs", "residual_median", "residual_max"))
    m = re.search(r"^registered (\d+) of (\d+) consecutive pairs", stdout, re.M)
    if m:
        found["registered"], found["pairs"] = int(m.group(1)), int(m.group(2))
    m = re.search(rf"fitted to the track: residual median {_NUMBER} m, max {_NUMBER} m$", stdout, re.M)
    if m:
        found["residual_median"], found["residual_max"] = float(m.group(1)), float(m.group(2))
    m = re.search(r"^heading recovered for (\d+) of (\d+) frames -> ", stdout, re.M)
    if m:
        found["recovered"], found["frames"] = int(m.group(1)), int(m.group(2))
        # The other states are printed only when some frames are in them.
        for status, words in (("interpolated", "interpolated from neighbours"),
                              ("unrecovered", "kept as recorded")):
            n = re.search(rf"^(\d+) frame\(s\) {words}", stdout, re.M)
            found[status] = int(n.group(1)) if n else 0
    return found


def _pixel_size_from_output(stdout, given):
    """The pixel size ``lsgis cog`` reports ("mosaic: ... (W x H px, S m, N frames)")."""
    for line in stdout.splitlines():
        if line.startswith("mosaic:") and " px, " in line:
            try:
                return float(line.split(" px, ", 1)[1].split(" m", 1)[0])
            except ValueError:
                break
    return given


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
