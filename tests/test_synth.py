"""Realistic synthetic surveys (lamps, water, camera, seabed, relief) and the quality measures.

Every expectation is computed here independently of the renderer: by hand
(ray-plane intersections, 1/r² and exp laws), by brute force (rays sampled
in sub-millimetre steps), or with SciPy's interpolation instead of OpenCV's.
"""

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from scipy import ndimage
from scipy.spatial.transform import Rotation

from lsgis.cli.main import cli
from lsgis.core.altimeter import ALTIMETERS, DVL_BEAM_ANGLE_DEG, DVL_BEAMS, altitude_reading, beam_directions
from lsgis.errors import OptionError
from lsgis.io.navigation import read_navigation
from lsgis.testing.quality import albedo_fit, albedo_on_grid, albedo_rms, mosaic_labels, read_mosaic, seam_excess
from lsgis.testing.scene import Layer, Terrain
from lsgis.testing.synth import (
    RELIEF_FEATURES,
    Scene,
    Seafloor,
    SynthOptions,
    altimeter_altitude,
    build_scene,
    frame_rays,
    is_realistic,
    lawnmower,
    load_scene,
    make_survey,
    make_texture,
    realistic_options,
    render_radiance,
)

LEVEL = dict(attitude_deg=0.0, crab_deg=0.0, altitude_wobble=0.0)


