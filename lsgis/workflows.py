"""Workflows: each command's work from file names and parameter values.

Every ``*_from_files`` function lives here and does the same four things:
read the inputs once (checking every output can be written before any frame
is decoded), prepare the survey (:func:`lsgis.core.survey.prepare_survey`,
where every input check is), call the domain (:mod:`lsgis.mosaic`,
:mod:`lsgis.align`, :mod:`lsgis.products`), and commit the outputs together
(:class:`lsgis.io.output.OutputSet`). The CLI and the QGIS plugin call these;
the domain modules below never read a navigation file themselves.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
import rasterio.crs

from lsgis._env import blas_threads, gdal_threads, opencv_threads
from lsgis._env import gdal_options as use_gdal_options
from lsgis.align.heading import DEFAULT_WINDOW, HeadingOptions, recover_heading
from lsgis.align.optimize import OptimizeResult, optimize_navigation
from lsgis.core.coverage import check_coverage_cell, footprint_attributes, survey_grid, tile_frames
from lsgis.core.grid import MosaicGrid
from lsgis.core.select import check_fraction, select_frames, subset_survey
from lsgis.core.survey import Survey, prepare_survey
from lsgis.errors import BadFrameWarning, FrameError, ImageError, LsgisError, OptionError, OutputError
from lsgis.io.camera import read_camera, survey_camera
from lsgis.io.crs import resolve_crs
from lsgis.io.dem import dem_source, load_relief
from lsgis.io.fixes import read_fiducials, read_fixes
from lsgis.io.gmml import GmmlWarning, survey_from_gmml, write_gmml
from lsgis.io.navigation import read_navigation, write_navigation
from lsgis.io.output import OutputSet, check_writable, refuse_existing, refuse_inputs, write_error
from lsgis.mosaic import engine
from lsgis.mosaic.cog import write_cog
from lsgis.mosaic.compositor import write_frame_geotiffs
from lsgis.mosaic.framestore import FrameStore
from lsgis.mosaic.illumination import plan_correction
from lsgis.mosaic.options import MosaicOptions, mosaic_options
from lsgis.mosaic.parts import part_stem
from lsgis.mosaic.pyramid import PyramidWriter, assemble_pyramid
from lsgis.mosaic.seamlines import mosaic_seamlines
from lsgis.products.bathymetry import (
    DEFAULT_CELL,
    BathymetrySummary,
    check_bathymetry_options,
    soundings_from_navigation,
    write_bathymetry,
)
from lsgis.products.export import read_polygons
from lsgis.products.gpkg import coverage_tif_path, write_coverage_tif, write_gpkg
from lsgis.products.query import find_frames, footprints_crs, frames_by_index
from lsgis.products.report import write_report
from lsgis.products.stac import stac_path, write_survey_item
from lsgis.progress import Stages
from lsgis.results import grid_dict, plain, skipped_dicts

#: What a run does, for ``-v`` (the CLI shows this logger's records on stderr; a script configures logging).
log = logging.getLogger(__name__)


def read_survey_inputs(navigation, outputs, camera_path=None, fov=None, resolution_at_1m=None, degrees=False,
                       crs=None, inputs=(), overwrite=True, depth_column=None):
    """What a command reads before any work: ``(crs, nav, camera)``.

    Checks every output can be written (and, with ``overwrite`` False, that
    none exists) and is none of the inputs (the
    navigation, the camera, ``inputs``, any frame), resolves ``crs`` when given
    (None when not), reads the navigation (``degrees``, ``depth_column`` as
    :func:`lsgis.io.navigation.read_navigation` takes them) and the camera.
    Decodes no frame (except the first, for a ``fov``/``resolution_at_1m`` camera).

    Raises
    ------
    OutputError, OptionError, NavigationError, CameraError, ImageError
    """
    outputs = [o for o in outputs if o is not None]
    given = [navigation, camera_path, *inputs]
    for k, path in enumerate(outputs):
        check_writable(path, inputs=given + outputs[:k])
    crs = resolve_crs(crs) if crs is not None else None
    nav = read_navigation(navigation, degrees=degrees, depth_column=depth_column)
    frames = [str(p) for p in nav.paths]
    for path in outputs:
        refuse_inputs(path, frames, "frame")
        refuse_existing(path, overwrite)
    return crs, nav, survey_camera(nav, camera_path, fov, resolution_at_1m)


@dataclass
class MosaicResult:
    """What :func:`build_mosaic` made."""

    mosaic: Path
    gpkg: Path | None
    grid: MosaicGrid
    frames_used: int
    skipped: list = field(default_factory=list)
    frames_dir: Path | None = None
    pixel_size_default: bool = False
    coverage_tif: Path | None = None
    stac: Path | None = None
    mask: str = "internal"
    relief: dict | None = None

    def to_dict(self) -> dict:
        """``lsgis cog --json``: the outputs, the grid (px, m, map units) and the frames (docs/json.md)."""
        return plain({"mosaic": self.mosaic, "gpkg": self.gpkg, "coverage_tif": self.coverage_tif,
                      "stac": self.stac, "mask": self.mask, "frames_dir": self.frames_dir,
                      **grid_dict(self.grid), "pixel_size_default": self.pixel_size_default,
                      "frames_used": self.frames_used, "skipped": skipped_dicts(self.skipped),
                      "relief": self.relief})


def relief_dict(survey: Survey) -> dict | None:
    """How a survey's frames met the seafloor, for ``--json``: None on a flat seafloor."""
    relief = survey.relief
    if relief is None:
        return None
    t = relief.terrain
    return {"dem": t.source, "cell": t.cell, "elevation_range": [t.h_min, t.h_max],
            "camera_height": "depth" if survey.nav.depth is not None else f"altitude ({relief.altimeter})"}


