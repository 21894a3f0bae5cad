"""A part's files in the work folder: its GeoTIFF and its seamline pieces (:mod:`lsgis.mosaic.engine`)."""

from __future__ import annotations

from pathlib import Path

#: Suffix of a part's seamline file (beside ``partNNNNN-NNNNN.tif``).
PART_SUFFIX = ".seams.wkb"


def part_stem(folder, rows) -> Path:
    """A part's GeoTIFF in the work folder: ``partRRRRR-RRRRR.tif`` of its first and end tile rows."""
    return Path(folder) / f"part{rows[0]:05d}-{rows[1]:05d}.tif"


def part_seamlines(folder, rows) -> Path:
    """A part's seamline pieces (:func:`lsgis.mosaic.seamlines.write_part`), beside its GeoTIFF."""
    stem = part_stem(folder, rows)
    return stem.with_name(stem.name + PART_SUFFIX)