def _digest(folder) -> str:
    h = hashlib.sha256()
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _frame(survey, k=0):
    return cv2.imread(str(survey["dir"] / f"images/frame_{k:05d}.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)


# Checksums of every file of two tiny idealised surveys, computed with the
# renderer as it was before realistic rendering existed.
@pytest.mark.parametrize("opts, digest", [
    (dict(), "227902476613c1284f3cb1dcee49cd709fc1d12ae49b2dc5cb38a3410b5b36d7"),
    (dict(colour=True, attitude_deg=3, crab_deg=5, nav_drift=0.5, pattern="grid", lever_arm=(0.1, 0, 0.2),
          distortion=(0.05, 0, 0, 0, 0)), "924c5e9836becba489ef8d11756f3e331264c1c77f282485fc637ba5781cfd57"),
])
def test_defaults_render_bit_for_bit_as_before(tmp_path, opts, digest):
    make_survey(tmp_path, SynthOptions(frames=4, width=64, height=48, texture_size=256, **opts))
    assert _digest(tmp_path) == digest
    assert not is_realistic(SynthOptions(**opts))


def test_lamp_irradiance_follows_beam_lambert_and_inverse_square(tmp_path):
    """One lamp at the camera: irradiance P cos^n θ · cos θ / r², r = H / cos θ, so P cos^(n+3) θ / H²."""
    base = dict(frames=1, width=96, height=64, bits=16, seabed="basalt", texture_cell=0.01, texture_size=256,
                exposure=0.25, **LEVEL)
    frames, ratios = {}, {}
    for h in (2.0, 4.0):
        lit = make_survey(tmp_path / f"lit{h}", SynthOptions(altitude=h, lamps=((0.0, 0.0, 0.0),),
                                                             lamp_beam_deg=40.0, **base))
        flat = make_survey(tmp_path / f"flat{h}", SynthOptions(altitude=h, **base))
        frames[h] = _frame(lit), _frame(flat)
        ratios[h] = frames[h][0] / np.maximum(frames[h][1], 1)
    n = math.log(0.5) / math.log(math.cos(math.radians(40.0)))
    cam = SynthOptions(**base).camera()
    v, u = np.mgrid[0:64, 0:96] + 0.5
    cos = 1.0 / np.sqrt(1 + ((u - cam.cx) / cam.fx) ** 2 + ((v - cam.cy) / cam.fy) ** 2)
    for h, (lit, flat) in frames.items():
        expected = 12.5 * cos ** (n + 3) / h ** 2
        # Both frames are rounded to whole DN: half a DN each, the flat one's scaled by the ratio.
        np.testing.assert_allclose(lit, expected * flat, atol=0.5 + 0.5 * expected.max() + 1e-6)
        assert np.median(np.abs(ratios[h] / expected - 1)) < 1e-3
    # Brighter at the beam centre than at the corners; doubling the altitude quarters the mean.
    assert ratios[2.0][30:34, 46:50].mean() > 1.3 * ratios[2.0][:4, :4].mean()
    assert ratios[4.0].mean() / ratios[2.0].mean() == pytest.approx(0.25, rel=3e-3)


def test_attenuation_darkens_red_by_the_exp_of_the_path(tmp_path):
    """Lamp at the camera: the nadir path lamp -> seafloor -> camera is 2H."""
    base = dict(frames=1, width=64, height=48, bits=16, colour=True, seabed="basalt", altitude=3.0,
                lamps=((0.0, 0.0, 0.0),), texture_cell=0.01, texture_size=256, **LEVEL)
    clear = _frame(make_survey(tmp_path / "clear", SynthOptions(**base)))
    water = _frame(make_survey(tmp_path / "water", SynthOptions(attenuation=(0.4, 0.1, 0.0), **base)))
    ratio = water[22:26, 30:34] / clear[22:26, 30:34]  # BGR as stored
    assert ratio[..., 0].mean() == pytest.approx(1.0, abs=1e-3)
    assert ratio[..., 1].mean() == pytest.approx(math.exp(-0.1 * 6.0), rel=5e-3)
    assert ratio[..., 2].mean() == pytest.approx(math.exp(-0.4 * 6.0), rel=5e-3)
    # Longer paths toward the corners: more loss there.
    assert (water[:3, :3, 2] / clear[:3, :3, 2]).mean() < ratio[..., 2].mean()


def test_vignetting_is_cos4_and_backscatter_a_veil_that_saturates_with_range(tmp_path):
    base = dict(frames=1, width=64, height=48, bits=16, colour=True, seabed="basalt", texture_cell=0.01,
                texture_size=256, exposure=0.5, **LEVEL)
    flat = _frame(make_survey(tmp_path / "flat", SynthOptions(altitude=3.0, **base)))
    vig = _frame(make_survey(tmp_path / "vig", SynthOptions(altitude=3.0, vignetting=1.0, **base)))
    cam = SynthOptions(**base).camera()
    v, u = np.mgrid[0:48, 0:64] + 0.5
    cos = 1.0 / np.sqrt(1 + ((u - cam.cx) / cam.fx) ** 2 + ((v - cam.cy) / cam.fy) ** 2)
    np.testing.assert_allclose(vig, flat * (cos ** 4)[..., None], atol=1.01)
    lamp = dict(lamps=((0.0, 0.5, 0.0),), attenuation=(0.3, 0.05, 0.03), **base)
    veil = {}
    for h in (2.0, 4.0, 8.0):
        clear = _frame(make_survey(tmp_path / f"c{h}", SynthOptions(altitude=h, **lamp)))
        hazy = _frame(make_survey(tmp_path / f"h{h}", SynthOptions(altitude=h, backscatter=0.02, **lamp)))
        veil[h] = (hazy - clear).mean(axis=(0, 1))  # B, G, R
        assert (hazy >= clear - 1).all()
    assert veil[2.0][0] > 0 and veil[2.0][0] > veil[2.0][2]  # blue scattered back more than red
    # Grows with range, but less and less: the beam spreads and the water absorbs.
    assert veil[2.0][0] < veil[4.0][0] < veil[8.0][0]
    assert veil[8.0][0] - veil[4.0][0] < veil[4.0][0] - veil[2.0][0]


def test_auto_exposure_gains_vary_and_are_recorded(tmp_path):
    base = dict(frames=10, width=96, height=64, altitude=4.0, altitude_wobble=1.2, lamps=((0.2, 0.0, 0.0),),
                seabed="basalt", sand=0.4, texture_size=512)
    ae = make_survey(tmp_path / "ae", SynthOptions(auto_exposure=True, exposure_target=0.4, **base))
    fixed = make_survey(tmp_path / "fixed", SynthOptions(bits=16, **base))
    gains = json.loads((tmp_path / "ae/synth.json").read_text())["exposure_gains"]
    assert len(gains) == 10 and max(gains) / min(gains) > 1.3
    for k in range(10):
        # The gain is what brings the fixed-exposure frame's mean to 40 % of full scale.
        assert gains[k] * _frame(fixed, k).mean() / 65535 == pytest.approx(0.4, rel=2e-3)
        assert _frame(ae, k).mean() == pytest.approx(0.4 * 255, abs=1.0)


def _flat_terrain(level):
    """A Terrain whose scarp is 1 km away: flat at ``level`` over the test area."""
    hills = Layer(np.zeros((8, 8)), 1.0, (0.0, 0.0), exact=True)
    return Terrain(hills, 2.0, (0.0, 1000.0), 0.0, 0.5, offset=-1.0 - level)


def test_ray_caster_matches_hand_computed_ray_plane_intersection():
    opts = SynthOptions(width=64, height=48, relief=2.0, lamps=(), **LEVEL)
    cam = opts.camera()
    level = 0.3
    seafloor_scene = build_scene(SynthOptions(width=64, height=48), Seafloor(make_texture(64, 0), 0.05, (0.0, 0.0)))
    scene = Scene(seafloor_scene.seabed, _flat_terrain(level), opts)
    pose = {k: np.array([v]) for k, v in dict(x=10.0, y=-20.0, altitude=4.0, heading=0.0, pitch=0.0,
                                              roll=0.0).items()}
    radiance = render_radiance(scene, cam, pose, 0)[..., 0]
    # Level camera, heading north: x_c -> east, y_c -> south; plane `level` m up, camera 4 m up.
    v, u = np.mgrid[0:48, 0:64] + 0.5
    depth = 4.0 - level
    east = 10.0 + (u - cam.cx) / cam.fx * depth
    north = -20.0 - (v - cam.cy) / cam.fy * depth
    tex = seafloor_scene.seabed.rock.texture
    expected = ndimage.map_coordinates(tex, [(0.0 - north) / 0.05 - 0.5, east / 0.05 - 0.5], order=1,
                                       mode="grid-wrap")
    np.testing.assert_allclose(radiance, expected, atol=0.02)
    assert np.abs(radiance - expected).mean() < 0.004


def test_scarp_hits_agree_with_brute_force_sampling(tmp_path):
    paths = make_survey(tmp_path, SynthOptions(frames=12, width=64, height=48, altitude=4.0, relief=1.5,
                                               seabed="basalt", attitude_deg=3.0, texture_size=256))
    scene, pose = paths["scene"], paths["pose"]
    t = scene.terrain
    cam = SynthOptions(width=64, height=48).camera()
    checked = 0
    cols, rows = np.meshgrid(np.arange(0, 64, 3), np.arange(0, 48, 3))
    for k in range(12):
        xn, yn = (cols + 0.5 - cam.cx) / cam.fx, (rows + 0.5 - cam.cy) / cam.fy
        centre, rays, _, _ = frame_rays(scene.opts, cam, pose, k, xn, yn)
        ranges = t.intersect(centre, rays)
        hits = centre + ranges[:, None] * rays
        d = (hits[:, 0] - t.centre[0]) * -math.sin(t.angle) + (hits[:, 1] - t.centre[1]) * math.cos(t.angle)
        on_scarp = np.flatnonzero(np.abs(d) < 1.5 * t.width)
        image = render_radiance(scene, cam, pose, k)[..., 0]  # uniform light: the albedo where each ray lands
        for i in on_scarp[:6]:
            s = np.arange(0.0, 8.0, 2e-4)
            p = centre + s[:, None] * rays[i]
            first = np.argmax(p[:, 2] <= t.height(p[:, 0], p[:, 1]))
            assert first > 0
            assert abs(s[first] - ranges[i]) < 5e-4, (k, i)
            brute = scene.seabed.albedo(p[first, 0:1], p[first, 1:2])[0, 0]
            assert image.ravel()[rows.ravel()[i] * 64 + cols.ravel()[i]] == pytest.approx(brute, abs=0.01)
            checked += 1
    assert checked >= 10, "no rays hit the scarp: the test would not test"
    # The scarp is steep: somewhere on it the slope exceeds 45°.
    n = t.normal(np.array([t.centre[0]]), np.array([t.centre[1]]))
    assert n[0, 2] < math.cos(math.radians(45))


FEATURES = dict(frames=12, width=64, height=48, altitude=4.0, relief=1.0, spacing=1.5, line_spacing=2.0,
                relief_features=("boulders", "chimney"), attitude_deg=3.0, texture_size=256, seabed="basalt")


def _featured_terrain(level=0.3):
    """Flat ground at ``level`` near the origin (scarp 1 km away) with one boulder and a chimney on it."""
    flat = _flat_terrain(level)
    return Terrain(flat.hills, flat.relief, flat.centre, flat.angle, flat.width, flat.offset,
                   boulders=((2.0, 1.0, 0.6, 0.5),), chimney=(-1.0, 0.5, 3.0, 0.45, 0.25))


def test_boulder_and_chimney_heights_normals_and_hits_by_hand():
    level = 0.3
    t = _featured_terrain(level)
    # Heights by hand: boulder h (1 - r²/a²)², chimney H * smootherstep((a - r) / wall).
    assert t.height(2.0, 1.0) == pytest.approx(level + 0.6)
    assert t.height(2.25, 1.0) == pytest.approx(level + 0.6 * 0.75 ** 2)
    assert t.height(-1.0, 0.5) == pytest.approx(level + 3.0)
    assert t.height(-1.0 + 0.45 - 0.125, 0.5) == pytest.approx(level + 1.5)  # mid-wall: S(1/2) = 1/2
    u = 0.2  # r = a - 0.2 wall
    assert t.height(-1.0, 0.5 - (0.45 - 0.05)) == pytest.approx(level + 3.0 * (6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3))
    for x, y in [(2.51, 1.0), (-1.0, 0.5 + 0.46), (0.5, -2.0)]:
        assert t.height(x, y) == pytest.approx(level, abs=1e-12)
    # Normals against central differences of the height; the bounds hold everywhere sampled.
    g = np.linspace(-1.6, 2.6, 421)
    gx, gy = np.meshgrid(g, g - 1.0)
    e = 1e-6
    dx = (t.height(gx + e, gy) - t.height(gx - e, gy)) / (2 * e)
    dy = (t.height(gx, gy + e) - t.height(gx, gy - e)) / (2 * e)
    n = t.normal(gx, gy)
    np.testing.assert_allclose(-n[..., 0] / n[..., 2], dx, atol=1e-4)
    np.testing.assert_allclose(-n[..., 1] / n[..., 2], dy, atol=1e-4)
    assert np.hypot(dx, dy).max() > 20  # the chimney's walls are steep: 1.875 * 3 / 0.25 = 22.5 at mid-wall
    assert np.hypot(dx, dy).max() <= t.max_slope and t.height(gx, gy).max() <= t.h_max
    # Rays by hand: straight down onto the chimney's top, and from the side onto its wall at mid-height
    # (the ray rises away from the wall faster than the wall does, so nothing is in front of it).
    camera = np.array([3.0, 0.5, 10.0])
    wall = np.array([-1.0 + 0.45 - 0.125, 0.5, level + 1.5])
    rays = np.array([[0.0, 0.0, -1.0], (wall - camera) / np.linalg.norm(wall - camera)])
    origins = np.array([[-1.0, 0.5, 10.0], camera])
    np.testing.assert_allclose(t.intersect(origins, rays), [10.0 - level - 3.0, np.linalg.norm(wall - camera)],
                               atol=1e-6)


def _first_hits(terrain, origin, rays, top, bottom, step=4e-3, chunk=250):
    """Brute force: each ray sampled every ``step`` m of height from ``top`` down to ``bottom``, the first
    sample under the terrain found and the bracket before it bisected to 1e-9 m (NaN: no hit)."""
    z = np.arange(top, bottom, -step)
    out = np.full(len(rays), np.nan)
    for c in range(0, len(rays), chunk):
        d = rays[c:c + chunk]
        s = (origin[2] - z[None, :]) / -d[:, 2:3]
        p = origin + s[..., None] * d[:, None, :]
        under = p[..., 2] <= terrain.height(p[..., 0], p[..., 1])
        first = np.argmax(under, axis=1)
        rows = np.arange(len(d))
        ok = under[rows, first] & (first > 0)
        lo, hi = s[rows, np.maximum(first - 1, 0)], s[rows, first]
        for _ in range(32):
            mid = 0.5 * (lo + hi)
            q = origin + mid[:, None] * d
            below = q[:, 2] <= terrain.height(q[:, 0], q[:, 1])
            lo, hi = np.where(below, lo, mid), np.where(below, mid, hi)
        out[c:c + chunk] = np.where(ok, hi, np.nan)
    return out


def test_chimney_and_boulder_hits_agree_with_brute_force_sampling(tmp_path):
    # 1.5 m relief: a 3 m chimney. Rays of a 240 x 160 camera from the pose nearest it: every ray that
    # passes over its disc below its top, and every eighth ray that lands on a boulder.
    opts = SynthOptions(**{**FEATURES, "relief": 1.5, "altitude": 5.0, "width": 32, "height": 24, "truth": False})
    paths = make_survey(tmp_path, opts)
    t, pose = paths["scene"].terrain, paths["pose"]
    # Hills interpolated exactly: OpenCV's 1/32-texel weights leave 0.1 mm steps in the ground that a 4 mm
    # sampling can step over (a finer one agrees with the survey's own terrain, but costs too much here).
    t = Terrain(Layer(t.hills.texture, t.hills.cell, t.hills.origin, exact=True), t.relief, t.centre, t.angle,
                t.width, t.offset, t.boulders, t.chimney)
    cx, cy, height, a, _ = t.chimney
    assert height == 3.0
    cam = SynthOptions(width=240, height=160).camera()
    cols, rows = np.meshgrid(np.arange(240), np.arange(160))
    k = int(np.argmin(np.hypot(pose["x"] - cx, pose["y"] - cy)))
    centre, rays, _, _ = frame_rays(opts, cam, pose, k, (cols + 0.5 - cam.cx) / cam.fx, (rows + 0.5 - cam.cy) / cam.fy)
    ranges = t.intersect(centre, rays)
    hits = centre + ranges[:, None] * rays
    # The heights the ground, boulders and chimney lie within: hills relief/4, scarp relief/2 either side.
    top, bottom = 1.5 + height + 0.1, -1.5
    s = np.clip(((cx - centre[0]) * rays[:, 0] + (cy - centre[1]) * rays[:, 1]) / np.hypot(rays[:, 0], rays[:, 1])
                ** 2, (centre[2] - top) / -rays[:, 2], (centre[2] - bottom) / -rays[:, 2])
    over = np.flatnonzero(np.hypot(centre[0] + s * rays[:, 0] - cx, centre[1] + s * rays[:, 1] - cy) < a)
    on_boulder = np.zeros(len(hits), bool)
    for bx, by, _, ba in t.boulders:
        on_boulder |= np.hypot(hits[:, 0] - bx, hits[:, 1] - by) < ba
    boulder = np.flatnonzero(on_boulder)[::8]
    for chosen in (over, boulder):
        brute = _first_hits(t, centre, rays[chosen], top, bottom)
        assert np.isfinite(brute).all()
        worst = int(np.argmax(np.abs(brute - ranges[chosen])))
        assert abs(brute[worst] - ranges[chosen][worst]) < 1e-3, (chosen[worst], brute[worst], ranges[chosen][worst])
    # Among them the chimney's walls (steeper than 60°) and its top.
    p = hits[over]
    n = t.normal(p[:, 0], p[:, 1])
    r = np.hypot(p[:, 0] - cx, p[:, 1] - cy)
    assert ((n[:, 2] < 0.5) & (r < a)).sum() > 1000 and (r < a - 0.25).sum() > 50 and len(boulder) > 50


def test_relief_features_placed_recorded_and_rebuilt(tmp_path):
    paths = make_survey(tmp_path, SynthOptions(**FEATURES))
    t, pose = paths["scene"].terrain, paths["pose"]
    meta = json.loads((tmp_path / "synth.json").read_text())
    assert meta["relief_features"] == ["boulders", "chimney"]
    assert meta["terrain"]["chimney"] == list(t.chimney) and meta["terrain"]["boulders"] == [list(b) for b in
                                                                                          t.boulders]
    # The chimney: 2 m tall (2 x relief, at least 2), 0.7-1 m across, off the scarp's line, near the centre.
    cx, cy, height, a, wall = t.chimney
    assert height == 2.0 and 0.35 <= a <= 0.5 and wall == 0.25
    d = (cx - t.centre[0]) * -math.sin(t.angle) + (cy - t.centre[1]) * math.cos(t.angle)
    assert abs(d) > 3 * t.width + a - 1e-9 and math.hypot(cx - t.centre[0], cy - t.centre[1]) < 3.0
    # 6-12 boulders 0.3-0.8 m tall, 0.5-1.5 m across, apart, over the survey.
    b = np.array(t.boulders)
    assert 6 <= len(b) <= 12 and b[:, 2].min() >= 0.3 and b[:, 2].max() <= 0.8
    assert b[:, 3].min() >= 0.25 and b[:, 3].max() <= 0.75
    gap = np.hypot(b[:, None, 0] - b[None, :, 0], b[:, None, 1] - b[None, :, 1]) - b[:, None, 3] - b[None, :, 3]
    assert gap[~np.eye(len(b), dtype=bool)].min() > 0
    assert (np.hypot(b[:, 0] - cx, b[:, 1] - cy) > b[:, 3] + a).all()
    pad = 0.3 * 4.0
    assert b[:, 0].min() >= pose["x"].min() - pad and b[:, 0].max() <= pose["x"].max() + pad
    assert b[:, 1].min() >= pose["y"].min() - pad and b[:, 1].max() <= pose["y"].max() + pad
    # load_scene rebuilds the same heights from synth.json, features included.
    rng = np.random.default_rng(7)
    x = np.concatenate([b[:, 0] + rng.uniform(-0.5, 0.5, len(b)), [cx, cx + 0.3], rng.uniform(cx - 4, cx + 4, 50)])
    y = np.concatenate([b[:, 1] + rng.uniform(-0.5, 0.5, len(b)), [cy, cy], rng.uniform(cy - 4, cy + 4, 50)])
    np.testing.assert_array_equal(load_scene(tmp_path).terrain.height(x, y), t.height(x, y))
    # The survey area still averages 0: as the same survey's without features does (finely sampled).
    margin = 0.6 * 4.0 + 2.0
    gx, gy = np.meshgrid(np.arange(pose["x"].min() - margin, pose["x"].max() + margin, 0.02),
                         np.arange(pose["y"].min() - margin, pose["y"].max() + margin, 0.02))
    plain = build_scene(SynthOptions(**{**FEATURES, "relief_features": ()}), paths["seafloor"],
                        (pose["x"], pose["y"])).terrain
    assert not plain.has_features and plain.offset != t.offset
    mean = float(t.height(gx, gy).mean())
    assert mean == pytest.approx(float(plain.height(gx, gy).mean()), abs=2e-3) and abs(mean) < 0.03


def test_chimney_is_in_the_dem(tmp_path):
    make_survey(tmp_path, SynthOptions(**{**FEATURES, "frames": 4}, albedo_cell=0.02))
    t = load_scene(tmp_path).terrain
    cx, cy, height, a, wall = t.chimney
    with rasterio.open(tmp_path / "dem.tif") as src:
        dem = src.read(1).astype(np.float64)
        row, col = src.index(cx, cy)
        x, y = src.xy(row, col)
        rows, cols = np.mgrid[0:src.height, 0:src.width]
        px, py = rasterio.transform.xy(src.transform, rows.ravel(), cols.ravel())
    r = np.hypot(np.reshape(px, rows.shape) - cx, np.reshape(py, rows.shape) - cy)
    # The cell nearest the axis is on the flat top: the ground there plus the chimney's height.
    assert math.hypot(x - cx, y - cy) < a - wall
    ground = Terrain(t.hills, t.relief, t.centre, t.angle, t.width, t.offset).height(x, y)
    assert dem[row, col] == pytest.approx(ground + height - 1700.0, abs=0.01)
    # The top stands the chimney's height above the ring of seafloor around it (hills: a few cm).
    ring = float(np.median(dem[(r > a + 0.05) & (r < a + 0.3)]))
    assert dem[r < a - wall].max() - ring == pytest.approx(height, abs=0.1)


def test_relief_features_are_refused_without_relief_or_unknown(tmp_path):
    base = dict(frames=2, width=32, height=24, texture_size=256)
    for bad in [dict(relief_features=("chimney",)), dict(relief=0.5, relief_features=("chimney", "reef"))]:
        with pytest.raises(OptionError, match="^`relief_features`:"):
            make_survey(tmp_path / "s", SynthOptions(**base, **bad))
        assert not list((tmp_path / "s").glob("images/*")), "frames written before the options were checked"
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "t"), "--frames", "2", "--size", "32", "24",
                                   "--relief-feature", "chimney", "--texture-size", "256", "-q"])
    assert res.exit_code != 0 and "--relief-feature" in res.output and "--relief" in res.output, res.output
    choices = next(p for p in cli.commands["synth"].params if p.name == "relief_features").type.choices
    assert tuple(choices) == RELIEF_FEATURES
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "u"), "--frames", "2", "--size", "32", "24",
                                   "--relief", "0.5", "--relief-feature", "boulders", "--relief-feature", "chimney",
                                   "--texture-size", "256", "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "u/synth.json").read_text())["relief_features"] == ["boulders", "chimney"]