@dataclass
class FootprintsResult:
    """What :func:`footprints_from_files` wrote: the GeoPackage of ``survey``."""

    gpkg: Path
    survey: Survey
    layers: tuple = ("footprints", "track", "coverage")
    coverage_tif: Path | None = None

    def to_dict(self) -> dict:
        """``lsgis footprints --json`` (docs/json.md)."""
        return plain({"gpkg": self.gpkg, "coverage_tif": self.coverage_tif, "layers": self.layers,
                      "frames": len(self.survey),
                      "skipped": skipped_dicts(self.survey.skipped), "relief": relief_dict(self.survey)})


@blas_threads()  # lsgis's own threads do the parallel work (lsgis._env.BLAS_THREADS, OPENCV_THREADS)
@opencv_threads()
def build_mosaic(survey: Survey, crs, mosaic_path, gpkg_path=None, frames_dir=None,
                 options: MosaicOptions | None = None, progress=None, **fields) -> MosaicResult:
    """Build the navigation-based mosaic COG and the survey GeoPackage.

    Parameters
    ----------
    survey : Survey
        From :func:`lsgis.core.survey.prepare_survey`.
    crs : pyproj.CRS
        The projected CRS of the navigation's x, y.
    mosaic_path : path-like
        The COG to write.
    gpkg_path : path-like, optional
        Default: beside the mosaic, same stem, ``.gpkg``.
    frames_dir : path-like, optional
        Also write each frame as its own GeoTIFF on the mosaic grid.
    options : MosaicOptions, optional
        How (:class:`lsgis.mosaic.options.MosaicOptions`: blend, correction,
        compression, workers, ...); default its defaults.
    progress : callable, optional
        ``progress(fraction, message)``.
    **fields
        Options by name over ``options`` (``blend="nadir"``, ``workers=2``).

    Returns
    -------
    MosaicResult

    Raises
    ------
    LsgisError
        Subclasses naming the file, line and field of bad input. Nothing is
        left at ``mosaic_path`` or ``gpkg_path`` unless the whole run succeeded.
    TypeError
        A keyword that is no option.
    """
    # Long: the run's stages share one output set, work folder and frame store, whose
    # cleanup must hold across all of them (the checks are _check_mosaic_outputs).
    o = mosaic_options(options, **fields)
    mosaic_path = Path(mosaic_path)
    gpkg_path = Path(gpkg_path) if gpkg_path is not None else mosaic_path.with_suffix(".gpkg")
    coverage_path, item_path = _check_mosaic_outputs(survey, mosaic_path, gpkg_path, frames_dir, o.coverage_tif, o.stac,
                                                     o.overwrite)
    nav_source = survey.nav.source
    profile = o.profile()
    grid = survey_grid(survey, o.pixel_size)
    check_coverage_cell(survey, o.coverage_cell)
    corrections = o.earlier_corrections or o.correction != "none"
    stages = Stages(progress, {"illumination": 10 if corrections else 0, "composite": 70, "cog": 20, "gpkg": 8,
                               "frames": 2 if frames_dir else 0})
    with contextlib.ExitStack() as cleanup:
        cleanup.enter_context(use_gdal_options(o.gdal_options))
        store = None
        # The lamp correction decodes every frame: kept, the compositor need not decode them again.
        if o.keep_frames and o.lamp:
            try:
                store = FrameStore.beside(mosaic_path)
            except OSError:
                pass  # the store only saves time: without it, the compositor decodes the frames again
            else:
                cleanup.callback(store.remove)
        illumination = plan_correction(survey, o.correction, clahe=o.clahe, normalise_gain=o.normalise_gain,
                                       vignetting=o.vignetting, workers=o.workers, skip_bad_frames=o.skip_bad_frames,
                                       progress=stages.stage("illumination"), store=store)
        index = tile_frames(survey, grid)
        parts = engine.plan_parts(index, grid)
        log.info("%d frames onto a %d x %d px grid (%.4g m pixels, origin %.3f %.3f), %d tiles in %d parts; "
                 "blend %s, correction %s", len(survey), grid.width, grid.height, grid.pixel_size, grid.x0,
                 grid.y0, len(index), len(parts), o.blend, "earlier ones" if o.earlier_corrections else o.correction)
        folder = engine.work_folder(mosaic_path)
        job = engine.Job(survey, grid, crs, o.blend, o.skip_bad_frames, str(folder), index=index,
                         illumination=illumination, seamlines=o.seamlines, statistics=o.statistics, store=store,
                         gdal_options=o.gdal_options)
        nav_bytes = Path(nav_source).read_bytes() if nav_source and Path(nav_source).is_file() else b""
        try:
            done = engine.prepare_folder(folder, engine.job_fingerprint(job, nav_bytes), o.resume)
            if done:
                log.info("resuming: %d of %d parts reused from %s", len(done), len(parts), folder)
        except OSError as exc:
            engine.remove_folder(folder)
            raise write_error(folder, exc) from None

        keep_folder = False
        try:
            with OutputSet() as out:
                tmp_mosaic = out.add(mosaic_path)
                tmp_gpkg = out.add(gpkg_path)
                # An earlier run's coverage COG beside this GeoPackage would describe another survey.
                tmp_coverage = out.add(coverage_path) if o.coverage_tif else out.obsolete(coverage_path)
                tmp_item = out.add(item_path) if o.stac else None
                try:
                    summaries = engine.run_parts(job, parts, done, o.workers, o.scheduler, stages.stage("composite"),
                                                 o.scheduler_timeout)
                except KeyboardInterrupt:
                    keep_folder = True  # finished parts stay for --resume
                    raise
                except LsgisError:
                    raise
                except (OSError, rasterio.errors.RasterioError) as exc:  # the parts' files (frames raise ImageError)
                    raise write_error(folder, exc) from None
                if store is not None:
                    store.remove()  # its disk back as soon as the frames are composited
                bad = {int(k): v for s in summaries for k, v in s["bad"].items()}
                for k in sorted(bad):
                    warnings.warn(bad[k], BadFrameWarning, stacklevel=2)
                kind = engine.check_kinds(summaries, survey)
                if kind is None:
                    raise ImageError(survey.nav.source, "no frame could be read: nothing to mosaic" if bad else
                                     "no frame left a pixel on the mosaic: is the camera's distortion right?")
                bands, dtype = kind
                writers = [PyramidWriter(part_stem(folder, s["rows"]), grid, bands, dtype, crs, s["rows"])
                           for s in summaries if s["written"]]
                stages.report("cog", 0.0, "writing COG")
                try:
                    pyramid = assemble_pyramid(writers, grid, bands, dtype, crs, folder, o.mask, o.statistics)
                except (OSError, rasterio.errors.RasterioError) as exc:
                    raise write_error(folder, exc) from None
                log.debug("COG creation options: %s", profile)
                write_cog(pyramid, tmp_mosaic, profile, threads=gdal_threads(o.workers))
                log.info("COG written: %d bands %s, %s", bands, dtype, profile.get("compress"))
                stages.report("cog", 1.0, "COG written")
                used = survey if not bad else survey.drop(sorted(bad), [bad[k] for k in sorted(bad)])
                seams = mosaic_seamlines(survey, grid, o.blend, folder, summaries) if o.seamlines else None
                try:
                    histogram = write_gpkg(tmp_gpkg, crs, used.footprints, footprint_attributes(used),
                                           used.centres[:, :2], coverage_cell=o.coverage_cell,
                                           progress=stages.stage("gpkg"), seamlines=seams)
                    if o.coverage_tif:
                        write_coverage_tif(tmp_gpkg, tmp_coverage, histogram, threads=gdal_threads(o.workers))
                except OutputError as exc:
                    raise write_error(gpkg_path, exc) from None  # says when the disk is full
                if o.stac:
                    write_survey_item(tmp_item, item_path, used, crs, grid, mosaic_path, gpkg_path,
                                      coverage_path if o.coverage_tif else None)
        finally:
            if not keep_folder:
                engine.remove_folder(folder)
        if frames_dir is not None:
            write_frame_geotiffs(used, grid, frames_dir, crs, progress=stages.stage("frames"))
        if progress is not None:
            progress(1.0, "done")
        return MosaicResult(mosaic_path, gpkg_path, grid, len(used), used.skipped,
                            Path(frames_dir) if frames_dir else None, o.pixel_size is None,
                            coverage_path if o.coverage_tif else None, item_path if o.stac else None, o.mask,
                            relief_dict(used))


