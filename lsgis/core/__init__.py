"""The survey's geometry, with no file in sight.

Camera intrinsics, navigation poses and their ranges, the frame homography and
footprints, the mosaic grid, survey preparation (every check of the inputs),
which frames touch which tile, and the seed's frame selection. Imports nothing
of lsgis above :mod:`lsgis.errors`.
"""