def test_chimney_under_the_track_between_frames_is_refused(tmp_path):
    # At 1.8 m the frames clear the seafloor by 1.2 m, but the track passes over the 2 m chimney between two.
    opts = SynthOptions(frames=40, width=32, height=24, altitude=1.8, altitude_wobble=0.0, relief=1.0, spacing=1.6,
                        line_spacing=0.7, frames_per_line=5, texture_size=256, relief_features=("chimney",),
                        relief_seed=0)
    pose = lawnmower(opts, np.random.default_rng(opts.seed))
    # The hills are placed from the seafloor texture's origin, as make_survey places it.
    seafloor = Seafloor(make_texture(64, 0), 0.05, (opts.origin[0] - 50.0, opts.origin[1] + 50.0))
    scene = build_scene(opts, seafloor, (pose["x"], pose["y"]))
    assert (pose["altitude"] - scene.terrain.height(pose["x"], pose["y"])).min() > 1.0
    with pytest.raises(OptionError, match="^`relief`: .*chimney.*raise altitude"):
        make_survey(tmp_path, opts)
    make_survey(tmp_path, replace(opts, altitude=3.0, truth=False))  # higher up it flies over


# Every file of a tiny relief survey (lamps, basalt, DVL), as rendered before relief features existed.
def test_relief_survey_without_features_is_unchanged(tmp_path):
    make_survey(tmp_path, SynthOptions(frames=4, width=48, height=32, altitude=4.0, relief=1.0, attitude_deg=3.0,
                                       lamps=((0.3, -0.4, 0.0),), seabed="basalt", texture_size=256,
                                       altimeter="dvl"))
    assert _digest(tmp_path) == "1cb9a726871deea45b5acd2115b4d1197e627801bb1ab0546895241e6cb84855"
    meta = json.loads((tmp_path / "synth.json").read_text())
    assert "relief_features" not in meta and set(meta["terrain"]) == {"centre", "angle", "width", "offset"}
    # Features change the terrain only over their discs: elsewhere the heights are those without them.
    t = _featured_terrain()
    plain = _flat_terrain(0.3)
    x, y = np.random.default_rng(3).uniform(-5, 5, (2, 400))
    far = (np.hypot(x - 2.0, y - 1.0) > 0.5) & (np.hypot(x + 1.0, y - 0.5) > 0.45)
    assert far.sum() > 300
    np.testing.assert_array_equal(t.height(x[far], y[far]), plain.height(x[far], y[far]))
    np.testing.assert_array_equal(t.normal(x[far], y[far]), plain.normal(x[far], y[far]))