def _check_mosaic_outputs(survey, mosaic_path, gpkg_path, frames_dir, coverage_tif, stac, overwrite):
    """Every output of :func:`build_mosaic` can be written and is no input: ``(coverage_path, item_path)``."""
    nav_source = survey.nav.source
    check_writable(mosaic_path, inputs=[nav_source])
    check_writable(gpkg_path, inputs=[nav_source, mosaic_path])
    if gpkg_path.resolve() == mosaic_path.resolve():
        raise OptionError("gpkg_path", f"{gpkg_path} is the mosaic's own path")
    frames = [str(p) for p in survey.nav.paths]
    coverage_path, item_path = coverage_tif_path(gpkg_path), stac_path(mosaic_path)
    extras = [p for p, wanted in ((coverage_path, coverage_tif), (item_path, stac)) if wanted]
    for path in [mosaic_path, gpkg_path, *extras]:
        refuse_inputs(path, frames, "frame")
    for path in extras:
        check_writable(path, inputs=[nav_source, mosaic_path, gpkg_path])
    for path in [mosaic_path, gpkg_path, *extras]:
        refuse_existing(path, overwrite)
    if frames_dir is not None:
        check_writable(Path(frames_dir) / "frame.tif")
        if not overwrite:  # one listing of the folder, not a check per frame
            there = {p.name for p in Path(frames_dir).iterdir()}
            for name in survey.nav.images:
                if Path(name).stem + ".tif" in there:
                    refuse_existing(Path(frames_dir) / (Path(name).stem + ".tif"), overwrite)
    return coverage_path, item_path


