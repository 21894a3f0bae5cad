"""Illumination: CLAHE, vignetting from the median frame, per-frame gains, and seams.

The corrupted survey is a synthetic survey whose frames were multiplied by a
known gain each and a known radial vignetting, so every estimate has an
independent answer; seams are measured on nadir mosaics made through the
Compositor with :meth:`Illumination.apply` hooked into frame decoding.
"""

import shutil

import cv2
import numpy as np
import pytest

import lsgis.mosaic as mosaic
from lsgis.illumination import Illumination, estimate_gains, plan_illumination
from lsgis.images import read_frame
from lsgis.mosaic import Compositor, survey_grid
from lsgis.navigation import read_navigation
from lsgis.camera import read_camera
from lsgis.survey import prepare_survey
from lsgis.synth import SynthOptions, load_seafloor, make_survey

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

    monkeypatch.setattr(mosaic._FrameCache, "_load", _load)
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
    """The lamp fall-off and the gains read one shared, reduced decode of the survey."""
    import lsgis.illumination as illumination

    reads = []
    real = illumination.read_frame
    monkeypatch.setattr(illumination, "read_frame", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    survey = load(surveys["bad"])
    illum = plan_illumination(survey, lamp=True, workers=2)
    assert sorted(reads) == sorted(survey.nav.paths)  # every frame, once
    err = np.log(np.asarray(illum.gains).reshape(len(survey), -1).mean(1) / surveys["gains"])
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
