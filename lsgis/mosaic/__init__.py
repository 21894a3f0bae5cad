"""Frames to a Cloud-Optimized GeoTIFF: warp, illumination, blend, compositor, engine, pyramid, COG.

Works on a prepared :class:`lsgis.core.survey.Survey`; the files around a
mosaic (GeoPackage, STAC) are :mod:`lsgis.products`, and the whole run from
files is :func:`lsgis.workflows.build_mosaic`.
"""

from lsgis._compat import MOVED_FROM_MOSAIC, moved


def __getattr__(name):
    # lsgis 0.1's lsgis.mosaic module had the workflows too (the README's example): one release more.
    if name in MOVED_FROM_MOSAIC:
        return moved("lsgis.mosaic", name, MOVED_FROM_MOSAIC[name])
    raise AttributeError(f"module 'lsgis.mosaic' has no attribute {name!r}")
