"""lsgis: seafloor imaging surveys to GIS products.

A navigation file and frames in; a georeferenced Cloud-Optimized GeoTIFF and
a GeoPackage of footprints, track and coverage out.

The public API is :data:`__all__`: each name is loaded from its module the
first time it is used (``import lsgis`` alone loads no GDAL or OpenCV). The
modules are arranged in layers (docs/design.md): :mod:`lsgis.core` (geometry),
:mod:`lsgis.io` (files), :mod:`lsgis.mosaic`, :mod:`lsgis.products`,
:mod:`lsgis.align`, :mod:`lsgis.workflows` (each command from file names) and
:mod:`lsgis.testing` (synthetic surveys with ground truth).
"""

import importlib
from importlib.metadata import PackageNotFoundError, version

from lsgis import _compat

try:
    __version__ = version("lsgis")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

# The module paths lsgis 0.1's README documented (lsgis.navigation, ...) answer for one release.
_compat.install()

#: Public name -> the module that defines it.
_API = {
    **dict.fromkeys(["mosaic_from_files", "footprints_from_files", "build_mosaic", "survey_from_files",
                     "select_from_files", "gmml_from_files", "mosaic_from_gmml", "optimize_from_files",
                     "heading_from_files", "query_frames", "frame_geotiffs", "read_survey_inputs"], "lsgis.workflows"),
    **dict.fromkeys(["Survey", "prepare_survey"], "lsgis.core.survey"),
    **dict.fromkeys(["Camera", "camera_from_fov", "camera_from_resolution"], "lsgis.core.camera"),
    **dict.fromkeys(["Navigation"], "lsgis.core.navigation"),
    **dict.fromkeys(["frame_homography", "frame_footprints", "camera_centres", "rotation_body_to_ned"],
                    "lsgis.core.geometry"),
    **dict.fromkeys(["MosaicGrid", "plan_grid"], "lsgis.core.grid"),
    **dict.fromkeys(["select_frames"], "lsgis.core.select"),
    **dict.fromkeys(["read_navigation", "write_navigation"], "lsgis.io.navigation"),
    **dict.fromkeys(["read_camera"], "lsgis.io.camera"),
    **dict.fromkeys(["read_gmml", "write_gmml"], "lsgis.io.gmml"),
    **dict.fromkeys(["join_navigation"], "lsgis.io.navjoin"),
    **dict.fromkeys(["BLEND_METHODS"], "lsgis.mosaic.blend"),
    **dict.fromkeys(["MosaicOptions"], "lsgis.mosaic.options"),
    **dict.fromkeys(["COG_PROFILES", "write_cog"], "lsgis.mosaic.cog"),
    **dict.fromkeys(["write_gpkg"], "lsgis.products.gpkg"),
    **dict.fromkeys(["find_frames"], "lsgis.products.query"),
    **dict.fromkeys(["export_area"], "lsgis.products.export"),
    **dict.fromkeys(["compare_mosaics"], "lsgis.products.compare"),
    **dict.fromkeys(["write_site"], "lsgis.products.web"),
    **dict.fromkeys(["optimize_navigation"], "lsgis.align.optimize"),
    **dict.fromkeys(["recover_heading"], "lsgis.align.heading"),
    **dict.fromkeys(["make_survey"], "lsgis.testing.synth"),
    **dict.fromkeys(["LsgisError", "InputError", "NavigationError", "CameraError", "ImageError", "FrameError",
                     "OptionError", "OutputError", "CancelledError", "BadFrameWarning"], "lsgis.errors"),
}

__all__ = ["__version__", *_API]


def __getattr__(name):
    """Load a public name from its module on first use (PEP 562)."""
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'lsgis' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