def mosaic_from_files(navigation, mosaic_path, crs, camera_path=None, fov=None, resolution_at_1m=None,
                      degrees=False, max_overlap=None, options: MosaicOptions | None = None, dem=None,
                      depth_column=None, **kwargs) -> MosaicResult:
    """:func:`build_mosaic` from file names and option values, as the CLI gives them.

    Reads the navigation, resolves the camera (file or shortcut) and the CRS,
    and checks the outputs can be written, all before any frame is decoded.
    ``max_overlap`` keeps only the frames :func:`lsgis.core.select.select_frames` keeps;
    ``dem`` projects the frames onto a terrain model (:func:`survey_from_files`).
    ``options`` and ``**kwargs`` as for :func:`build_mosaic` (options by name,
    ``gpkg_path``, ``frames_dir``, ``progress``).
    """
    options, kwargs = _split_options(options, kwargs)
    check_writable(mosaic_path, inputs=[navigation, camera_path, _dem_path(dem)])  # existing: build_mosaic
    crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                    options.skip_bad_frames, dem=dem, depth_column=depth_column)
    survey = subset_survey(survey, max_overlap)
    return build_mosaic(survey, crs, mosaic_path, options=options, **kwargs)


def _dem_path(dem):
    return getattr(dem, "path", dem)


def _split_options(options, kwargs):
    """``(options with the keywords that name options over it, the other keywords)``."""
    rest = {k: v for k, v in kwargs.items() if k in ("gpkg_path", "frames_dir", "progress")}
    # Anything else is an option (a misspelt one a TypeError), before any file is touched.
    return mosaic_options(options, **{k: v for k, v in kwargs.items() if k not in rest}), rest


def survey_from_files(navigation, crs, camera_path=None, fov=None, resolution_at_1m=None, degrees=False,
                      skip_bad_frames=False, dem=None, depth_column=None):
    """``(crs, survey)`` from a navigation file, a camera (file or shortcut) and a CRS string.

    ``degrees``, ``depth_column``: as :func:`lsgis.io.navigation.read_navigation` takes them.

    ``dem`` (a path or a :class:`lsgis.io.dem.DemSource`): frames are projected onto
    that terrain model (:mod:`lsgis.core.relief`) instead of a flat seafloor.
    """
    source = dem_source(dem)  # its options checked before any file is read
    crs = resolve_crs(crs)
    nav = read_navigation(navigation, degrees=degrees, depth_column=depth_column)
    camera = survey_camera(nav, camera_path, fov, resolution_at_1m)
    relief = None if source is None else load_relief(source, crs, nav, camera)
    survey = prepare_survey(nav, camera, skip_bad_frames=skip_bad_frames, relief=relief)
    log.info("%s: %d frames, %d usable; camera %d x %d px, fx %.6g", navigation, len(nav), len(survey),
             camera.width, camera.height, camera.fx)
    return crs, survey