def test_albedo_and_dem_are_georeferenced(tmp_path):
    opts = SynthOptions(frames=6, width=64, height=48, altitude=4.0, relief=1.0, altitude_wobble=0.0,
                        texture_size=256, albedo_cell=0.02)
    paths = make_survey(tmp_path, opts)
    meta = json.loads((tmp_path / "synth.json").read_text())
    tex = paths["seafloor"].texture
    ox, oy = meta["texture_origin"]
    cell = meta["texture_cell"]
    with rasterio.open(tmp_path / "albedo.tif") as src:
        assert src.crs.to_epsg() == 32625 and src.dtypes[0] == "float32" and src.count == 1
        assert np.isnan(src.nodata)
        a = src.read(1)
        rows, cols = np.random.default_rng(1).integers(0, a.shape[0], 50), np.random.default_rng(2).integers(
            0, a.shape[1], 50)
        x, y = rasterio.transform.xy(src.transform, rows, cols)
    expected = ndimage.map_coordinates(tex, [(oy - np.array(y)) / cell - 0.5, (np.array(x) - ox) / cell - 0.5],
                                       order=1, mode="grid-wrap")
    np.testing.assert_allclose(a[rows, cols], expected, atol=0.01)
    # dem.tif is elevation in the sea-surface datum: the terrain's height minus the mean plane's depth.
    with rasterio.open(tmp_path / "dem.tif") as src:
        assert src.crs.to_epsg() == 32625 and src.dtypes[0] == "float32"
        assert src.tags()["LSGIS_DEM_CONVENTION"] == "elevation" and src.tags()["LSGIS_VERTICAL_UNITS"] == "metre"
        assert src.units == ("m",)
        dem = src.read(1)
        rows, cols = np.random.default_rng(3).integers(0, dem.shape[0], 50), np.random.default_rng(4).integers(
            0, dem.shape[1], 50)
        x, y = rasterio.transform.xy(src.transform, rows, cols)
    expected = paths["scene"].height(np.array(x), np.array(y)) - 1700.0
    np.testing.assert_allclose(dem[rows, cols], expected, atol=2e-4)  # float32 at -1700 m: 1.2e-4 m spacing
    assert abs(float(dem.mean()) + 1700.0) < 0.1 and np.ptp(dem) > 0.9
    # Under the vehicle: dem.tif + the navigation's altitude = minus its depth = its height - 1700 m.
    nav = np.loadtxt(tmp_path / "navigation.txt", skiprows=1, usecols=(1, 2, 3, 7))
    assert (tmp_path / "navigation.txt").read_text().splitlines()[0].split()[-1] == "Depth"
    with rasterio.open(tmp_path / "dem.tif") as src:
        z = np.array([v[0] for v in src.sample(nav[:, :2])])
    np.testing.assert_allclose(nav[:, 3], 1700.0 - 4.0, atol=1e-4)  # no wobble: the height is 4 m
    assert np.abs(z + nav[:, 2] + nav[:, 3]).max() < 0.02


