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
  metres across a line through the survey's centre), zero mean over the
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


@dataclass
class Terrain:
    """Seafloor height (m, positive up, 0 = mean plane) at any map point.

    Smooth hills (a periodic low-frequency layer, zero mean) of ``relief / 2``
    peak-to-peak amplitude plus a scarp: ``relief/2 * tanh(d / width)`` with
    ``d`` the signed distance from a line through ``centre`` at ``angle``
    (radians from east), minus ``offset`` so the survey area averages 0.
    """

    hills: Layer
    relief: float
    centre: tuple
    angle: float
    width: float
    offset: float = 0.0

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

    def _distance(self, x, y):
        """Signed distance from the scarp's line, m."""
        return (x - self.centre[0]) * self._across[0] + (y - self.centre[1]) * self._across[1]

    def height(self, x, y) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        hills = 0.5 * self.relief * (self.hills.at(x, y) - self._mean)
        return hills + 0.5 * self.relief * np.tanh(self._distance(x, y) / self.width) - self.offset

    def normal(self, x, y) -> np.ndarray:
        """Unit upward surface normals, shape ``x.shape + (3,)``."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        g = 0.5 * self.relief * self._slope.at(x, y)
        step = 0.5 * self.relief / self.width / np.cosh(self._distance(x, y) / self.width) ** 2
        gx = g[..., 0] + step * self._across[0]
        gy = g[..., 1] + step * self._across[1]
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.sqrt(1.0 + gx * gx + gy * gy)[..., None]

    def intersect(self, origin, directions, steps: int = 24, bisections: int = 8) -> np.ndarray:
        """Ray parameter ``t`` of each ray's first hit on the height field.

        ``origin`` (3,) above the terrain, ``directions`` (N, 3) pointing
        down. The rays are marched in ``steps`` equal steps through the slab
        between the field's bounds until the first sign change of ``z - h``,
        then the bracket is bisected and finished by a secant step, so steep
        parts (the scarp) converge as well as flat ones.
        """
        ox, oy, oz = (float(c) for c in origin)
        d = np.asarray(directions, float)
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        t0 = np.maximum((oz - self.h_max) / -dz, 0.0)
        t1 = (oz - self.h_min) / -dz

        def f(t, rx=dx, ry=dy, rz=dz):
            return oz + t * rz - self.height(ox + t * rx, oy + t * ry)

        lo, hi = t0.copy(), t1.copy()
        f_lo = np.full(len(d), np.inf)  # z - h where the march last was above, and below
        f_hi = np.full(len(d), -np.inf)
        # The rays still marching, compacted as they hit.
        todo, a, span, prev, f_prev = np.arange(len(d)), t0, t1 - t0, t0, f(t0)
        rx, ry, rz = dx, dy, dz
        for s in range(1, steps + 1):
            if not len(todo):
                break
            t = a + span * (s / steps)
            ft = f(t, rx, ry, rz)
            below = ft <= 0
            hit = todo[below]
            lo[hit], hi[hit] = prev[below], t[below]
            f_lo[hit], f_hi[hit] = f_prev[below], ft[below]
            keep = ~below
            todo, a, span, prev, f_prev = todo[keep], a[keep], span[keep], t[keep], ft[keep]
            rx, ry, rz = rx[keep], ry[keep], rz[keep]
        if len(todo):  # never below within the slab (numerically): take its bottom
            f_lo[todo], f_hi[todo] = 1.0, 0.0
            lo[todo] = hi[todo]
        for _ in range(bisections):
            mid = 0.5 * (lo + hi)
            fm = f(mid)
            above = fm > 0
            np.copyto(lo, mid, where=above)
            np.copyto(f_lo, fm, where=above)
            above = ~above
            np.copyto(hi, mid, where=above)
            np.copyto(f_hi, fm, where=above)
        span = f_lo - f_hi
        w = np.where(span > 0, f_lo / np.where(span > 0, span, 1.0), 0.5)
        return lo + np.clip(w, 0.0, 1.0) * (hi - lo)

    def shadowed(self, points, lamp, samples: int = 12, clearance: float = 0.02) -> np.ndarray:
        """Whether the straight path from each point (N, 3) to ``lamp`` (3,) passes under the terrain."""
        v = np.asarray(lamp, float) - points
        blocked = np.zeros(len(points), bool)
        # A path rising faster than the terrain can anywhere cannot pass under it.
        run = np.hypot(v[:, 0], v[:, 1])
        maybe = np.flatnonzero(v[:, 2] <= self.max_slope * run)
        if not len(maybe):
            return blocked
        p, v = points[maybe], v[maybe]
        length = _length(v)
        rise = np.maximum(v[:, 2], 1e-9)
        s_max = np.clip((self.h_max - p[:, 2]) / rise, 0.0, 1.0)
        s_min = np.minimum(clearance / np.maximum(length, 1e-9), s_max)
        hit = np.zeros(len(p), bool)
        for i in range(samples):
            s = s_min + (s_max - s_min) * ((i + 0.5) / samples)
            q = p + s[:, None] * v
            hit |= self.height(q[:, 0], q[:, 1]) > q[:, 2] + 1e-4
        blocked[maybe] = hit
        return blocked


def _length(v):
    return np.sqrt(np.einsum("ij,ij->i", v, v))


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