def footprints_from_files(navigation, gpkg_path, crs, camera_path=None, fov=None, resolution_at_1m=None,
                          degrees=False, skip_bad_frames=False, coverage_cell=0.1,
                          progress=None, coverage_tif=True, overwrite=True, dem=None,
                          depth_column=None) -> FootprintsResult:
    """The survey GeoPackage (footprints, track, coverage) without a mosaic.

    Decodes no frame (except the first, for a ``fov``/``resolution_at_1m`` camera), so
    it previews a 20k-frame survey in seconds. Returns the GeoPackage's path
    and the survey it holds. ``coverage_tif``: also the coverage counts as a
    COG beside it (:func:`lsgis.products.gpkg.write_coverage_tif`). ``dem``: the
    footprints are where the frames' border rays meet that terrain model.
    """
    gpkg_path = check_writable(gpkg_path, inputs=[navigation, camera_path, _dem_path(dem)])
    crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                    skip_bad_frames, dem=dem, depth_column=depth_column)
    coverage_path = coverage_tif_path(gpkg_path)
    refuse_inputs(gpkg_path, [str(p) for p in survey.nav.paths], "frame")
    if coverage_tif:
        refuse_inputs(coverage_path, [str(p) for p in survey.nav.paths], "frame")
        check_writable(coverage_path, inputs=[navigation, camera_path])
    for path in [gpkg_path] + ([coverage_path] if coverage_tif else []):
        refuse_existing(path, overwrite)
    check_coverage_cell(survey, coverage_cell)
    with OutputSet() as out:
        tmp_gpkg = out.add(gpkg_path)
        tmp_coverage = out.add(coverage_path) if coverage_tif else out.obsolete(coverage_path)
        try:
            histogram = write_gpkg(tmp_gpkg, crs, survey.footprints, footprint_attributes(survey),
                                   survey.centres[:, :2], coverage_cell=coverage_cell, progress=progress)
            if coverage_tif:
                write_coverage_tif(tmp_gpkg, tmp_coverage, histogram)
        except OutputError as exc:
            raise write_error(gpkg_path, exc) from None  # says when the disk is full
    log.info("%d footprints, track and coverage (%.3g m cells) written", len(survey), coverage_cell)
    return FootprintsResult(Path(gpkg_path), survey, coverage_tif=coverage_path if coverage_tif else None)


@dataclass
class SelectResult:
    """What :func:`select_from_files` wrote: the rows of ``survey`` at positions ``kept``."""

    navigation: Path
    survey: Survey
    kept: np.ndarray
    max_overlap: float

    def to_dict(self) -> dict:
        """``lsgis select --json`` (docs/json.md)."""
        return plain({"navigation": self.navigation, "frames": len(self.survey), "selected": len(self.kept),
                      "max_overlap": self.max_overlap, "kept": self.survey.index[self.kept],
                      "skipped": skipped_dicts(self.survey.skipped)})


def select_from_files(navigation, output, max_overlap, camera_path=None, fov=None, resolution_at_1m=None,
                      degrees=False, skip_bad_frames=False, crs=None, overwrite=True,
                      depth_column=None) -> SelectResult:
    """Write the navigation rows kept by :func:`select_frames` (``lsgis select``).

    The output has the seed's Table A1 layout, in the input's angle unit. Its
    image paths are rewritten relative to the output's folder when that is
    not the input's, so the subset file finds the same images.

    Parameters
    ----------
    crs : str, optional
        Checked when given; the selection itself needs no CRS.

    Returns
    -------
    SelectResult
        The output, the whole (checked) survey and the kept positions into it.
    """
    check_fraction(max_overlap)
    output = Path(output)
    _, nav, camera = read_survey_inputs(navigation, [output], camera_path, fov, resolution_at_1m, degrees, crs,
                                        overwrite=overwrite, depth_column=depth_column)
    survey = prepare_survey(nav, camera, skip_bad_frames=skip_bad_frames)
    kept = select_frames(survey, max_overlap)
    write_navigation(output, survey.nav.subset(kept).relocated(output.resolve().parent))
    return SelectResult(output, survey, kept, float(max_overlap))


@dataclass
class GmmlResult:
    """What :func:`gmml_from_files` wrote: the GMML file of ``survey`` on ``grid``."""

    gmml: Path
    survey: Survey
    grid: MosaicGrid

    def to_dict(self) -> dict:
        """``lsgis gmml --json`` (docs/json.md)."""
        return plain({"gmml": self.gmml, "frames": len(self.survey), **grid_dict(self.grid),
                      "skipped": skipped_dicts(self.survey.skipped)})