def _march(terrain, origin, direction, step=2e-4, length=10.0):
    """Range to the first sample at or under the terrain along a ray (map axes), by brute force."""
    s = np.arange(0.0, length, step)
    p = np.asarray(origin, float) + s[:, None] * direction
    first = int(np.argmax(p[:, 2] <= terrain.height(p[:, 0], p[:, 1])))
    assert first > 0
    return s[first]


def _dvl_beams_map(heading, pitch, roll):
    """The four DVL beams in map axes (east, north, up), by hand: 30° off the body's down axis, SciPy attitude."""
    az = np.radians([45.0, 135.0, 225.0, 315.0])
    body = np.column_stack([0.5 * np.cos(az), 0.5 * np.sin(az), np.full(4, math.sqrt(3) / 2)])  # fwd, stbd, down
    ned = body @ Rotation.from_euler("ZYX", [heading, pitch, roll]).as_matrix().T
    return np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2]])


def test_beam_directions_are_the_body_beams_turned_by_the_attitude():
    rng = np.random.default_rng(5)
    h, p, r = rng.uniform(0, 2 * math.pi, 7), rng.uniform(-0.3, 0.3, 7), rng.uniform(-0.3, 0.3, 7)
    dvl = beam_directions("dvl", h, p, r)
    assert dvl.shape == (7, 4, 3)
    for k in range(7):
        east, north, up = _dvl_beams_map(h[k], p[k], r[k]).T
        np.testing.assert_allclose(dvl[k], np.column_stack([north, east, -up]), atol=1e-12)
    # Level: every beam 30° from the vertical; the vertical altimeter points down whatever the attitude.
    np.testing.assert_allclose(beam_directions("dvl", 1.0, 0.0, 0.0)[0, :, 2], math.cos(math.radians(30)))
    np.testing.assert_allclose(beam_directions("vertical", h, p, r), np.tile([0.0, 0.0, 1.0], (7, 1, 1)),
                               atol=1e-15)
    assert DVL_BEAM_ANGLE_DEG == 30.0 and DVL_BEAMS == (45.0, 135.0, 225.0, 315.0)
    assert set(ALTIMETERS) == {"vertical", "dvl"}
    with pytest.raises(OptionError, match="^`altimeter`:"):
        beam_directions("sonar", h, p, r)


