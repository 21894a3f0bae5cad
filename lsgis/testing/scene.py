"""The synthetic underwater scene: albedo, relief, lamps and water, rendered per pixel.

Used by :mod:`lsgis.testing.synth` for realistic surveys. Everything here works in
map coordinates (x east, y north, z up, metres, float64) and, like the rest
of the renderer, is independent of :mod:`lsgis.core.geometry`: every pixel's ray
is built from SciPy's rotation and cast onto the height field here.

Models (all deliberately simple, each a few lines):

* albedo: basalt-like texture (the survey's noise texture mapped to dark
  grey-brown tones) or the plain texture, with smooth low-texture sand
  patches covering a given fraction of the area;
* relief: smooth hills plus one steep scarp (a ``tanh`` step of ``relief``
  metres across a line through the survey's centre), optionally boulders
  (rounded bumps) and a vent chimney (a steep column), zero mean over the
  survey area;
* lamps: point sources with a ``cos^n`` beam about their (optionally tilted)
  downward axis, 1/r² fall-off, Lambert shading on the surface normal and
  cast shadows over the relief;
* water: per-channel exponential attenuation over lamp -> seafloor ->
  camera, and single-scatter backscatter integrated along each pixel's ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lsgis.core.relief import intersect_height_field

#: Sand and basalt colours (R, G, B albedo); greyscale uses their luminance.
SAND_RGB = (0.52, 0.47, 0.37)
BASALT_RGB = (0.30, 0.28, 0.26)
LUMA = (0.299, 0.587, 0.114)


def bilinear_wrap(texture: np.ndarray, u, v) -> np.ndarray:
    """Bilinear sample of a periodic texture at texel coordinates (texel centres at integers).

    ``u`` is the column, ``v`` the row coordinate, any (same) shape; the
    result has that shape, plus the texture's band axis if it has one.
    """
    rows, cols = texture.shape[:2]
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = u - u0, v - v0
    i0 = u0.astype(np.int64) % cols
    j0 = v0.astype(np.int64) % rows
    i1, j1 = (i0 + 1) % cols, (j0 + 1) % rows
    if texture.ndim == 3:
        fu, fv = fu[..., None], fv[..., None]
    top = texture[j0, i0] * (1 - fu) + texture[j0, i1] * fu
    bottom = texture[j1, i0] * (1 - fu) + texture[j1, i1] * fu
    return top * (1 - fv) + bottom * fv


@dataclass
class Layer:
    """A periodic texture placed on the map: texel (0, 0)'s top-left corner at ``origin``."""

    texture: np.ndarray
    cell: float
    origin: tuple
    #: True: exact float64 bilinear interpolation (heights, whose derivatives matter);
    #: False: OpenCV's remap (weights in 1/32 texel steps, much faster on large textures).
    exact: bool = False

    def at(self, x, y) -> np.ndarray:
        """The texture at map points (bilinear, wrapping)."""
        x = np.asarray(x, dtype=np.float64)
        rows, cols = self.texture.shape[:2]
        u = (x - self.origin[0]) * (1.0 / self.cell) - 0.5
        v = (self.origin[1] - np.asarray(y, dtype=np.float64)) * (1.0 / self.cell) - 0.5
        if self.exact:
            return bilinear_wrap(self.texture, u % cols, v % rows)
        # OpenCV's remap holds coordinates in 16 bits: reduce them modulo the period
        # only when needed (BORDER_WRAP does the rest).
        if u.size and max(abs(float(u.min())), abs(float(u.max()))) > 30000:
            u = u % cols
        if v.size and max(abs(float(v.min())), abs(float(v.max()))) > 30000:
            v = v % rows
        shape = x.shape
        n = u.size
        width = 1024 if n > 1024 else max(n, 1)
        pad = (-n) % width
        mu, mv = u.astype(np.float32).ravel(), v.astype(np.float32).ravel()
        if pad:
            mu, mv = np.pad(mu, (0, pad)), np.pad(mv, (0, pad))
        out = cv2.remap(self.texture, mu.reshape(-1, width), mv.reshape(-1, width), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP)
        bands = self.texture.shape[2:]
        return out.reshape((-1,) + bands)[:n].reshape(shape + bands)


