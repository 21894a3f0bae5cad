"""The module paths the README documented before the layers (lsgis 0.1), importable for one release.

``import lsgis.navigation`` or ``from lsgis.mosaic import mosaic_from_files``
still work, with a :class:`DeprecationWarning` naming the new place. The old
modules are not files (``ls lsgis/`` shows only the layers): a finder answers
for these names alone and hands out a module that forwards every attribute to
the new one, loaded when first used, so the static imports stay one-way.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: Old module -> where its names are now.
MOVED_MODULES = {
    "lsgis.navigation": "lsgis.io.navigation",
    "lsgis.camera": "lsgis.io.camera",
    "lsgis.geometry": "lsgis.core.geometry",
    "lsgis.survey": "lsgis.core.survey",
    "lsgis.gpkg": "lsgis.products.gpkg",
}

#: Names the old ``lsgis.mosaic`` module had that are not in the ``lsgis.mosaic`` package.
MOVED_FROM_MOSAIC = {
    **dict.fromkeys(("mosaic_from_files", "footprints_from_files", "build_mosaic", "survey_from_files",
                     "MosaicResult", "FootprintsResult"), "lsgis.workflows"),
    **dict.fromkeys(("Compositor", "write_frame_geotiffs"), "lsgis.mosaic.compositor"),
    **dict.fromkeys(("survey_grid", "default_pixel_size", "tile_frames", "reach_frames", "footprint_attributes",
                     "check_coverage_cell"), "lsgis.core.coverage"),
}


def moved(old: str, name: str, new: str):
    """``name`` from module ``new``, with the warning that ``old`` is deprecated."""
    warnings.warn(f"{old}.{name} moved to {new}.{name}; the old path goes in the next release",
                  DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module(new), name)


class _Forwarding(types.ModuleType):
    """An old module: each attribute is the new module's (a camera file still reads with ``read_camera``)."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return moved(self.__name__, name, MOVED_MODULES[self.__name__])


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        return importlib.util.spec_from_loader(fullname, self) if fullname in MOVED_MODULES else None

    def create_module(self, spec):
        return _Forwarding(spec.name)

    def exec_module(self, module):
        pass


def install() -> None:
    """Answer for :data:`MOVED_MODULES` (once per process; only these names)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