def test_dvl_reads_the_vertical_range_over_flat_level_ground_and_hand_trig_when_tilted():
    terrain = _flat_terrain(0.3)
    n = 5
    pose = dict(x=np.linspace(0, 8, n), y=np.linspace(-3, 3, n), height=np.linspace(3.0, 5.0, n),
                heading=np.linspace(0, 5, n), pitch=np.zeros(n), roll=np.zeros(n))
    vertical = altimeter_altitude(terrain, pose, "vertical")
    np.testing.assert_allclose(vertical, pose["height"] - 0.3, atol=1e-12)
    np.testing.assert_allclose(altimeter_altitude(terrain, pose, "dvl"), vertical, atol=1e-6)
    # Tilted over the plane z = 0.3: each slant range is the height above it over the beam's down component.
    pose.update(pitch=np.full(n, 0.1), roll=np.full(n, -0.15))
    expected = []
    for k in range(n):
        up = _dvl_beams_map(pose["heading"][k], 0.1, -0.15)[:, 2]
        expected.append(np.mean((pose["height"][k] - 0.3) / -up) * math.sqrt(3) / 2)
    dvl = altimeter_altitude(terrain, pose, "dvl")
    np.testing.assert_allclose(dvl, expected, atol=1e-6)
    assert np.all(dvl > vertical + 0.01)  # a tilted DVL reads long over flat ground
    assert altitude_reading("dvl", [[2.0, 2.0, 2.0, 2.0]])[0] == pytest.approx(math.sqrt(3))


def test_dvl_altitude_over_the_scarp_matches_a_brute_force_march_along_each_beam(tmp_path):
    opts = SynthOptions(frames=24, width=48, height=32, altitude=4.0, relief=1.0, attitude_deg=3.0, crab_deg=5.0,
                        texture_size=256, altimeter="dvl")
    paths = make_survey(tmp_path, opts)
    terrain, pose = paths["scene"].terrain, paths["pose"]
    nav = np.loadtxt(tmp_path / "navigation.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6, 7))
    vertical = pose["height"] - terrain.height(pose["x"], pose["y"])
    differs = np.flatnonzero(np.abs(nav[:, 2] - vertical) > 0.02)
    assert len(differs) >= 3, "no frame where the DVL and the vertical range differ: the test would not test"
    # The frames that differ most (the beams straddle the scarp), and a few others.
    for k in sorted(set(differs[:6]) | {0, 11}):
        beams = _dvl_beams_map(*nav[k, 3:6])
        ranges = [_march(terrain, (nav[k, 0], nav[k, 1], pose["height"][k]), b) for b in beams]
        assert nav[k, 2] == pytest.approx(np.mean(ranges) * math.sqrt(3) / 2, abs=5e-4), k
    # The depth column is the same whatever the altimeter.
    np.testing.assert_allclose(nav[:, 6], 1700.0 - pose["height"], atol=1e-4)


def test_depth_noise_changes_only_the_recorded_depth(tmp_path):
    base = dict(frames=40, width=32, height=24, altitude=4.0, relief=0.5, texture_size=256, fix_every=5,
                seafloor_depth=800.0)
    clean = make_survey(tmp_path / "clean", SynthOptions(**base))
    noisy = make_survey(tmp_path / "noisy", SynthOptions(depth_noise=0.05, **base))
    assert not (tmp_path / "clean/navigation_true.txt").exists()
    rec = np.loadtxt(tmp_path / "noisy/navigation.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6, 7))
    true = np.loadtxt(tmp_path / "noisy/navigation_true.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6, 7))
    exact = np.loadtxt(tmp_path / "clean/navigation.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6, 7))
    np.testing.assert_array_equal(true, exact)
    np.testing.assert_array_equal(rec[:, :6], exact[:, :6])
    np.testing.assert_allclose(exact[:, 6], 800.0 - clean["pose"]["height"], atol=1e-4)
    error = rec[:, 6] - exact[:, 6]
    assert 0.03 < error.std() < 0.07 and abs(error.mean()) < 0.03
    for name in ["fixes.txt", *(f"images/frame_{k:05d}.png" for k in range(40))]:
        assert (tmp_path / "noisy" / name).read_bytes() == (tmp_path / "clean" / name).read_bytes(), name
    meta = json.loads((tmp_path / "noisy/synth.json").read_text())
    assert (meta["seafloor_depth"], meta["depth_noise"], meta["altimeter"]) == (800.0, 0.05, "vertical")
    assert noisy["navigation_true"] == tmp_path / "noisy/navigation_true.txt"
    # read back by its header word: a depth, not a time
    back = read_navigation(noisy["navigation"])
    assert back.time is None and back.depth is not None
    np.testing.assert_allclose(back.depth, rec[:, 6], atol=1e-9)


def test_relief_options_are_refused_without_relief_and_out_of_range(tmp_path):
    flat = make_survey(tmp_path / "flat", SynthOptions(frames=2, width=32, height=24, texture_size=256, noise=1.0))
    assert "Depth" not in (flat["navigation"]).read_text().splitlines()[0]
    assert not set(json.loads((tmp_path / "flat/synth.json").read_text())) & {"seafloor_depth", "altimeter",
                                                                               "depth_noise"}
    base = dict(frames=2, width=32, height=24, texture_size=256)
    for bad, field in [(dict(altimeter="dvl"), "altimeter"), (dict(depth_noise=0.1), "depth_noise"),
                       (dict(seafloor_depth=100.0), "seafloor_depth"), (dict(relief=0.5, altimeter="usbl"),
                                                                        "altimeter"),
                       (dict(relief=0.5, depth_noise=-1.0), "depth_noise"),
                       (dict(relief=0.5, seafloor_depth=3.0), "seafloor_depth")]:
        with pytest.raises(OptionError, match=f"^`{field}`:"):
            make_survey(tmp_path / field, SynthOptions(**base, **bad))
        assert not list((tmp_path / field).glob("images/*")), "frames written before the options were checked"


def test_cli_relief_flags(tmp_path):
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "s"), "--frames", "3", "--size", "32", "24",
                                   "--relief", "0.5", "--altimeter", "dvl", "--depth-noise", "0.1",
                                   "--seafloor-depth", "500", "--texture-size", "256", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["frames"] == 3 and out["navigation_true"].endswith("navigation_true.txt") and "dem" in out
    meta = json.loads((tmp_path / "s/synth.json").read_text())
    assert (meta["seafloor_depth"], meta["depth_noise"], meta["altimeter"]) == (500.0, 0.1, "dvl")
    with rasterio.open(tmp_path / "s/dem.tif") as src:
        assert abs(float(np.nanmean(src.read(1))) + 500.0) < 0.1
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "t"), "--frames", "2", "--size", "32", "24",
                                   "--altimeter", "dvl", "--texture-size", "256", "-q"])
    assert res.exit_code != 0 and "--altimeter" in res.output and "--relief" in res.output, res.output
    choices = next(p for p in cli.commands["synth"].params if p.name == "altimeter").type.choices
    assert set(choices) == set(ALTIMETERS)