def gmml_from_files(navigation, gmml_path, crs, camera_path=None, fov=None, resolution_at_1m=None,
                    degrees=False, skip_bad_frames=False, pixel_size=None, overwrite=True,
                    depth_column=None) -> GmmlResult:
    """Write the GMML file of a navigation file, as ``lsgis gmml`` does.

    Returns
    -------
    GmmlResult
        The file, the survey (its nodes) and the mosaic grid.
    """
    check_writable(gmml_path, inputs=[navigation, camera_path])
    crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                    skip_bad_frames, depth_column=depth_column)
    refuse_inputs(gmml_path, [str(p) for p in survey.nav.paths], "frame")
    refuse_existing(gmml_path, overwrite)
    return GmmlResult(Path(gmml_path), survey, write_gmml(gmml_path, survey, crs, pixel_size))


def mosaic_from_gmml(gmml_path, mosaic_path, max_overlap=None, crs=None, options: MosaicOptions | None = None,
                     **kwargs):
    """:func:`lsgis.workflows.build_mosaic` from a GMML file (``lsgis cog --gmml``).

    Parameters
    ----------
    gmml_path, mosaic_path : path-like
    max_overlap : float, optional
        Keep only the frames :func:`lsgis.core.select.select_frames` keeps (``--max-overlap``).
    crs : optional
        The CRS the caller expects (anything :func:`lsgis.io.crs.resolve_crs` reads): the GMML
        file's own is used, and a different one is an :class:`~lsgis.errors.OptionError`.
    options : MosaicOptions, optional
        As for :func:`build_mosaic`; its ``pixel_size`` None means the GMML's
        ``INIT/RESOLUTION``.
    **kwargs
        Options by name, and :func:`build_mosaic`'s ``gpkg_path``,
        ``frames_dir``, ``progress``.

    Returns
    -------
    MosaicResult

    Warns
    -----
    GmmlWarning
        Edited homographies (see :func:`read_gmml`), or an ``INIT`` grid other
        than the one the footprints give: the mosaic grid is always derived
        from the footprints and the resolution, so that it covers every frame.
    """
    options, kwargs = _split_options(options, kwargs)
    check_writable(mosaic_path, inputs=[gmml_path])  # existing outputs: build_mosaic, after frames
    expected = None if crs is None else resolve_crs(crs)
    crs, survey, doc = survey_from_gmml(gmml_path, options.skip_bad_frames)
    if expected is not None and expected != crs:
        raise OptionError("crs", f"{expected.to_string()} is not the CRS of {gmml_path} ({crs.to_string()}); "
                          "the GMML file's own is used: leave it out or give that one")
    own = options.pixel_size is None
    pixel_size = doc.pixel_size if own else options.pixel_size
    # INIT describes the whole survey: a subset or a different pixel size has another grid.
    if own and not survey.skipped and max_overlap is None:
        grid = survey_grid(survey, pixel_size)
        if (not math.isclose(grid.x0, doc.grid.x0, abs_tol=1e-9 * max(1.0, abs(grid.x0)))
                or not math.isclose(grid.y0, doc.grid.y0, abs_tol=1e-9 * max(1.0, abs(grid.y0)))
                or (grid.width, grid.height) != (doc.grid.width, doc.grid.height)):
            warnings.warn(f"{gmml_path}: INIT says origin ({doc.grid.x0:.4f}, {doc.grid.y0:.4f}), "
                          f"{doc.grid.width} x {doc.grid.height} px; the footprints give ({grid.x0:.4f}, "
                          f"{grid.y0:.4f}), {grid.width} x {grid.height} px, which is used", GmmlWarning,
                          stacklevel=2)
    survey = subset_survey(survey, max_overlap)
    return build_mosaic(survey, crs, mosaic_path, options=dataclasses.replace(options, pixel_size=pixel_size),
                        **kwargs)


def optimize_from_files(navigation, output, crs, camera_path=None, fov=None, resolution_at_1m=None,
                        degrees=False, fixes_path=None, fiducials_path=None, report_path=None,
                        skip_bad_frames=False, progress=None, overwrite=True, depth_column=None, dem=None,
                        **options) -> OptimizeResult:
    """:func:`optimize_navigation` from file names, as the CLI gives them; writes the outputs.

    Checks every input and that the outputs can be written before any frame
    is decoded; the optimised navigation (and the report) appear at their
    final paths only when complete. ``dem`` (a path or a :class:`lsgis.io.dem.DemSource`):
    ground points on that terrain model (:func:`optimize_navigation`'s ``relief``).
    """
    source = dem_source(dem)  # its options checked before any file is read
    resolve_crs(crs)  # required here (the report's CRS), optional for read_survey_inputs
    crs, nav, camera = read_survey_inputs(navigation, [output, report_path], camera_path, fov, resolution_at_1m,
                                          degrees, crs, inputs=[fixes_path, fiducials_path, _dem_path(dem)],
                                          overwrite=overwrite, depth_column=depth_column)
    fixes = read_fixes(fixes_path, nav.images) if fixes_path else None
    fiducials = read_fiducials(fiducials_path, nav.images) if fiducials_path else None
    relief = None if source is None else load_relief(source, crs, nav, camera)
    result = optimize_navigation(nav, camera, fixes, fiducials, skip_bad_frames=skip_bad_frames,
                                 progress=progress, relief=relief, **options)
    with OutputSet() as out:
        write_navigation(out.add(output), result.nav.relocated(Path(output).resolve().parent))
        if report_path is not None:
            write_report(out.add(report_path), crs, result)
    result.output, result.report_path = output, report_path
    return result


