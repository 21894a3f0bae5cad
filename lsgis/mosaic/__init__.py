"""Frames to a Cloud-Optimized GeoTIFF: warp, illumination, blend, compositor, engine, pyramid, COG.

Works on a prepared :class:`lsgis.core.survey.Survey`; the files around a
mosaic (GeoPackage, STAC) are :mod:`lsgis.products`, and the whole run from
files is :func:`lsgis.workflows.build_mosaic`.
"""
