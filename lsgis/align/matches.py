"""Point correspondences between pairs of frames: what registration produces
and global alignment consumes (seed sections 3.2.2-3.2.3).

Points are in raster pixel coordinates as in docs/geometry.md: the image's top-left
corner is (0, 0), so the centre of pixel (col, row) is (col + 0.5, row + 0.5).
OpenCV's keypoint coordinates put pixel centres on integers: add 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Matches:
    """Correspondences of ``P`` frame pairs, ``K`` points in all.

    Attributes
    ----------
    pairs : ndarray, shape (P, 2), int
        Frame positions (into the survey / navigation) ``(a, b)`` of each pair.
    pair_of_point : ndarray, shape (K,), int
        The pair (row of ``pairs``) each point belongs to, non-decreasing.
    points_a, points_b : ndarray, shape (K, 2), float
        The same seafloor point seen in frame ``a`` and in frame ``b``.
    """

    pairs: np.ndarray
    pair_of_point: np.ndarray
    points_a: np.ndarray
    points_b: np.ndarray

    def __post_init__(self):
        self.pairs = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)
        self.pair_of_point = np.asarray(self.pair_of_point, dtype=np.int64).reshape(-1)
        self.points_a = np.asarray(self.points_a, dtype=float).reshape(-1, 2)
        self.points_b = np.asarray(self.points_b, dtype=float).reshape(-1, 2)
        if not (len(self.pair_of_point) == len(self.points_a) == len(self.points_b)):
            raise ValueError("Matches: pair_of_point, points_a and points_b differ in length")

    def __len__(self):
        return len(self.pairs)

    @property
    def counts(self) -> np.ndarray:
        """Number of points of each pair, shape (P,)."""
        return np.bincount(self.pair_of_point, minlength=len(self.pairs))

    @classmethod
    def empty(cls) -> "Matches":
        return cls(np.zeros((0, 2), np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))

    @classmethod
    def concatenate(cls, parts) -> "Matches":
        """One set from several, pair indices renumbered."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        offsets = np.cumsum([0] + [len(p) for p in parts[:-1]])
        return cls(np.concatenate([p.pairs for p in parts]),
                   np.concatenate([p.pair_of_point + o for p, o in zip(parts, offsets)]),
                   np.concatenate([p.points_a for p in parts]), np.concatenate([p.points_b for p in parts]))

    def select(self, keep) -> "Matches":
        """The pairs where the boolean or integer index ``keep`` says so, with their points."""
        keep = np.asarray(keep)
        if keep.dtype != bool:
            mask = np.zeros(len(self.pairs), bool)
            mask[keep] = True
            keep = mask
        renumber = np.cumsum(keep) - 1
        point_keep = keep[self.pair_of_point]
        return Matches(self.pairs[keep], renumber[self.pair_of_point[point_keep]],
                       self.points_a[point_keep], self.points_b[point_keep])
