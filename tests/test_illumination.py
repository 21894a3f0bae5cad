"""Illumination: CLAHE, vignetting from the median frame, per-frame gains, and seams.

The corrupted survey is a synthetic survey whose frames were multiplied by a
known gain each and a known radial vignetting, so every estimate has an
independent answer; seams are measured on nadir mosaics made through the
Compositor with :meth:`Illumination.apply` hooked into frame decoding.
"""

import itertools
import shutil

import cv2
import numpy as np
import pytest

import lsgis.mosaic.compositor as compositor
from lsgis.core.coverage import survey_grid
from lsgis.core.survey import prepare_survey
from lsgis.io.camera import read_camera
from lsgis.io.images import read_frame
from lsgis.io.navigation import read_navigation
from lsgis.mosaic.compositor import Compositor
from lsgis.mosaic.illumination import Illumination, area_average, estimate_gains, plan_illumination
from lsgis.testing.synth import SynthOptions, load_seafloor, make_survey

# `make test-fast` skips these: lamp models fitted to rendered surveys.
pytestmark = pytest.mark.slow

W, H = 192, 128


def radial_vignetting(width, height, strength=0.45):
    """1 at the centre, 1 - strength at the corners (quadratic in the radius)."""
    u = (np.arange(width) + 0.5 - width / 2) / (width / 2)
    v = (np.arange(height) + 0.5 - height / 2) / (height / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
    return (1.0 - strength * r2).astype(np.float32)


def load(d):
    nav = read_navigation(d / "navigation.txt")
    return prepare_survey(nav, read_camera(d / "camera.json"))


@pytest.fixture(scope="module")
def surveys(tmp_path_factory):
    """A clean survey and its copy with known per-frame gains and vignetting."""
    root = tmp_path_factory.mktemp("illum")
    clean = make_survey(root / "clean", SynthOptions(frames=40, width=W, height=H, altitude=4.0, spacing=0.9,
                                                     line_spacing=1.5, frames_per_line=10, seed=5))
    bad = root / "bad"
    (bad / "images").mkdir(parents=True)
    for name in ("navigation.txt", "camera.json", "synth.json"):
        shutil.copy(clean["dir"] / name, bad / name)
    rng = np.random.default_rng(7)
    gains = rng.uniform(0.55, 1.0, 40)
    vign = radial_vignetting(W, H)
    for k, p in enumerate(sorted((clean["dir"] / "images").iterdir())):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32)
        cv2.imwrite(str(bad / "images" / p.name), np.clip(np.rint(img * gains[k] * vign), 0, 255).astype(np.uint8))
    return {"clean": clean["dir"], "bad": bad, "gains": gains, "vign": vign}


def composite(monkeypatch, survey, grid, illumination=None, label=False):
    """The nadir mosaic as an array (NaN outside), frames corrected by ``illumination.apply``."""

    def _load(self, i):
        if label:  # each frame's pixels = its position + 1: the mosaic says who owns each pixel
            return np.full((H, W), i + 1, np.uint16)
        image = read_frame(self.survey.nav.paths[i], self.survey.camera)
        if illumination is not None:
            image = illumination.apply(image, i)
        return self.warper.undistort(image)

    monkeypatch.setattr(compositor._FrameCache, "_load", _load)
    out = np.full((grid.height, grid.width), np.nan)
    for window, data, mask, _labels in Compositor(survey, grid, "nadir", workers=2).tiles():
        sl = (slice(window.row_off, window.row_off + window.height),
              slice(window.col_off, window.col_off + window.width))
        out[sl] = np.where(mask > 0, data[0], np.nan)
    return out


def seam_steps(image, labels):
    """(mean |difference| across seams, mean |per-seam signed step|) in DN.

    Seam pixel pairs are 4-neighbours owned by different frames. The second
    number averages the signed difference along each seam (frame pair) first,
    so texture gradients cancel and only brightness steps remain.
    """
    diffs, keys = [], []
    for a, b, la, lb in ((image[:, :-1], image[:, 1:], labels[:, :-1], labels[:, 1:]),
                         (image[:-1], image[1:], labels[:-1], labels[1:])):
        m = np.isfinite(a) & np.isfinite(b) & np.isfinite(la) & np.isfinite(lb) & (la != lb)
        d = np.where(la[m] < lb[m], b[m] - a[m], a[m] - b[m])  # oriented low label -> high label
        diffs.append(d)
        keys.append(np.minimum(la[m], lb[m]) * 10000 + np.maximum(la[m], lb[m]))
    d, k = np.concatenate(diffs), np.concatenate(keys)
    _, inv = np.unique(k, return_inverse=True)
    count = np.bincount(inv)
    per_seam = np.bincount(inv, weights=d) / count
    return float(np.abs(d).mean()), float(np.average(np.abs(per_seam), weights=count))