def heading_from_files(navigation, output, camera_path=None, fov=None, resolution_at_1m=None, degrees=False,
                       skip_bad_frames=False, crs=None, window=DEFAULT_WINDOW, options: HeadingOptions | None = None,
                       threads=1, progress=None, overwrite=True, depth_column=None):
    """``lsgis heading``: read a navigation, recover its heading, write it in the same layout.

    The output keeps the input's rows, order, image column and angle unit;
    only the heading column changes. Frames skipped as bad (missing image,
    horizon) with ``skip_bad_frames`` keep their recorded heading and are
    listed by the usual warnings.

    Returns
    -------
    HeadingResult
        The result over the usable frames, with ``output``, ``rows`` (their
        rows in the input, 0-based) and ``window`` set.
    """
    output = Path(output)
    _, nav, camera = read_survey_inputs(navigation, [output], camera_path, fov, resolution_at_1m, degrees, crs,
                                        overwrite=overwrite, depth_column=depth_column)
    rows = prepare_survey(nav, camera, skip_bad_frames=skip_bad_frames).index
    result = recover_heading(nav.subset(rows), camera, window, options, threads, progress)
    heading = nav.heading.copy()
    heading[rows] = result.heading
    write_navigation(output, dataclasses.replace(nav, heading=heading).relocated(Path(output).resolve().parent))
    return dataclasses.replace(result, output=output, rows=rows, window=window)


@dataclass
class FramesResult:
    """What :func:`query_frames` found: footprint records (the dicts of :func:`find_frames`)."""

    gpkg: Path
    frames: list

    def to_dict(self) -> dict:
        """``lsgis frames --json`` (docs/json.md)."""
        return plain({"gpkg": self.gpkg, "count": len(self.frames), "frames": self.frames})


def query_frames(gpkg_path, geometry=None, indices=None, polygon=None, layer="footprints", base_dir=None,
                 limit=None, frames_dir=None, navigation=None, crs=None, camera_path=None, fov=None,
                 resolution_at_1m=None, degrees=False, pixel_size=None, progress=None,
                 overwrite=False, dem=None) -> FramesResult:
    """``lsgis frames``: the frames that see ``geometry``, a ``polygon`` file or have these ``indices``.

    Give exactly one of them. With ``frames_dir`` (and the survey's
    ``navigation`` and camera) the frames found are also written as GeoTIFFs
    (:func:`frame_geotiffs`; ``crs`` default: the GeoPackage's) and each
    record gains ``"geotiff"``; one already there is reused unless
    ``overwrite``. ``base_dir`` default: the navigation's folder when given,
    else the GeoPackage's.

    Raises
    ------
    OptionError
        Not exactly one place, a missing navigation, a limit below 1.
    """
    if (geometry is not None) + (polygon is not None) + bool(indices) != 1:
        raise OptionError("give one of a geometry, a polygon file or frame indices")
    if frames_dir and not navigation:
        raise OptionError("frames_dir", "needs `navigation` (and `camera_path`, `fov` or `resolution_at_1m`)")
    if limit is not None and limit < 1:
        raise OptionError("limit", f"at least 1 frame, got {limit}")
    base = base_dir or (Path(navigation).resolve().parent if navigation else None)
    if indices:
        found = frames_by_index(gpkg_path, indices, layer=layer, base_dir=base)
    else:
        if polygon:
            geometry = read_polygons(polygon, rasterio.crs.CRS.from_user_input(footprints_crs(gpkg_path, layer)))
        found = find_frames(gpkg_path, geometry, layer=layer, base_dir=base, limit=limit)
    if frames_dir and found:
        written = frame_geotiffs(navigation, [f["index"] for f in found], frames_dir,
                                 crs or footprints_crs(gpkg_path, layer), camera_path=camera_path, fov=fov,
                                 resolution_at_1m=resolution_at_1m, degrees=degrees, pixel_size=pixel_size,
                                 overwrite=overwrite, progress=progress, dem=dem)
        for f, path in zip(found, written):
            f["geotiff"] = str(path)
    return FramesResult(Path(gpkg_path), found)


