"""Seamlines: per frame, the polygon of mosaic pixels taken from it.

Built while the mosaic is composited, from the labels every blend mode keeps
(:attr:`lsgis.mosaic.blend.TileAccumulator.label`):

1. each tile's labels are sampled every :data:`FACTOR` pixels (the nearest
   sample: the pixel at the centre of each ``FACTOR`` x ``FACTOR`` cell), and
   each tile row of a part is vectorised at once
   (:func:`rasterio.features.shapes`) in full-resolution pixel coordinates,
   which are whole numbers, so pieces of neighbouring rows and parts share
   their edges exactly (:class:`PartSeamlines`);
2. a part unions its pieces per frame and keeps them in the work folder
   beside its other files (:func:`write_part`, before the part's marker, so
   ``--resume`` reuses them and a killed part leaves none);
3. the parent unions each frame's pieces across parts and moves them to map
   coordinates (:func:`merge_parts`).

Vectorising every pixel would cost a large fraction of compositing (measured:
``benchmarks/run.py --section seamlines``), so the labels are decimated: a
seamline's edge is within one cell (``FACTOR * sqrt(2)`` pixels) of the true
pixel boundary, :func:`tolerance_m`. The exact answer for one pixel comes from
the blend rule itself (:func:`pixel_source`), which is what ``lsgis frames``
uses near a seamline's edge.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio.features
import shapely
from affine import Affine

from lsgis.errors import OutputError
from lsgis.mosaic.parts import part_seamlines

#: Labels are vectorised every FACTOR pixels (a divisor of the 512-px tile): 1/4 cost 7.6% of the
#: compositing CPU, 1/8 3.5% (benchmarks/run.py --section seamlines); the exact answer comes from the rule.
FACTOR = 8


def tolerance_m(pixel_size: float, factor: int = FACTOR) -> float:
    """How far a seamline's edge may lie from the true pixel boundary, metres."""
    return float(factor * np.sqrt(2.0) * pixel_size)