def test_clahe_matches_opencv_and_keeps_dtype():
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(60, 10, (H, W)) + np.linspace(0, 80, W)[None], 0, 255).astype(np.uint8)
    got = Illumination(clahe=True).apply(img, 0)
    want = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(img)
    assert got.dtype == np.uint8 and np.array_equal(got, want)
    img16 = img.astype(np.uint16) * 257
    got16 = Illumination(clahe=True).apply(img16, 0)
    assert got16.dtype == np.uint16 and got16.std() > img16.std()
    rgb = np.stack([img, img // 2, img // 4], axis=-1)
    out = Illumination(clahe=True).apply(rgb, 0).astype(float)
    # Colour: one luminance equalisation, so the band ratios (hue) stay.
    bright = out[..., 0] > 40
    assert np.allclose(out[..., 1][bright] / out[..., 0][bright], 0.5, atol=0.05)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("bands", [1, 3])
def test_area_average_is_the_mean_of_what_each_cell_covers(dtype, bands):
    """Against block means of the image enlarged until every cell edge falls on a pixel edge
    (7 columns into 3 cells, 5 rows into 2), and against OpenCV's area resampling."""
    rng = np.random.default_rng(3)
    shape = (5, 7) if bands == 1 else (5, 7, 3)
    top = 255 if dtype == np.uint8 else 65535
    image = (rng.random(shape) * top).astype(dtype)
    fine = np.repeat(np.repeat(image.astype(np.float64), 2, axis=0), 3, axis=1)  # 10 x 21
    want = fine.reshape(2, 5, 3, 7, *shape[2:]).mean(axis=(1, 3))
    got = area_average(image, (3, 2))
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-6)
    frame = (rng.random((384, 576) + shape[2:]) * top).astype(dtype)
    np.testing.assert_allclose(area_average(frame, (28, 19)),
                               cv2.resize(frame.astype(np.float32), (28, 19), interpolation=cv2.INTER_AREA),
                               rtol=1e-5)


def test_inactive_illumination_is_identity():
    img = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    assert Illumination().apply(img, 3) is img


def test_estimate_gains_recovers_known_gains_up_to_scale():
    rng = np.random.default_rng(2)
    n, cells = 12, 400
    true = np.exp(rng.normal(0, 0.3, n))
    s = rng.uniform(20, 200, cells)
    point, frame, value = [], [], []
    for f in range(n):  # frame f sees a window of cells overlapping its neighbours
        c = np.arange(f * 25, f * 25 + 60) % cells
        point.append(c), frame.append(np.full(len(c), f)), value.append(true[f] * s[c] * rng.normal(1, 0.01, len(c)))
    g = estimate_gains(np.concatenate(point), np.concatenate(frame), np.concatenate(value), n)
    assert abs(np.log(g).mean()) < 1e-6  # the prior fixes the mean log-gain at 0
    err = np.log(g / true) - np.log(g / true).mean()
    assert np.abs(err).max() < 0.02, err


def test_vignetting_estimate_matches_known_falloff(surveys):
    illum = plan_illumination(load(surveys["bad"]), vignetting=True, workers=2)
    want = surveys["vign"] / surveys["vign"].mean()
    assert illum.flat.shape == (H, W) and abs(illum.flat.mean() - 1) < 0.01
    # The median of 40 frames of texture leaves a few per cent of noise, smoothed.
    assert np.abs(illum.flat / want - 1).max() < 0.08, np.abs(illum.flat / want - 1).max()


def test_gains_from_the_survey_match_known_gains(surveys):
    illum = plan_illumination(load(surveys["bad"]), gain=True, vignetting=True, workers=2)
    true = surveys["gains"]
    err = np.log(illum.gains / true)
    err -= err.mean()
    assert np.abs(err).max() < 0.05, np.abs(err).max()


def test_lamp_plan_decodes_each_frame_once_and_finds_the_known_gains(surveys, monkeypatch):
    """The lamp fit (flat field, veil, gains) reads each frame once, reduced as it is decoded."""
    import lsgis.mosaic.illumination as illumination

    reads = []
    real = illumination.read_frame
    monkeypatch.setattr(illumination, "read_frame", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    survey = load(surveys["bad"])
    illum = plan_illumination(survey, lamp=True, workers=2)
    assert sorted(reads) == sorted(survey.nav.paths)  # every frame, once
    err = np.log(np.asarray(illum.lamp.gains).reshape(len(survey), -1).mean(1) / surveys["gains"])
    err -= err.mean()
    # the vignetting is the lamp model's to take; what is left per frame is the known gain
    # (measured 0.060 max, 0.019 RMS, as when each estimate decoded the frames itself)
    assert np.abs(err).max() < 0.07 and np.sqrt(np.mean(err ** 2)) < 0.025, np.abs(err).max()


def test_seams_lose_their_brightness_steps(surveys, monkeypatch, capsys):
    clean, bad = load(surveys["clean"]), load(surveys["bad"])
    grid = survey_grid(clean)
    labels = composite(monkeypatch, clean, grid, label=True)
    mosaic_clean = composite(monkeypatch, clean, grid)
    mosaic_bad = composite(monkeypatch, bad, grid)
    illum = plan_illumination(bad, gain=True, vignetting=True, workers=2)
    mosaic_fixed = composite(monkeypatch, bad, grid, illum)
    steps = {name: seam_steps(m, labels) for name, m in
             (("clean", mosaic_clean), ("gained+vignetted", mosaic_bad), ("corrected", mosaic_fixed))}

    truth = load_seafloor(surveys["clean"]).sample(grid.transform, grid.width, grid.height) * 255.0
    def truth_error(m):  # relative RMS after the best global scale (gains are fixed up to one)
        ok = np.isfinite(m)
        a = (m[ok] * truth[ok]).sum() / (truth[ok] ** 2).sum()
        return float(np.sqrt(np.mean((m[ok] - a * truth[ok]) ** 2)) / np.mean(a * truth[ok]))
    errors = {name: truth_error(m) for name, m in (("clean", mosaic_clean), ("gained+vignetted", mosaic_bad),
                                                   ("corrected", mosaic_fixed))}
    with capsys.disabled():
        for name in steps:
            print(f"\n  seams {name:17s}: mean |diff| {steps[name][0]:6.2f} DN, per-seam |step| "
                  f"{steps[name][1]:6.2f} DN; vs truth rel. RMS {errors[name]:.3f}", end="")
    assert steps["gained+vignetted"][1] > 4 * steps["clean"][1] + 2
    assert steps["corrected"][1] < 0.35 * steps["gained+vignetted"][1]
    assert steps["corrected"][1] < 2 * steps["clean"][1] + 1.0
    assert steps["corrected"][0] < steps["gained+vignetted"][0]
    assert errors["corrected"] < 0.6 * errors["gained+vignetted"]


def test_unreadable_frame_raises_or_is_ignored(surveys, tmp_path):
    d = tmp_path / "s"
    shutil.copytree(surveys["bad"], d)
    survey = load(d)
    (d / survey.nav.images[3]).write_bytes(b"not a png")
    from lsgis.errors import ImageError

    with pytest.raises(ImageError, match="frame_00003"):
        plan_illumination(survey, gain=True, workers=2)
    illum = plan_illumination(survey, gain=True, skip_bad_frames=True, workers=2)
    assert np.all(np.isfinite(illum.gains)) and len(illum.gains) == len(survey)


# --- The lamp correction's joint fit (fit_lamp) against a realistic survey's own light -------------------


@pytest.fixture(scope="module")
def lamp_lit(tmp_path_factory):
    """A realistic lamp-lit survey (lamps, red-eating water, backscatter, auto-exposure, noise, JPEG)."""
    from lsgis.testing.synth import realistic_options

    paths = make_survey(tmp_path_factory.mktemp("lamp"), realistic_options(frames=60, width=W, height=H, seed=11))
    return paths, load(paths["dir"])


def true_light(paths, k):
    """Frame ``k``'s true flat field and veil in DN (rows, cols, 3): the renderer's own, with the albedo
    set to 1 and to 0 (the frame is ``flat * albedo + veil`` before noise and JPEG)."""
    from lsgis.testing.synth import render_radiance

    scene, pose, gain = paths["scene"], paths["pose"], paths["gains"][k] * 255.0
    camera = load(paths["dir"]).camera
    try:
        scene.seabed.albedo = lambda x, y: np.ones(np.shape(x) + (3,))
        lit = render_radiance(scene, camera, pose, k)
        scene.seabed.albedo = lambda x, y: np.zeros(np.shape(x) + (3,))
        veil = render_radiance(scene, camera, pose, k)
    finally:
        del scene.seabed.albedo
    return (lit - veil) * gain, veil * gain


def test_fit_lamp_recovers_the_synthetic_flat_field_and_veil(lamp_lit):
    """Corrected with the fitted model, the renderer's own light on a uniform grey seafloor is uniform, and
    twice the albedo gives twice the value (the additive veil is gone): checked on the true light of
    five frames, not on the samples the model was fitted to."""
    from lsgis.mosaic.illumination import fit_lamp, overlap_samples

    paths, survey = lamp_lit
    samples = overlap_samples(survey, workers=2, per_channel=True, positions=True)
    fits = {veil: fit_lamp(*samples, survey.centres[:, 2], survey.camera.size, veil=veil) for veil in (None, False)}
    light = [(k, *true_light(paths, k)) for k in (3, 17, 31, 45, 58)]
    measured = {}
    for veil, lamp in fits.items():
        grey = np.stack([lamp.correct((flat * 0.3 + v).astype(np.float32), k) for k, flat, v in light])
        dark = np.stack([lamp.correct((flat * 0.15 + v).astype(np.float32), k) for k, flat, v in light])
        measured[veil] = (grey.std((0, 1, 2)) / grey.mean((0, 1, 2)), grey.mean((0, 1, 2)) / dark.mean((0, 1, 2)))
    spread, ratio = measured[None]
    # Measured: spread 7.5 / 4.2 / 3.0 % (R / G / B), ratio 2.06 / 2.22 / 2.34; without a veil the
    # ratio is 1.26 / 1.63 / 1.66 (the veil left in), as with the median frame's flat field.
    assert np.all(spread < 0.10), spread
    assert np.all((ratio > 1.8) & (ratio < 2.6)), ratio
    assert np.all(measured[False][1] < 1.7), measured[False]


def chain_samples(gains, noise, seed=0):
    """Overlap samples of frames along one line that no other line overlaps (LUSTRE'96's layout):
    frame ``i`` sees map cells ``3 i ... 3 i + 9`` of 10 rows, evenly lit, at exposure ``gains[i]``,
    with multiplicative noise ``noise`` (what sampling a textured frame adds)."""
    rng = np.random.default_rng(seed)
    n = len(gains)
    albedo = rng.uniform(50, 200, (10, 3 * n + 10))
    point, frame, value, u, v = [], [], [], [], []
    for i, g in enumerate(gains):
        rows, cols = np.meshgrid(np.arange(10), np.arange(3 * i, 3 * i + 10), indexing="ij")
        point.append((rows * albedo.shape[1] + cols).ravel())
        frame.append(np.full(rows.size, i))
        value.append(g * albedo[rows, cols].ravel() * (1 + noise * rng.standard_normal(rows.size)))
        u.append(((cols - 3 * i).ravel() + 0.5) * 19.2), v.append((rows.ravel() + 0.5) * 12.8)
    return [np.concatenate(a) for a in (point, frame, value, u, v)]


@pytest.mark.parametrize("varying", [True, False])
def test_fit_lamp_gains_hold_along_a_line_the_light_subset_misses(monkeypatch, varying):
    """The light is fitted on a subset of the map cells (here 12 of 910): most frames have none of
    them, and their gains must still come from their overlaps. Known exposure (a slow swing of
    +-30 %) is recovered up to the survey's scale; evenly lit frames keep one gain (their per-frame
    gains would fit the noise, which adds up along the line)."""
    import lsgis.mosaic.illumination as illumination

    monkeypatch.setattr(illumination, "FIT_CELLS", 12)
    n = 90
    truth = 1 + 0.3 * np.sin(np.arange(n) / 6.0) if varying else np.ones(n)
    point, frame, value, u, v = chain_samples(truth, noise=0.01 if varying else 0.02)
    lamp = illumination.fit_lamp(point, frame, value, u, v, np.full(n, 8.0), (192, 128))
    ratio = lamp.gains[:, 0] / truth
    if varying:
        # The pairs' noise adds up along the line: 1 % a sample over 70 shared cells, ~0.2 % a pair,
        # ~2 % over 90 frames. Measured: 2.4 % end to end (before this test: ratios 0.22 to 48.7).
        assert ratio.max() / ratio.min() < 1.05, ratio
    else:
        assert np.ptp(lamp.gains) == 0.0, lamp.gains[:, 0]


def test_luma_guided_chroma_restores_a_dim_channels_detail(tmp_path):
    """A dim red channel (as under water) through JPEG 4:2:0 gets the luminance's detail; luma-guided
    chroma gives it back its own, in proportion."""
    from lsgis.io.images import jpeg_chroma_subsampled
    from lsgis.mosaic.illumination import luma_guided_chroma

    rng = np.random.default_rng(3)
    d = cv2.GaussianBlur(rng.standard_normal((128, 192)).astype(np.float32), (0, 0), 1.2)
    d /= d.std()
    truth = np.stack([c * (1 + 0.25 * d) for c in (30.0, 120.0, 140.0)], axis=-1)
    path = tmp_path / "f.jpg"
    bgr = np.clip(np.rint(truth[..., ::-1]), 0, 255).astype(np.uint8)
    cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert jpeg_chroma_subsampled(path)
    cv2.imwrite(str(tmp_path / "g.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 85,
                                              cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    assert not jpeg_chroma_subsampled(tmp_path / "g.jpg")
    decoded = read_frame(path).astype(np.float32)
    fixed = luma_guided_chroma(decoded)
    before = np.sqrt(np.mean((decoded - truth) ** 2, (0, 1)))
    after = np.sqrt(np.mean((fixed - truth) ** 2, (0, 1)))
    assert before[0] > 0.1 * 30.0  # JPEG leaves red more than 10 % wrong
    assert after[0] < 0.5 * before[0], (before, after)
    assert np.all(after[1:] <= before[1:] * 1.1), (before, after)


def test_lamp_correction_in_opencv_matches_the_float_formula(lamp_lit):
    """:meth:`Illumination.apply` computes the lamp correction as ``frame * scale - offset`` in two OpenCV
    passes (:meth:`LampModel.affine`); it must give what :meth:`LampModel.correct`'s formula
    ``(frame / gain - veil) / flat``, rounded and clipped, gives: on colour frames, on grey ones, and
    with a frame's light so strong that pixels saturate."""
    import dataclasses

    from lsgis.mosaic.illumination import fit_lamp, overlap_samples

    paths, survey = lamp_lit
    samples = overlap_samples(survey, workers=2, per_channel=True, positions=True)
    # chroma 0: the luma-guided chroma of JPEG frames is not affine (apply takes the float path there)
    lamp = dataclasses.replace(fit_lamp(*samples, survey.centres[:, 2], survey.camera.size), chroma=0.0)
    assert lamp.affine(0, (H, W, 3)) is not None and np.abs(lamp.veils).max() > 0
    unveiled = dataclasses.replace(lamp, veils=np.zeros_like(lamp.veils))  # a fit that kept no veil: one pass
    assert unveiled.affine(0, (H, W, 3))[1] is None
    # a fit that kept neither the flat field's shape nor a veil: one factor per band, a lookup table
    coefs = lamp.coefs.copy()
    coefs[:, 1:, :] = 0.0
    uniform = dataclasses.replace(unveiled, coefs=coefs)
    assert lamp.uniform_scale(0, (H, W, 3)) is None and uniform.uniform_scale(0, (H, W, 3)).shape == (3,)
    identity = dataclasses.replace(uniform, coefs=np.ones_like(coefs) * (np.arange(8) == 0)[None, :, None],
                                   gains=np.ones_like(lamp.gains))
    frame0 = read_frame(survey.nav.paths[0])
    assert Illumination(lamp=identity).apply(frame0, 0) is frame0  # nothing to correct: not even a copy
    worst, differ = 0, []
    for k in (0, 9, 30, 59):
        rgb = read_frame(survey.nav.paths[k])
        for image, model in itertools.product(
                (rgb, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), np.clip(rgb.astype(int) * 3, 0, 255).astype(np.uint8)),
                (lamp, unveiled, uniform)):
            want = np.clip(np.rint(model.correct(image.astype(np.float32), k)), 0, 255)
            got = Illumination(lamp=model).apply(image, k)
            assert got.dtype == np.uint8 and got.shape == image.shape
            worst = max(worst, int(np.abs(got - want).max()))
            differ.append(float((got != want).mean()))
    # The fast path interpolates the surfaces' ratios, the formula divides interpolated surfaces:
    # measured 1 DN at most, on 1.3 % of the pixels at most.
    assert worst <= 1 and max(differ) < 0.02, (worst, max(differ))