def smoothstep(t):
    """``3t^2 - 2t^3`` of ``t`` clipped to [0, 1]: 0 below 0, 1 above 1, smooth in between."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass
class Seabed:
    """Albedo of the seafloor at any map point, float in [0, 1], one value per band.

    ``kind`` is ``"texture"`` (the survey's noise texture itself, as in
    idealised surveys) or ``"basalt"`` (the texture mapped to basalt tones).
    ``sand`` is the fraction of the area under sand: where the low-frequency
    ``patches`` layer exceeds its ``1 - sand`` quantile, the albedo blends
    smoothly into a sediment tint with only a faint fine ``grain``.
    """

    rock: Layer
    bands: int
    kind: str = "texture"
    sand: float = 0.0
    patches: Layer | None = None
    grain: Layer | None = None
    #: Fine high-contrast detail of basalt (vesicles, cracks), same layer kind as ``grain``.
    detail: Layer | None = None
    threshold: float = 0.0
    #: Width of the rock -> sand transition, in units of the patch field.
    blend: float = 0.05

    def _tint(self, rgb):
        rgb = np.asarray(rgb, float)
        return rgb if self.bands == 3 else np.array([float(np.dot(rgb, LUMA))])

    def sand_weight(self, x, y) -> np.ndarray:
        """0 on rock, 1 on sand, smooth in between."""
        if self.sand <= 0 or self.patches is None:
            return np.zeros(np.shape(x))
        return smoothstep((self.patches.at(x, y) - self.threshold) / self.blend + 0.5)

    def albedo(self, x, y) -> np.ndarray:
        """Albedo at map points, shape ``x.shape + (bands,)``."""
        t = self.rock.at(x, y)
        if t.ndim == np.ndim(x):
            t = t[..., None]
        if self.kind == "basalt":
            d = 0.0 if self.detail is None else self.detail.at(x, y)[..., None] - 0.5
            rock = np.clip(self._tint(BASALT_RGB) * (0.3 + 1.2 * t + 0.8 * d), 0.01, 1.0)
        else:
            rock = t.astype(np.float64)
        if self.sand <= 0:
            return rock
        m = self.sand_weight(x, y)[..., None]
        g = self.grain.at(x, y)[..., None]
        sand = self._tint(SAND_RGB) * (0.94 + 0.12 * g)
        return (1 - m) * rock + m * sand


#: Vertical step (m) of the ray march for rays that pass over a boulder, and over the chimney
#: (:meth:`Terrain.intersect`): a ray that cuts through a feature for less than one step misses it.
#: Over the chimney that is a ray clipping the edge of its top (24 steps through its 4-5 m slab miss
#: about 1 ray in 1000 there, 2 cm steps none in 25 000 against brute-force marches).
BOULDER_MARCH_STEP = 0.08
CHIMNEY_MARCH_STEP = 0.02


def smootherstep(u):
    """``6u^5 - 15u^4 + 10u^3`` of ``u`` clipped to [0, 1] (zero first and second derivatives at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


@dataclass
class Terrain:
    """Seafloor height (m, positive up, 0 = mean plane) at any map point.

    Smooth hills (a periodic low-frequency layer, zero mean) of ``relief / 2``
    peak-to-peak amplitude plus a scarp: ``relief/2 * tanh(d / width)`` with
    ``d`` the signed distance from a line through ``centre`` at ``angle``
    (radians from east), minus ``offset`` so the survey area averages 0.

    Optional features add to that (each zero outside its radius ``a``, ``r``
    the distance from its centre):

    * ``boulders``: ``(x, y, height, a)`` each, a rounded bump
      ``height * (1 - (r/a)^2)^2``;
    * ``chimney``: ``(x, y, height, a, wall)``, a steep column
      ``height * S((a - r) / wall)`` with ``S`` :func:`smootherstep`: a flat
      top of radius ``a - wall``, walls of slope up to ``1.875 height / wall``.
    """

    hills: Layer
    relief: float
    centre: tuple
    angle: float
    width: float
    offset: float = 0.0
    boulders: tuple = ()
    chimney: tuple | None = None

    def __post_init__(self):
        tex = self.hills.texture
        self._mean = float(tex.mean())
        lo, hi = float(tex.min()) - self._mean, float(tex.max()) - self._mean
        # Bounds of the height field, for ray marching (slightly padded).
        self.h_min = 0.5 * self.relief * (lo - 1.0) - self.offset - 1e-6
        self.h_max = 0.5 * self.relief * (hi + 1.0) - self.offset + 1e-6
        # The hills' slope as two more layers (central differences, wrapping), so
        # normals are smooth without differencing interpolated heights.
        c = self.hills.cell
        du = (np.roll(tex, -1, axis=1) - np.roll(tex, 1, axis=1)) / (2 * c)
        dv = (np.roll(tex, -1, axis=0) - np.roll(tex, 1, axis=0)) / (2 * c)
        self._slope = Layer(np.dstack([du, -dv]).astype(np.float32), c, self.hills.origin, self.hills.exact)
        self._across = (-math.sin(self.angle), math.cos(self.angle))
        #: An upper bound on the terrain's slope (rise over run) anywhere.
        self.max_slope = 0.5 * self.relief * (float(np.hypot(du, dv).max()) + 1.0 / self.width)
        self.boulders = tuple(tuple(float(v) for v in b) for b in self.boulders)
        if self.chimney is not None:
            self.chimney = tuple(float(v) for v in self.chimney)
        b = np.array(self.boulders, float).reshape(-1, 4)
        self._boulders, self._b_inv_a2 = b, 1.0 / (b[:, 3] * b[:, 3])
        # Top and slope bounds of hills and scarp alone, with the boulders, with the chimney as well:
        # a ray or lamp path that passes over no feature's disc (over no chimney's) needs only the first
        # (second). Where discs overlap the features' bounds add (boulder (1 - q)^2: steepest at
        # r = a / sqrt(3), 8 h / (3 sqrt(3) a); smootherstep: 30/16 h / wall).
        self._tops, self._slopes = [self.h_max] * 3, [self.max_slope] * 3
        if not self.has_features:
            return
        discs = [(x, y, a, h, 8.0 * h / (3.0 * math.sqrt(3.0) * a)) for x, y, h, a in self.boulders]
        for level, features in ((1, discs), (2, discs + self._chimney_disc())):
            top, slope = _stacked_bounds(features)
            self._tops[level], self._slopes[level] = self.h_max + top, self.max_slope + slope
        if self.chimney is not None:
            # The chimney's top bounded by the ground under it rather than the highest ground anywhere:
            # a shorter slab for the rays over it. Sampled every 2 cm, plus the steepest rise between
            # samples and 1 cm for OpenCV's 1/32-texel interpolation weights.
            x, y, h, a, _ = self.chimney
            g = np.arange(-a, a + 0.02, 0.02)
            ground = float(self._base_height(*np.meshgrid(x + g, y + g)).max()) + 0.02 * self._slopes[0] + 0.01
            on_it = sum(bh for bx, by, bh, ba in self.boulders if math.hypot(bx - x, by - y) < a + ba)
            self._tops[2] = max(self._tops[1], ground + h + on_it)
        self.h_max, self.max_slope = self._tops[2], self._slopes[2]

    @property
    def has_features(self) -> bool:
        """Whether the terrain has boulders or a chimney."""
        return bool(self.boulders) or self.chimney is not None

    def _chimney_disc(self) -> list:
        if self.chimney is None:
            return []
        x, y, h, a, wall = self.chimney
        return [(x, y, a, h, 1.875 * h / wall)]

    def _distance(self, x, y):
        """Signed distance from the scarp's line, m."""
        return (x - self.centre[0]) * self._across[0] + (y - self.centre[1]) * self._across[1]

    def _base_height(self, x, y) -> np.ndarray:
        """Hills and scarp."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        hills = 0.5 * self.relief * (self.hills.at(x, y) - self._mean)
        return hills + 0.5 * self.relief * np.tanh(self._distance(x, y) / self.width) - self.offset

    def _feature_height(self, x, y, gradient: bool = False):
        """The boulders' and the chimney's height at map points (with ``gradient``: and its ``gx``, ``gy``)."""
        h, gx, gy = np.zeros(x.shape), np.zeros(x.shape), np.zeros(x.shape)
        if not x.size:
            return (h, gx, gy) if gradient else h
        # The points' box: a frame's rays see only a few of the boulders, skip the others.
        box = (float(x.min()), float(x.max()), float(y.min()), float(y.max()))
        for (bx, by, height, a), inv_a2 in zip(self.boulders, self._b_inv_a2):
            if bx + a < box[0] or bx - a > box[1] or by + a < box[2] or by - a > box[3]:
                continue
            dx, dy = x - bx, y - by
            w = np.maximum(1.0 - (dx * dx + dy * dy) * inv_a2, 0.0)
            h += height * (w * w)
            if gradient:  # of h (1 - q)^2, q = (dx^2 + dy^2) / a^2: -4 h (1 - q) (dx, dy) / a^2
                k = (-4.0 * height * inv_a2) * w
                gx += k * dx
                gy += k * dy
        if self.chimney is not None:
            cx, cy, height, a, wall = self.chimney
            dx, dy = x - cx, y - cy
            r = np.sqrt(dx * dx + dy * dy)
            u = np.clip((a - r) / wall, 0.0, 1.0)
            h += height * smootherstep(u)
            if gradient:  # dh/dr = -height/wall * 30 u^2 (1 - u)^2: zero on the flat top (no 0/0 at r = 0)
                k = (-30.0 * height / wall) * (u * (1.0 - u)) ** 2 / np.maximum(r, 1e-12)
                gx += k * dx
                gy += k * dy
        return (h, gx, gy) if gradient else h

    def height(self, x, y) -> np.ndarray:
        """Seafloor height at map points, m, same shape as ``x``."""
        z = self._base_height(x, y)
        if self.has_features:
            z = z + self._feature_height(np.asarray(x, float), np.asarray(y, float))
        return z

    def normal(self, x, y) -> np.ndarray:
        """Unit upward surface normals, shape ``x.shape + (3,)``."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        g = 0.5 * self.relief * self._slope.at(x, y)
        with np.errstate(over="ignore"):  # far from the scarp cosh overflows: the step's slope is 0 there
            step = 0.5 * self.relief / self.width / np.cosh(self._distance(x, y) / self.width) ** 2
        gx = g[..., 0] + step * self._across[0]
        gy = g[..., 1] + step * self._across[1]
        if self.has_features:
            _, fx, fy = self._feature_height(x, y, gradient=True)
            gx, gy = gx + fx, gy + fy
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.sqrt(1.0 + gx * gx + gy * gy)[..., None]

    def _over_features(self, o, d, t_hi, t_lo=None) -> np.ndarray:
        """What each segment ``o + t d`` (``t`` up to ``t_hi``) passes over: 0 nothing, 1 boulders, 2 the chimney.

        A segment starts at ``t_lo`` (scalar or per segment), or where it enters
        the boulders' (the chimney's) height band for the boulders (the chimney).
        """
        level = np.zeros(len(d), np.int8)
        for lvl, discs in ((1, [(x, y, a) for x, y, _, a in self.boulders]), (2, self._chimney_disc())):
            if not discs:
                continue
            start = np.maximum((o[:, 2] - self._tops[lvl]) / -d[:, 2], 0.0) if t_lo is None else t_lo
            level[_passes_discs(o, d, start, t_hi, np.array(discs, float)[:, :3])] = lvl
        return level

    def intersect(self, origin, directions, steps: int = 24, bisections: int = 8) -> np.ndarray:
        """Ray parameter ``t`` of each ray's first hit on the height field.

        ``origin`` (3,) or (N, 3) above the terrain, ``directions`` (N, 3)
        pointing down: :func:`lsgis.core.relief.intersect_height_field`
        (marched, bisected, finished by a secant step, so the scarp converges
        as well as flat ground) with this field's bounds.

        With features, rays that pass over none are marched as without them;
        rays over a boulder through the slab up to the boulders' top in steps
        of at most :data:`BOULDER_MARCH_STEP` vertically, rays over the
        chimney up to its top in steps of :data:`CHIMNEY_MARCH_STEP` (a ray
        that cuts through a feature for less than a step can miss it).
        """
        if not self.has_features:
            return intersect_height_field(self.height, origin, directions, self.h_min, self.h_max, steps,
                                          bisections)
        d = np.asarray(directions, float)
        o = np.broadcast_to(np.asarray(origin, float), d.shape)
        level = self._over_features(o, d, (o[:, 2] - self.h_min) / -d[:, 2])
        t = np.empty(len(d))
        for lvl, height, dz in ((0, self._base_height, None), (1, self.height, BOULDER_MARCH_STEP),
                                (2, self.height, CHIMNEY_MARCH_STEP)):
            sel = level == lvl
            if sel.any():
                top = self._tops[lvl]
                n = steps if dz is None else max(steps, math.ceil((top - self.h_min) / dz))
                t[sel] = intersect_height_field(height, o[sel], d[sel], self.h_min, top, n, bisections)
        return t

    def shadowed(self, points, lamp, samples: int = 12, clearance: float = 0.02) -> np.ndarray:
        """Whether the straight path from each point (N, 3) to ``lamp`` (3,) passes under the terrain."""
        v = np.asarray(lamp, float) - points
        blocked = np.zeros(len(points), bool)
        # A path rising faster than the terrain can anywhere cannot pass under it; with features,
        # "anywhere" is along the path (over a feature's disc or not).
        run = np.hypot(v[:, 0], v[:, 1])
        top, slope = self.h_max, self.max_slope
        if self.has_features:
            level = self._over_features(points, v, 1.0, 0.0)
            top, slope = np.array(self._tops)[level], np.array(self._slopes)[level]
        maybe = np.flatnonzero(v[:, 2] <= slope * run)
        if not len(maybe):
            return blocked
        if self.has_features:
            top = top[maybe]
        p, v = points[maybe], v[maybe]
        length = _length(v)
        rise = np.maximum(v[:, 2], 1e-9)
        s_max = np.clip((top - p[:, 2]) / rise, 0.0, 1.0)
        s_min = np.minimum(clearance / np.maximum(length, 1e-9), s_max)
        hit = np.zeros(len(p), bool)
        for i in range(samples):
            s = s_min + (s_max - s_min) * ((i + 0.5) / samples)
            q = p + s[:, None] * v
            hit |= self.height(q[:, 0], q[:, 1]) > q[:, 2] + 1e-4
        blocked[maybe] = hit
        return blocked


def feature_volume(boulders=(), chimney=None) -> float:
    """Volume (m³) of :class:`Terrain`'s boulders and chimney above the ground they stand on.

    A boulder ``h (1 - r²/a²)²``: ``pi a² h / 3``. The chimney ``H S((a - r) / w)``:
    ``pi H (a - w)² + 2 pi H w (a / 2 - 5 w / 14)`` (``S`` integrates to 1/2, ``u S(u)`` to 5/14).
    """
    volume = sum(math.pi * a * a * h / 3.0 for _, _, h, a in boulders)
    if chimney is not None:
        _, _, h, a, w = chimney
        volume += math.pi * h * (a - w) ** 2 + 2.0 * math.pi * h * w * (0.5 * a - 5.0 * w / 14.0)
    return volume


def _passes_discs(o, d, t_lo, t_hi, discs) -> np.ndarray:
    """Whether each segment ``o + t d``, ``t`` in [t_lo, t_hi], passes over any disc ``(x, y, radius)`` (M, 3)."""
    dx, dy = d[:, 0], d[:, 1]
    inv_run2 = 1.0 / np.maximum(dx * dx + dy * dy, 1e-300)
    over = np.zeros(len(d), bool)
    for x, y, radius in discs:  # one disc at a time: memory of one value per segment, whatever the count
        ex, ey = x - o[:, 0], y - o[:, 1]
        t = np.clip((ex * dx + ey * dy) * inv_run2, t_lo, t_hi)
        qx, qy = ex - t * dx, ey - t * dy
        over |= qx * qx + qy * qy <= (radius + 1e-6) ** 2
    return over


def _length(v):
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _stacked_bounds(discs) -> tuple:
    """Bounds on the sum of features ``(x, y, radius, height, slope)`` that are zero outside their discs.

    Over each disc only the features whose discs overlap it add: the largest such
    sum of heights and of slopes, (0, 0) without features.
    """
    if not discs:
        return 0.0, 0.0
    f = np.array(discs, float)
    gap = np.hypot(f[:, None, 0] - f[None, :, 0], f[:, None, 1] - f[None, :, 1])
    overlap = gap < f[:, None, 2] + f[None, :, 2]
    return float((overlap @ f[:, 3]).max()), float((overlap @ f[:, 4]).max())


def beam_exponent(beam_deg: float) -> float:
    """``n`` of a ``cos^n`` beam that falls to half power at ``beam_deg`` off its axis."""
    return math.log(0.5) / math.log(math.cos(math.radians(beam_deg)))


@dataclass
class Lighting:
    """Lamps and water for one frame, in map coordinates.

    ``lamps`` (L, 3) positions, ``axes`` (L, 3) unit beam axes; ``power`` is
    each lamp's on-axis intensity (irradiance ``power / r²`` at normal
    incidence). ``attenuation`` (bands,) per metre, ``backscatter`` the
    volume scattering coefficient (per metre per steradian, the same in
    every band).
    """

    lamps: np.ndarray
    axes: np.ndarray
    power: float
    exponent: float
    attenuation: np.ndarray
    backscatter: float = 0.0

    def beam(self, k: int, vectors, r=None) -> np.ndarray:
        """Lamp ``k``'s relative intensity toward points at ``vectors`` (lamp -> point, (N, 3), lengths ``r``)."""
        if r is None:
            r = _length(vectors)
        cos = np.clip((vectors @ self.axes[k]) / np.maximum(r, 1e-12), 0.0, 1.0)
        return cos ** self.exponent

    def irradiance(self, points, normals, terrain: Terrain | None) -> np.ndarray:
        """Per-band irradiance at seafloor points (N, bands), attenuated on the lamp -> point leg."""
        total = np.zeros((len(points), len(self.attenuation)))
        for k, lamp in enumerate(self.lamps):
            v = lamp - points  # point -> lamp
            r = _length(v)
            cos_inc = np.clip(np.einsum("ij,ij->i", normals, v) / r, 0.0, None)
            e = self.power * self.beam(k, -v, r) * cos_inc / (r * r)
            if terrain is not None:
                lit = e > 0
                shadow = np.zeros(len(points), bool)
                shadow[lit] = terrain.shadowed(points[lit], lamp)
                e = np.where(shadow, 0.0, e)
            total += e[:, None] * np.exp(-np.outer(r, self.attenuation))
        return total

    def veil(self, camera_centre, directions, ranges, samples: int = 24, min_range: float = 0.3) -> np.ndarray:
        """Backscatter radiance along rays (N, bands): single scattering of the lamps' light in the water.

        The integral over the ray of ``backscatter * I(s) * exp(-c (r_lamp + s))``,
        ``I(s)`` the lamp intensity reaching the ray point at distance ``s``
        (beam pattern, 1/r², ``r`` held above ``min_range``), by the midpoint rule.
        It grows with range and saturates as the beams spread and the water absorbs.
        """
        out = np.zeros((len(directions), len(self.attenuation)))
        if self.backscatter <= 0 or not len(self.lamps):
            return out
        ds = ranges / samples
        for i in range(samples):
            s = (i + 0.5) * ds
            p = camera_centre + s[:, None] * directions
            for k, lamp in enumerate(self.lamps):
                v = p - lamp
                length = _length(v)
                r = np.maximum(length, min_range)
                inten = self.power * self.beam(k, v, length) / (r * r)
                out += (self.backscatter * inten * ds)[:, None] * np.exp(-np.outer(r + s, self.attenuation))
        return out


def vignetting_factor(xn, yn, strength: float) -> np.ndarray:
    """Lens fall-off ``cos^(4·strength)`` of the angle off the optical axis (normalised coords)."""
    if strength <= 0:
        return np.ones(np.shape(xn))
    return (1.0 + xn ** 2 + yn ** 2) ** (-2.0 * strength)
