"""Realistic synthetic surveys (lamps, water, camera, seabed, relief) and the quality measures.

Every expectation is computed here independently of the renderer: by hand
(ray-plane intersections, 1/r² and exp laws), by brute force (rays sampled
in sub-millimetre steps), or with SciPy's interpolation instead of OpenCV's.
"""

import hashlib
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from scipy import ndimage

from lsgis.cli.main import cli
from lsgis.errors import OptionError
from lsgis.testing.quality import albedo_fit, albedo_on_grid, albedo_rms, mosaic_labels, read_mosaic, seam_excess
from lsgis.testing.scene import Layer, Terrain
from lsgis.testing.synth import (
    Scene,
    Seafloor,
    SynthOptions,
    build_scene,
    frame_rays,
    is_realistic,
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
    # dem.tif under the vehicle + the navigation's altitude = the vehicle's height above the mean plane.
    nav = np.loadtxt(tmp_path / "navigation.txt", skiprows=1, usecols=(1, 2, 3))
    with rasterio.open(tmp_path / "dem.tif") as src:
        z = np.array([v[0] for v in src.sample(nav[:, :2])])
        dem = src.read(1)
    assert np.abs(z + nav[:, 2] - 4.0).max() < 0.02
    assert abs(float(dem.mean())) < 0.1 and np.ptp(dem) > 0.9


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