def test_relief_too_high_for_the_vehicle_is_refused(tmp_path):
    with pytest.raises(OptionError, match="relief"):
        make_survey(tmp_path, SynthOptions(frames=2, width=32, height=24, altitude=1.0, relief=3.0,
                                           texture_size=256))


@pytest.mark.parametrize("bad, field", [
    (dict(lamps=((0.0, 0.4),)), "lamps"), (dict(lamp_beam_deg=90.0), "lamp_beam_deg"),
    (dict(attenuation=(0.1, -0.1, 0.0)), "attenuation"), (dict(noise=-1.0), "noise"),
    (dict(sand=1.5), "sand"), (dict(exposure_target=0.0), "exposure_target"),
    (dict(jpeg_quality=85, bits=16), "jpeg_quality"), (dict(seabed="granite"), "seabed"),
])
def test_bad_realistic_options_name_the_field(tmp_path, bad, field):
    with pytest.raises(OptionError, match=f"^`{field}`:"):
        make_survey(tmp_path, SynthOptions(frames=2, width=32, height=24, texture_size=256, **bad))
    assert not list(tmp_path.glob("images/*")), "frames written before the options were checked"


def test_noise_has_the_documented_variance_and_jpeg_is_written(tmp_path):
    base = dict(frames=2, width=96, height=64, seabed="basalt", lamps=((0.0, 0.0, 0.0),), altitude=3.0,
                texture_size=256)
    clean = _frame(make_survey(tmp_path / "clean", SynthOptions(**base)))
    noisy = _frame(make_survey(tmp_path / "noisy", SynthOptions(noise=4.0, **base)))
    expected_var = (2.0 ** 2 + 0.75 * 16.0 * clean / 127.5).mean()
    assert np.var(noisy - clean) == pytest.approx(expected_var, rel=0.1)
    jpg = make_survey(tmp_path / "jpg", SynthOptions(jpeg_quality=85, **base))
    frame = jpg["dir"] / "images/frame_00000.jpg"
    assert frame.read_bytes()[:2] == b"\xff\xd8"
    assert "frame_00000.jpg" in (jpg["dir"] / "navigation.txt").read_text()


def test_sand_patches_have_less_texture_than_basalt(tmp_path):
    paths = make_survey(tmp_path, SynthOptions(frames=8, width=64, height=48, altitude=4.0, seabed="basalt",
                                               sand=0.4, texture_size=512, colour=True, albedo_cell=0.02))
    scene = paths["scene"]
    with rasterio.open(tmp_path / "albedo.tif") as src:
        a = src.read(2).astype(np.float64)
        cols, rows = np.meshgrid(np.arange(a.shape[1]), np.arange(a.shape[0]))
        x, y = rasterio.transform.xy(src.transform, rows.ravel(), cols.ravel())
    sand = scene.seabed.sand_weight(np.array(x), np.array(y)).reshape(a.shape)
    mean = ndimage.uniform_filter(a, 7)
    local_std = np.sqrt(np.clip(ndimage.uniform_filter(a * a, 7) - mean ** 2, 0, None))
    assert (sand > 0.99).mean() > 0.05 and (sand < 0.01).mean() > 0.05, "no sand or no rock in view"
    assert np.median(local_std[sand > 0.99]) < 0.3 * np.median(local_std[sand < 0.01])
    # Sand is brighter and yellower than basalt.
    red = rasterio.open(tmp_path / "albedo.tif").read(1)
    assert red[sand > 0.99].mean() > red[sand < 0.01].mean()
    # The whole texture period holds the requested fraction of sand.
    assert (scene.seabed.patches.texture > scene.seabed.threshold).mean() == pytest.approx(0.4, abs=0.01)
    assert load_scene(tmp_path).seabed.threshold == scene.seabed.threshold


