"""Synthetic surveys with ground truth (frames rendered from a known seafloor and known poses), and measures of a
mosaic against that truth. Used by the tests, the benchmarks and ``lsgis synth``; never by the pipeline itself.
"""
