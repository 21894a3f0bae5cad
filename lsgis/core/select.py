"""Subset selection: keep the frames that overlap the kept earlier ones little (seed section 3.1).

The seed's second Lucky Strike mosaic used 11,602 of 20,823 frames, "only the
images that showed a maximum overlap of 5% with previous images". The rule
here, in navigation order: frame i is kept when

    area(footprint_i ∩ union of the kept frames before i) / area(footprint_i) <= F.

Only kept frames count ("previous images" of the subset: a dropped frame
hides nothing in the subset's mosaic), and only those whose footprint meets
frame i's (found with an STRtree), so the work grows with the overlaps, not
with the survey.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from lsgis.core.survey import Survey
from lsgis.errors import OptionError


def check_fraction(max_overlap) -> float:
    """``max_overlap`` as a float in [0, 1]; :class:`~lsgis.errors.OptionError` naming it otherwise."""
    if not (isinstance(max_overlap, (int, float)) and not isinstance(max_overlap, bool)
            and math.isfinite(max_overlap) and 0.0 <= max_overlap <= 1.0):
        raise OptionError("max_overlap", f"must be a fraction in [0, 1] (0.05 is 5%), got {max_overlap!r}")
    return float(max_overlap)


def select_frames(survey, max_overlap: float) -> np.ndarray:
    """Positions of the frames kept by the seed's overlap rule, in navigation order.

    Parameters
    ----------
    survey : Survey or ndarray, shape (N, 4, 2)
        A survey (its ``footprints`` are used) or footprint corners directly.
    max_overlap : float
        Largest fraction of a frame's footprint that the kept earlier frames
        may already cover (0.05 = the seed's 5%).

    Returns
    -------
    ndarray of int
        Ascending positions into ``survey``; the first frame is always kept.

    Raises
    ------
    OptionError
        ``max_overlap`` not in [0, 1].

    Examples
    --------
    >>> sq = lambda x: [[x, 0], [x + 1, 0], [x + 1, 1], [x, 1]]
    >>> fp = np.array([sq(0), sq(0.5), sq(0.97), sq(1.9)], float)
    >>> select_frames(fp, 0.05).tolist()
    [0, 2]
    """
    f = check_fraction(max_overlap)
    fp = survey.footprints if hasattr(survey, "footprints") else np.asarray(survey, dtype=float)
    n = len(fp)
    if n == 0:
        return np.empty(0, np.int64)
    polys = shapely.polygons(fp)
    area = shapely.area(polys)
    later, earlier = shapely.STRtree(polys).query(polys, predicate="intersects")
    pick = earlier < later
    later, earlier = later[pick], earlier[pick]
    order = np.lexsort((earlier, later))
    later, earlier = later[order], earlier[order]
    # Every pairwise overlap at once (vectorised): the union over the kept
    # neighbours is at least the largest of them and at most their sum, which
    # settles most frames without building a union.
    pieces = shapely.intersection(polys[later], polys[earlier])
    shared = shapely.area(pieces)
    starts = np.searchsorted(later, np.arange(n + 1))
    kept = np.zeros(n, bool)
    limit = f * area
    for i in range(n):
        a, b = starts[i], starts[i + 1]
        if a == b:
            kept[i] = True
            continue
        mine = kept[earlier[a:b]]
        if not mine.any():
            kept[i] = True
            continue
        s = shared[a:b][mine]
        if s.sum() <= limit[i]:
            kept[i] = True
        elif s.max() > limit[i]:
            continue
        else:
            # The pieces all lie inside footprint i, so the area of their union
            # is the area of footprint i ∩ (union of the kept neighbours).
            kept[i] = shapely.area(shapely.union_all(pieces[a:b][mine])) <= limit[i]
    return np.flatnonzero(kept)


def restrict_survey(survey: Survey, positions) -> Survey:
    """The survey of the frames at ``positions`` only (a subset, not bad frames).

    Unlike :meth:`Survey.drop`, the frames left out are not added to
    ``skipped``: they are good frames the user chose not to use.
    """
    return survey.subset(np.asarray(positions, dtype=np.int64))


def subset_survey(survey: Survey, max_overlap: float | None) -> Survey:
    """``survey`` restricted to :func:`select_frames` (``--max-overlap`` of ``lsgis cog``).

    ``max_overlap=None`` returns the survey unchanged.
    """
    if max_overlap is None:
        return survey
    return restrict_survey(survey, select_frames(survey, max_overlap))