def _cog(survey_dir, out):
    res = CliRunner().invoke(cli, ["cog", str(survey_dir / "navigation.txt"), "--camera",
                                   str(survey_dir / "camera.json"), "--crs", "EPSG:32625", "-o", str(out),
                                   "--blend", "nadir", "--no-correction", "-q"])
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.slow
def test_albedo_rms_and_seam_excess_see_the_lamps(tmp_path):
    """True navigation, nadir blend: only the lighting differs between the two mosaics."""
    from lsgis.core.coverage import survey_grid
    from lsgis.workflows import survey_from_files

    small = dict(frames=24, width=192, height=128, texture_size=1024)
    lit = make_survey(tmp_path / "lit", realistic_options(**small))
    uniform = make_survey(tmp_path / "uniform", realistic_options(
        lamps=(), attenuation=(0.0, 0.0, 0.0), backscatter=0.0, vignetting=0.0, auto_exposure=False, noise=0.0,
        jpeg_quality=None, **small))
    rms, seams = {}, {}
    for name, paths in (("lit", lit), ("uniform", uniform)):
        m, valid, transform = read_mosaic(_cog(paths["dir"], tmp_path / f"{name}.tif"))
        albedo = albedo_on_grid(paths["albedo"], transform, m.shape[2], m.shape[1])
        assert np.isfinite(albedo[:, valid]).mean() > 0.99
        rms[name] = albedo_rms(m, valid, albedo)
        _, survey = survey_from_files(paths["navigation"], "EPSG:32625", camera_path=paths["camera"])
        seams[name] = seam_excess(m, valid, albedo, mosaic_labels(survey, survey_grid(survey)))
    # Measured: lit 24.5 %, 6.9 DN; uniform 1.1 %, 0.1 DN.
    assert rms["uniform"] < 4.0 and abs(seams["uniform"]) < 1.0, (rms, seams)
    assert rms["lit"] > 5 * rms["uniform"] and rms["lit"] > 15.0, rms
    assert seams["lit"] > 3.0, seams


def test_cli_realistic_writes_jpeg_albedo_and_gains(tmp_path):
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "s"), "--realistic", "--frames", "4", "--size", "64",
                                   "48", "--relief", "0.5", "--noise", "1", "--texture-size", "256", "-q"])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "s/synth.json").read_text())
    assert meta["texture_size"] == 256 and meta["jpeg_quality"] == 85 and meta["relief"] == 0.5
    assert meta["noise"] == 1.0 and meta["frames"] == 4
    assert meta["lamps"] == [[0.3, -0.4, 0.0], [0.3, 0.4, 0.0]] and len(meta["exposure_gains"]) == 4
    assert (tmp_path / "s/albedo.tif").exists() and (tmp_path / "s/dem.tif").exists()
    assert not (tmp_path / "s/truth.tif").exists()
    assert len(list((tmp_path / "s/images").glob("*.jpg"))) == 4
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "t"), "--frames", "2", "--size", "32", "24",
                                   "--lamps", "0", "0.4", "0", "--lamps", "0", "-0.4", "0", "--texture-size", "256",
                                   "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "t/synth.json").read_text())["lamps"] == [[0, 0.4, 0], [0, -0.4, 0]]
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "u"), "--realistic", "--frames", "2", "--size", "32",
                                   "24", "--format", "png", "--texture-size", "256", "-q"])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "u/images").glob("*.png"))) == 2


# --- the quality measures on constructed arrays ---

def _seam_case(rng, step=0.0, noise=0.0, ramp=0.0):
    albedo = rng.uniform(0.2, 0.8, (1, 96, 128))
    labels = np.zeros((96, 128), np.int32)
    labels[:, 64:] = 3
    mosaic = 200 * albedo + rng.normal(0, noise, albedo.shape) if noise else 200 * albedo
    mosaic[:, :, 64:] += step
    mosaic = mosaic + ramp * np.arange(128)[None, None, :]
    return mosaic, np.ones((96, 128), bool), albedo, labels


def test_seam_excess_measures_a_known_step():
    rng = np.random.default_rng(0)
    assert seam_excess(*_seam_case(rng, step=5.0)) == pytest.approx(5.0, abs=0.3)
    assert abs(seam_excess(*_seam_case(rng, noise=3.0))) < 0.5
    assert abs(seam_excess(*_seam_case(rng, ramp=0.25))) < 0.5
    # Orientation: a frame inset in another has its seam on all four sides; signed from the
    # lower label to the higher, the +5 DN step counts on every side instead of cancelling.
    m, v, a, lab = _seam_case(rng)
    lab[:] = 0
    lab[32:64, 32:96] = 3
    m[:, 32:64, 32:96] += 5.0
    assert seam_excess(m, v, a, lab) == pytest.approx(5.0, abs=0.3)


def test_albedo_fit_and_rms():
    rng = np.random.default_rng(1)
    albedo = rng.uniform(0.1, 0.9, (3, 40, 50))
    valid = np.ones((40, 50), bool)
    valid[:5] = False
    mosaic = albedo * np.array([100.0, 150.0, 200.0])[:, None, None]
    mosaic[:, :5] = 9999  # invalid pixels are ignored
    np.testing.assert_allclose(albedo_fit(mosaic, valid, albedo), [100, 150, 200])
    assert albedo_rms(mosaic, valid, albedo) == pytest.approx(0.0, abs=1e-9)
    # A 10 % multiplicative fall-off across the image: rms of the residual after the best scale.
    fall = np.linspace(0.9, 1.1, 50)[None, None, :]
    m2 = albedo * 100 * fall
    s = albedo_fit(m2, valid, albedo)
    r = m2[:, 5:] - s[:, None, None] * albedo[:, 5:]
    expected = np.mean(100 * np.sqrt(np.mean(r ** 2, axis=(1, 2))) / np.mean(s[:, None, None] * albedo[:, 5:],
                                                                           axis=(1, 2)))
    assert albedo_rms(m2, valid, albedo) == pytest.approx(expected, rel=1e-9)
    assert 3.0 < albedo_rms(m2, valid, albedo) < 7.0


def test_mosaic_labels_and_albedo_on_grid(tmp_path):
    from lsgis.core.coverage import survey_grid
    from lsgis.workflows import survey_from_files

    paths = make_survey(tmp_path, SynthOptions(frames=6, width=64, height=48, altitude=3.0, spacing=0.8,
                                               line_spacing=1.2, seabed="basalt", texture_size=256))
    _, survey = survey_from_files(paths["navigation"], "EPSG:32625", camera_path=paths["camera"])
    grid = survey_grid(survey)
    labels = mosaic_labels(survey, grid)
    assert labels.shape == (grid.height, grid.width) and labels.dtype == np.int32
    assert set(np.unique(labels)) == {-1, 0, 1, 2, 3, 4, 5}
    m, valid, transform = read_mosaic(_cog(tmp_path, tmp_path / "m.tif"))
    assert transform == grid.transform
    np.testing.assert_array_equal(labels >= 0, valid)
    albedo = albedo_on_grid(paths["albedo"], transform, grid.width, grid.height)
    assert np.isfinite(albedo[:, valid]).all()
    # Outside albedo.tif's extent: NaN.
    far = albedo_on_grid(paths["albedo"], transform @ rasterio.Affine.translation(-1e5, 0), 8, 8)
    assert np.isnan(far).all()
    # Uniform light, no camera effects: the mosaic is the albedo to within interpolation.
    assert albedo_rms(m, valid, albedo) < 6.0