def sample_labels(labels: np.ndarray, factor: int = FACTOR) -> np.ndarray:
    """The nearest sample of each ``factor`` x ``factor`` cell of a tile's labels (its centre pixel).

    A cell cut by the tile's edge (the grid's last tiles) samples its last
    pixel, so every pixel of the tile belongs to a cell.
    """
    h, w = labels.shape
    rows = np.minimum(np.arange(0, h, factor) + factor // 2, h - 1)
    cols = np.minimum(np.arange(0, w, factor) + factor // 2, w - 1)
    return labels[np.ix_(rows, cols)]


class PartSeamlines:
    """A part's seamline pieces, vectorised one tile row at a time.

    ``add`` takes the part's tiles in order (row by row, as the compositor
    yields them); a finished tile row is vectorised at once, as one raster
    (one call per row: GDAL's polygonize costs per call as much as per pixel).
    ``write`` keeps the pieces, unioned per frame, in the part's file.
    """

    def __init__(self, factor: int = FACTOR):
        self.factor = factor
        self.row = None
        self.tiles = []
        self.frames, self.polygons = [], []

    def add(self, window, labels: np.ndarray) -> None:
        if window.row_off != self.row:
            self.flush()
            self.row = window.row_off
        self.tiles.append((window, sample_labels(labels, self.factor)))

    def flush(self) -> None:
        """Vectorise the tile row collected so far."""
        if not self.tiles:
            return
        f = self.factor
        c0 = min(w.col_off for w, _ in self.tiles)
        c1 = max(w.col_off + w.width for w, _ in self.tiles)
        r0, h = self.tiles[0][0].row_off, self.tiles[0][0].height
        strip = np.full((-(-h // f), -(-(c1 - c0) // f)), -1, dtype=np.int32)
        for w, sample in self.tiles:
            a = (w.col_off - c0) // f  # tiles start on multiples of 512, so of f
            strip[:, a:a + sample.shape[1]] = sample
        self.tiles = []
        frames, polygons = strip_pieces(strip, c0, r0, f, (c1, r0 + h))
        self.frames.append(frames)
        self.polygons.append(polygons)

    def write(self, path) -> None:
        """Union the pieces per frame and keep them at ``path`` (atomically); then start afresh."""
        self.flush()
        frames = np.concatenate(self.frames) if self.frames else np.empty(0, np.int32)
        polygons = np.concatenate(self.polygons) if self.polygons else np.empty(0, dtype=object)
        write_part(path, frames, polygons)
        self.row, self.frames, self.polygons = None, [], []


def strip_pieces(cells: np.ndarray, col_off: int, row_off: int, factor: int = FACTOR, limit=None):
    """Vectorise sampled labels into polygons in full-resolution pixel coordinates.

    Parameters
    ----------
    cells : int32 ndarray
        Labels, one per ``factor`` x ``factor`` cell; -1 where no frame.
    col_off, row_off : int
        The mosaic pixel of the first cell's corner.
    limit : (col, row), optional
        Where the pixels end (cells past it are cut there).

    Returns
    -------
    frames : int32 ndarray (K,), the survey positions
    polygons : ndarray of shapely Polygons (K,), (col, row) of the mosaic grid
    """
    # Whole-number coordinates: pieces of neighbouring rows and parts share their edges exactly.
    transform = Affine(factor, 0.0, float(col_off), 0.0, factor, float(row_off))
    frames, polygons = [], []
    # No mask: it costs a second pass; the -1 polygons are dropped instead.
    for geom, value in rasterio.features.shapes(cells, connectivity=4, transform=transform):
        if value >= 0:
            rings = geom["coordinates"]
            frames.append(int(value))
            polygons.append(shapely.Polygon(rings[0], rings[1:]))
    polygons = np.array(polygons, dtype=object)
    if limit is not None and len(polygons):
        c1, r1 = limit
        if c1 < col_off + cells.shape[1] * factor or r1 < row_off + cells.shape[0] * factor:
            polygons = shapely.intersection(polygons, shapely.box(col_off, row_off, c1, r1))
    return np.asarray(frames, dtype=np.int32), polygons


def union_by_frame(frames: np.ndarray, polygons: np.ndarray):
    """One geometry per frame: the union of its pieces (which never overlap).

    Returns
    -------
    frames : int32 ndarray, ascending and unique
    geometries : ndarray of shapely (Multi)Polygons
    """
    frames = np.asarray(frames, dtype=np.int32)
    if not len(frames):
        return frames, np.empty(0, dtype=object)
    order = np.argsort(frames, kind="stable")
    frames, polygons = frames[order], polygons[order]
    starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
    stops = np.r_[starts[1:], len(frames)]
    out = polygons[starts].copy()  # frames of one piece need no union
    for k in np.flatnonzero(stops - starts > 1):
        # Not coverage_union_all: neighbouring pieces share edges but not always their vertices,
        # which it needs. Whole-number coordinates make the overlay exact anyway, and the
        # simplification (collinear vertices left where pieces met) too.
        out[k] = shapely.simplify(shapely.union_all(polygons[starts[k]:stops[k]]), 0.0)
    return frames[starts], out


def write_part(path, frames: np.ndarray, polygons: np.ndarray) -> None:
    """Keep a part's seamline pieces (unioned per frame) at ``path``, atomically.

    The file: the count N (int64), N frames (int32), N WKB sizes (int64),
    then the WKB, one after the other (no header to parse: a run reads hundreds).
    """
    frames, geometries = union_by_frame(frames, polygons)
    wkb = shapely.to_wkb(geometries) if len(geometries) else []
    sizes = np.array([len(b) for b in wkb], dtype=np.int64)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(np.int64(len(frames)).tobytes() + frames.astype(np.int32).tobytes() + sizes.tobytes())
        f.write(b"".join(wkb))
    os.replace(tmp, path)


def read_part(path):
    """``(frames, geometries)`` written by :func:`write_part`.

    Raises
    ------
    ValueError
        The file is cut short.
    """
    data = Path(path).read_bytes()
    n = int(np.frombuffer(data, np.int64, 1)[0]) if len(data) >= 8 else -1
    if n < 0 or len(data) < 8 + 12 * n:
        raise ValueError(f"{path}: not a complete seamline file")
    frames = np.frombuffer(data, np.int32, n, 8)
    sizes = np.frombuffer(data, np.int64, n, 8 + 4 * n)
    ends = 8 + 12 * n + np.cumsum(sizes)
    if n and ends[-1] != len(data):
        raise ValueError(f"{path}: not a complete seamline file")
    wkb = np.array([data[a:b] for a, b in zip(ends - sizes, ends)], dtype=object)
    return frames.copy(), shapely.from_wkb(wkb) if n else np.empty(0, dtype=object)


def merge_parts(paths, grid):
    """Each frame's seamline from the parts' files, in map coordinates.

    Returns
    -------
    frames : int32 ndarray, survey positions, ascending
    geometries : ndarray of shapely MultiPolygons (map metres)
    """
    read = [read_part(p) for p in paths]
    frames = np.concatenate([f for f, _ in read]) if read else np.empty(0, np.int32)
    pieces = np.concatenate([g for _, g in read]) if read else np.empty(0, dtype=object)
    frames, geometries = union_by_frame(frames, pieces)
    if not len(frames):
        return frames, geometries
    s = grid.pixel_size
    geometries = shapely.transform(geometries, lambda xy: np.column_stack([grid.x0 + xy[:, 0] * s,
                                                                           grid.y0 - xy[:, 1] * s]))
    # y flips: the rings' orientation is restored (GeoPackage readers expect CCW exteriors).
    geometries = shapely.orient_polygons(geometries) if hasattr(shapely, "orient_polygons") \
        else np.array([shapely.geometry.polygon.orient(g) if g.geom_type == "Polygon" else
                       shapely.MultiPolygon([shapely.geometry.polygon.orient(p) for p in g.geoms])
                       for g in geometries], dtype=object)
    return frames, _as_multi(geometries)


def _as_multi(geometries):
    polygon = np.flatnonzero(shapely.get_type_id(geometries) == shapely.GeometryType.POLYGON)
    out = geometries.copy()
    if len(polygon):
        out[polygon] = shapely.multipolygons(geometries[polygon], indices=np.arange(len(polygon)))
    return out


# ---------------------------------------------------------------- the blend rule, per pixel

#: Layer metadata key holding :class:`SeamlineRule` as JSON.
METADATA_KEY = "lsgis_seamlines"


@dataclass
class SeamlineRule:
    """What decides, exactly, which frame a mosaic pixel was taken from.

    Kept with the ``seamlines`` layer (as layer metadata) so a query can
    settle points near a seamline's edge without the survey: the blend mode,
    the mosaic grid, the camera's intrinsics, and the seamlines' tolerance.
    """

    blend: str
    x0: float
    y0: float
    pixel_size: float
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distorted: bool
    tolerance_m: float
    #: Frames projected onto a terrain model: footprint corners do not give the projection (the rule is inexact).
    relief: bool = False

    def to_json(self) -> str:
        return json.dumps(self.__dict__)

    @classmethod
    def from_json(cls, text: str) -> "SeamlineRule":
        return cls(**json.loads(text))

    @classmethod
    def of(cls, blend, grid, camera, relief: bool = False) -> "SeamlineRule":
        return cls(blend, float(grid.x0), float(grid.y0), float(grid.pixel_size), int(camera.width),
                   int(camera.height), float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                   camera.distortion is not None, tolerance_m(grid.pixel_size), bool(relief))

    @property
    def exact(self) -> bool:
        """Whether :func:`pixel_source` can settle a pixel (no lens distortion, no relief)."""
        return not (self.distorted or self.relief)


def corner_homographies(corners: np.ndarray, origin) -> np.ndarray:
    """Map -> image homographies from footprint corners TL, TR, BR, BL (N, 4, 2), about ``origin``.

    The image corners are (0, 0), (W, 0), (W, H), (0, H) scaled to the unit
    square; the map is taken relative to ``origin`` so UTM magnitudes cost no
    precision. Returns (N, 3, 3) mapping (x - x0, y - y0, 1) to (s, t, 1),
    s and t in [0, 1] over the frame.
    """
    xy = np.asarray(corners, float) - np.asarray(origin, float)
    st = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    n = len(xy)
    A = np.zeros((n, 8, 8))
    b = np.zeros((n, 8))
    x, y = xy[..., 0], xy[..., 1]
    for k in range(4):
        s, t = st[k]
        A[:, 2 * k] = np.column_stack([x[:, k], y[:, k], np.ones(n), np.zeros((n, 3)), -s * x[:, k], -s * y[:, k]])
        A[:, 2 * k + 1] = np.column_stack([np.zeros((n, 3)), x[:, k], y[:, k], np.ones(n), -t * x[:, k],
                                           -t * y[:, k]])
        b[:, 2 * k], b[:, 2 * k + 1] = s, t
    h = np.linalg.solve(A, b[..., None])[..., 0]
    return np.concatenate([h, np.ones((n, 1))], axis=1).reshape(n, 3, 3)


def pixel_source(rule: SeamlineRule, corners: np.ndarray, frames: np.ndarray, x: float, y: float):
    """Which of ``frames`` the mosaic took the pixel holding (x, y) from, by the blend rule.

    Parameters
    ----------
    rule : SeamlineRule
    corners : ndarray (N, 4, 2)
        The candidates' footprint corners TL, TR, BR, BL.
    frames : int ndarray (N,)
        Their navigation indices (survey order: on a tie the earlier wins).
    x, y : float
        A point in the mosaic's CRS.

    Returns
    -------
    int or None: the navigation index, None when no candidate sees the pixel
    or the camera's lens distortion or relief makes the rule inexact here.
    """
    if not rule.exact or not len(frames):
        return None
    # The pixel's centre, as the compositor samples it.
    s = rule.pixel_size
    px = rule.x0 + (np.floor((x - rule.x0) / s) + 0.5) * s
    py = rule.y0 - (np.floor((rule.y0 - y) / s) + 0.5) * s
    H = corner_homographies(corners, (px, py))
    p = H @ np.array([0.0, 0.0, 1.0])
    u = p[:, 0] / p[:, 2] * rule.width
    v = p[:, 1] / p[:, 2] * rule.height
    inside = (u >= 0) & (u < rule.width) & (v >= 0) & (v < rule.height)
    if not inside.any():
        return None
    frames = np.asarray(frames)
    if rule.blend == "last":
        return int(frames[inside].max())
    if rule.blend == "first":
        return int(frames[inside].min())
    # nadir, and mean's label: the source pixel's distance from the principal point (lsgis.mosaic.warp).
    score = (((np.floor(u) + 0.5 - rule.cx) / rule.fx) ** 2
             + ((np.floor(v) + 0.5 - rule.cy) / rule.fy) ** 2).astype(np.float32)
    score[~inside] = np.inf
    best = np.flatnonzero(score == score.min())
    return int(frames[best].min())


def seamline_layer(survey, frames: np.ndarray, geometries: np.ndarray, rule: SeamlineRule) -> dict:
    """The GeoPackage ``seamlines`` layer of :func:`lsgis.products.gpkg.write_gpkg` from merged pieces.

    ``frames`` are positions in ``survey`` (the labels); the fields name them
    as the ``footprints`` layer does.
    """
    frames = np.asarray(frames, dtype=np.int64)
    return {"geometry": geometries,
            "fields": {"image": np.array([str(survey.nav.images[i]) for i in frames], dtype=object),
                       "index": np.asarray(survey.index, dtype=np.int64)[frames],
                       "area_m2": shapely.area(geometries).astype(float)},
            "metadata": {METADATA_KEY: rule.to_json()}}


def mosaic_seamlines(survey, grid, blend: str, folder, summaries) -> dict:
    """The ``seamlines`` layer of a mosaic from its parts' files in the work folder ``folder``."""
    try:
        frames, geometries = merge_parts([part_seamlines(folder, s["rows"]) for s in summaries], grid)
    except (OSError, ValueError) as exc:  # a part's file gone or cut short
        raise OutputError(f"{folder}: cannot read the parts' seamlines: {exc}") from None
    return seamline_layer(survey, frames, geometries, SeamlineRule.of(blend, grid, survey.camera,
                                                                             survey.relief is not None))