def frame_geotiffs(navigation, indices, out_dir, crs, camera_path=None, fov=None, resolution_at_1m=None,
                   degrees=False, pixel_size=None, overwrite=False, progress=None, dem=None) -> list:
    """Frames (by navigation index) as georeferenced GeoTIFFs on the mosaic's grid.

    The grid is the one ``lsgis cog`` lays over the whole survey at the same
    ``pixel_size``, so a frame lines up pixel for pixel with the mosaic.
    Files are named after the images' stems; with ``overwrite=False`` one
    already there is reused (the plugin builds each frame once).

    Returns
    -------
    list of Path, one per index, in order.

    Raises
    ------
    LsgisError
        Bad navigation or camera; :class:`FrameError` when a requested frame
        cannot be used (its reason given).
    """
    # Other frames' problems (a missing image elsewhere) must not stop this one.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BadFrameWarning)
        crs, survey = survey_from_files(navigation, crs, camera_path, fov, resolution_at_1m, degrees,
                                        skip_bad_frames=True, dem=dem)
    skipped = dict(survey.skipped)
    positions = []
    for i in indices:
        found = np.flatnonzero(survey.index == int(i))
        if not found.size:
            reason = skipped.get(int(i), f"the navigation has {len(survey.index) + len(skipped)} frames")
            raise FrameError(navigation, f"frame index {i} cannot be exported: {reason}")
        positions.append(int(found[0]))
    out_dir = Path(out_dir)
    targets = [out_dir / (Path(survey.nav.images[p]).stem + ".tif") for p in positions]
    todo = [p for p, t in zip(positions, targets) if overwrite or not t.is_file()]
    if todo:
        grid = survey_grid(survey, pixel_size)
        write_frame_geotiffs(survey, grid, out_dir, crs, positions=todo, progress=progress)
    elif progress is not None:
        progress(1.0, "frame GeoTIFF already built")
    missing = [t for t in targets if not t.is_file()]
    if missing:
        raise FrameError(navigation, f"{missing[0].name}: the frame's footprint is empty on the grid")
    return targets


@dataclass
class BathymetryResult:
    """What :func:`bathymetry_from_files` wrote: the seafloor elevation COG of the navigation's soundings."""

    output: Path
    summary: BathymetrySummary

    def to_dict(self) -> dict:
        """``lsgis bathymetry --json`` (docs/json.md)."""
        s = self.summary
        return plain({"output": self.output, "soundings": s.soundings, "width": s.grid.width,
                      "height": s.grid.height, "cell": s.grid.pixel_size, "bounds": s.grid.bounds,
                      "method": s.method, "max_distance": s.max_distance, "smooth": s.smooth,
                      "elevation_min": s.minimum, "elevation_max": s.maximum, "elevation_mean": s.mean,
                      "nodata_fraction": s.nodata_fraction, "convention": "elevation"})


def bathymetry_from_files(navigation, output, crs, cell=DEFAULT_CELL, camera_path=None, degrees=False,
                          depth_column=None, max_distance=None, smooth=0.0, method="linear", progress=None,
                          overwrite=True) -> BathymetryResult:
    """``lsgis bathymetry``: the seafloor elevation COG from a navigation's depth and altitude.

    Parameters
    ----------
    navigation, output : path-like
    crs : str
        The projected CRS of the navigation's x, y.
    cell : float
        Grid cell, m.
    camera_path : path-like, optional
        Place each sounding where the camera's optical axis meets the
        seafloor (:func:`lsgis.products.bathymetry.soundings_from_navigation`).
    degrees, depth_column
        As :func:`lsgis.io.navigation.read_navigation` takes them.
    max_distance, smooth, method
        As :func:`lsgis.products.bathymetry.write_bathymetry` takes them.

    Returns
    -------
    BathymetryResult

    Raises
    ------
    LsgisError
        Bad options or input (a navigation without depth names the file and
        `depth_column`); nothing is left at ``output`` unless it is whole.
    """
    check_bathymetry_options(cell, max_distance, smooth, method)
    check_writable(output, inputs=[navigation, camera_path])
    crs = resolve_crs(crs)
    nav = read_navigation(navigation, degrees=degrees, depth_column=depth_column)
    refuse_inputs(output, [str(p) for p in nav.paths], "frame")
    refuse_existing(output, overwrite)
    camera = read_camera(camera_path) if camera_path is not None else None
    soundings = soundings_from_navigation(nav, camera)
    with OutputSet() as out:
        summary = write_bathymetry(out.add(output), crs, soundings, cell, max_distance, smooth, method,
                                   source=navigation, progress=progress)
    log.info("%d soundings onto a %d x %d grid of %.3g m cells (%s, max distance %.3g m); %.1f%% nodata",
             summary.soundings, summary.grid.width, summary.grid.height, cell, method, summary.max_distance,
             100 * summary.nodata_fraction)
    return BathymetryResult(Path(output), summary)
