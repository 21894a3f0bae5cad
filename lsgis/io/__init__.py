"""Files in and out: navigation, camera, fixes, GMML, frames, vector layers, CRSs, atomic outputs.

Readers name the file, line and field of every bad value; writers go through a
temporary name (:mod:`lsgis.io.output`). Builds on :mod:`lsgis.core`.
"""
