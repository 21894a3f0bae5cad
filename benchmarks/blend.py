"""Imagery benchmark: seams and albedo error of every blend and illumination setting, beside OpenCV's blenders.

    .venv/bin/python benchmarks/blend.py                      # ~250 frames x flat / 0.3 m / 1 m relief
    .venv/bin/python benchmarks/blend.py --frames 120 --reliefs 0 0.3 --lustre-frames 1000
    .venv/bin/python benchmarks/blend.py --frames 0 --lustre-frames 600 --repeats 3   # the cost alone
    .venv/bin/python benchmarks/run.py --section imagery      # the same, as a section of the report

On realistic lamp-lit surveys (``lsgis.testing.synth.realistic_options``: lamps,
water, vignetting, auto-exposure, noise, JPEG, relief), each setting's
mosaic is measured against the true albedo with :mod:`lsgis.testing.quality`
(seam excess, DN; RMS, % of the mean). OpenCV's ``cv2.detail`` blenders get
the same warped frames (lsgis's warp, one frame on its footprint's window)
with lsgis's nadir seams, or with their own gain compensator and graph-cut
seams. Every run is in this one process, timed with ``time.perf_counter``.
The LUSTRE-scale cost compares ``lsgis cog`` (new default) with
``lsgis cog --blend nadir --no-correction`` on the same frames in the same run.
Crops of a seam and of a scarp for each setting go to ``docs/img/``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATA = HERE / "data"
IMG = ROOT / "docs" / "img"
RESULTS = HERE / "results-imagery-latest.md"
#: The report of a run without the quality part (``--frames 0``): the LUSTRE-scale cost alone.
COST_RESULTS = HERE / "results-imagery-cost-latest.md"
sys.path.insert(0, str(ROOT))

#: lsgis settings: name -> (blend, correction, legacy flags)
LSGIS = {
    "lsgis nadir, raw (old default)": ("nadir", "none", {}),
    "lsgis nadir + gain + vignetting": ("nadir", "none", {"normalise_gain": True, "vignetting": True}),
    "lsgis mean, raw": ("mean", "none", {}),
    "lsgis clahe": ("nadir", "none", {"clahe": True}),
    "lsgis nadir + lamp": ("nadir", "lamp", {}),
    "lsgis multiband, raw": ("multiband", "none", {}),
    "lsgis multiband + lamp (default)": ("multiband", "lamp", {}),
    "lsgis multiband + median lamp (previous default)": ("multiband", "median-lamp", {}),
}
#: OpenCV settings: name -> (blender, gain compensator, seams, frames)
OPENCV = {
    "cv2 feather, nadir seams": ("feather", False, "nadir", "none"),
    "cv2 multi-band, nadir seams": ("multiband", False, "nadir", "none"),
    "cv2 gain blocks + multi-band, nadir seams": ("multiband", True, "nadir", "none"),
    "cv2 gain blocks + graph-cut + feather": ("feather", True, "graphcut", "none"),
    "cv2 gain blocks + graph-cut + multi-band": ("multiband", True, "graphcut", "none"),
    "cv2 multi-band, nadir seams, lamp-corrected frames": ("multiband", False, "nadir", "lamp"),
}
DEFAULT = "lsgis multiband + lamp (default)"
OLD = "lsgis nadir, raw (old default)"


def log(msg):
    print(f"[imagery {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def ensure_realistic(frames: int, relief: float, seed: int = 0) -> Path:
    """Render a realistic survey under ``benchmarks/data/`` unless it is there."""
    from lsgis.testing.synth import make_survey, realistic_options

    out = DATA / f"imagery-{frames}-relief{relief:g}-seed{seed}"
    if (out / "albedo.tif").exists() and (out / "navigation.txt").exists():
        log(f"reusing {out.relative_to(ROOT)}")
        return out
    log(f"rendering {frames} realistic frames, relief {relief:g} m")
    make_survey(out, realistic_options(frames=frames, relief=relief, seed=seed))
    return out


def load_survey(d: Path):
    from lsgis.core.survey import prepare_survey
    from lsgis.io.camera import read_camera
    from lsgis.io.navigation import read_navigation

    return prepare_survey(read_navigation(d / "navigation.txt"), read_camera(d / "camera.json"))


def median_lamp(survey, workers=2):
    """The previous default's lamp correction: the median frame's flat field per altitude bin
    (``estimate_lamp``), then per-channel gains on the flat-fielded frames (two decoding passes)."""
    from lsgis.mosaic.illumination import Illumination, estimate_gains, estimate_lamp, overlap_samples

    illum = Illumination(lamp=estimate_lamp(survey, 240, workers=workers))
    point, frame, value = overlap_samples(survey, correct=lambda im, i: illum._correct(im, i, gain=False),
                                          workers=workers, per_channel=True)
    value = value.reshape(len(value), -1)
    illum.gains = np.stack([estimate_gains(point, frame, value[:, c], n_frames=len(survey))
                            for c in range(value.shape[1])], axis=1)
    return illum


def lsgis_mosaic(survey, grid, blend, correction, legacy, workers=2):
    """(data float64 (bands, rows, cols), valid) through the Compositor, with the illumination planned."""
    from lsgis.mosaic.illumination import plan_correction
    from lsgis.testing.quality import composite

    if correction == "median-lamp":
        illum = median_lamp(survey, workers)
    else:
        illum = plan_correction(survey, correction, workers=workers, **legacy)
    return composite(survey, grid, blend, illum, workers)[:2]


def warped_frames(survey, grid, correction):
    """Each frame warped by lsgis onto its footprint's window: (corners (x, y), images uint8 BGR-as-read, masks)."""
    from lsgis.io.images import read_frame
    from lsgis.mosaic.illumination import plan_correction
    from lsgis.mosaic.warp import FrameWarper

    illum = plan_correction(survey, correction, workers=2)
    warper = FrameWarper(survey.camera, grid)
    fp = survey.footprints
    c0, r0, c1, r1 = grid.pixel_window(fp[..., 0].min(1), fp[..., 1].min(1), fp[..., 0].max(1), fp[..., 1].max(1))
    corners, images, masks, keep = [], [], [], []
    for i in range(len(survey)):
        if c1[i] <= c0[i] or r1[i] <= r0[i]:
            continue
        image = read_frame(survey.nav.paths[i], survey.camera)
        if illum is not None:
            image = illum.apply(image, i)
        image = warper.undistort(image)
        data, score = warper.warp(image, survey.H[i], (int(c0[i]), int(r0[i]), int(c1[i] - c0[i]), int(r1[i] - r0[i])))
        corners.append((int(c0[i]), int(r0[i])))
        images.append(data if data.ndim == 3 else cv2.cvtColor(data, cv2.COLOR_GRAY2BGR))
        masks.append(np.isfinite(score).astype(np.uint8) * 255)
        keep.append(i)
    return corners, images, masks, keep


def opencv_mosaic(grid, frames, labels, blender, gains, seams):
    """OpenCV's cv2.detail pipeline on lsgis's warped frames: (data float64 (bands, rows, cols), valid)."""
    corners, images, masks, keep = frames
    images = [im.copy() for im in images]
    masks = [m.copy() for m in masks]
    if gains:
        comp = cv2.detail.ExposureCompensator_createDefault(cv2.detail.ExposureCompensator_GAIN_BLOCKS)
        comp.feed(corners=corners, images=[cv2.UMat(im) for im in images], masks=[cv2.UMat(m) for m in masks])
        for k in range(len(images)):
            images[k] = comp.apply(k, corners[k], images[k], masks[k])
            if isinstance(images[k], cv2.UMat):
                images[k] = images[k].get()
    if seams == "nadir":
        seam_masks = []
        for (x, y), m, i in zip(corners, masks, keep):
            h, w = m.shape
            own = labels[y:y + h, x:x + w] == i
            seam_masks.append(np.where(own & (m > 0), 255, 0).astype(np.uint8))
    else:  # OpenCV's own graph-cut seams, found at half resolution as its stitcher does
        scale = 0.5
        small = [cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)
                 for im in images]
        small_m = [cv2.UMat(cv2.resize(m, (s.shape[1], s.shape[0]), interpolation=cv2.INTER_NEAREST))
                   for m, s in zip(masks, small)]
        small_c = [(int(round(x * scale)), int(round(y * scale))) for x, y in corners]
        finder = cv2.detail_GraphCutSeamFinder("COST_COLOR")
        found = finder.find(small, small_c, small_m)
        seam_masks = []
        for f, m in zip(found, masks):
            f = f.get() if isinstance(f, cv2.UMat) else f
            big = cv2.resize(f, (m.shape[1], m.shape[0]), interpolation=cv2.INTER_NEAREST)
            seam_masks.append(np.where((big > 0) & (m > 0), 255, 0).astype(np.uint8))
    if blender == "multiband":
        b = cv2.detail_MultiBandBlender()
        b.setNumBands(5)
    else:
        b = cv2.detail_FeatherBlender()
        b.setSharpness(0.02)
    b.prepare((0, 0, grid.width, grid.height))
    for im, m, c in zip(images, seam_masks, corners):
        b.feed(im.astype(np.int16), m, c)
    result, result_mask = b.blend(None, None)
    result = result.astype(np.float64)
    data = np.moveaxis(result, -1, 0) if result.ndim == 3 else result[None]
    return data[:, :grid.height, :grid.width], (result_mask > 0)[:grid.height, :grid.width]


def scarp_point(d: Path, grid):
    """Mosaic (row, col) of the steepest slope of the survey's DEM, or None without relief."""
    import rasterio

    dem = d / "dem.tif"
    if not dem.exists():
        return None
    with rasterio.open(dem) as src:
        z = src.read(1).astype(np.float64)
        gy, gx = np.gradient(z)
        r, c = np.unravel_index(np.nanargmax(np.hypot(gx, gy)[5:-5, 5:-5]), (z.shape[0] - 10, z.shape[1] - 10))
        x, y = src.transform * (c + 5.5, r + 5.5)
    return int((grid.y0 - y) / grid.pixel_size), int((x - grid.x0) / grid.pixel_size)


def seam_point(labels, valid):
    """A (row, col) on a nadir seam near the mosaic's centre, where the mosaic is valid all round."""
    h, w = labels.shape
    seam = np.zeros_like(valid)
    seam[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    seam[1:, :] |= labels[1:, :] != labels[:-1, :]
    seam &= valid & (labels >= 0)
    rr, cc = np.nonzero(seam)
    k = np.argmin((rr - h / 2) ** 2 + (cc - w / 2) ** 2)
    return int(rr[k]), int(cc[k])


def crop(data, valid, centre, half=70):
    r, c = centre
    h, w = valid.shape
    r = min(max(r, half), h - half)
    c = min(max(c, half), w - half)
    sl = (slice(r - half, r + half), slice(c - half, c + half))
    img = np.clip(np.moveaxis(data[(slice(None),) + sl], 0, -1), 0, 255).astype(np.uint8)
    if img.shape[2] == 1:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img[~valid[sl]] = 0
    return img


def contact_sheet(crops, path, scale=2):
    """Crops (RGB) side by side, each titled, into one PNG."""
    tiles = []
    for name, img in crops:
        big = cv2.resize(img[..., ::-1], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        title = np.full((34, big.shape[1], 3), 255, np.uint8)
        words, lines = name.split(), [""]
        for word in words:
            if len(lines[-1]) + len(word) + 1 > 40:
                lines.append("")
            lines[-1] = (lines[-1] + " " + word).strip()
        for k, line in enumerate(lines[:2]):
            cv2.putText(title, line, (4, 14 + 15 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([title, big]))
    cols = 4
    rows = [tiles[k:k + cols] for k in range(0, len(tiles), cols)]
    blank = np.full_like(tiles[0], 255)
    sheet = np.vstack([np.hstack(r + [blank] * (cols - len(r))) for r in rows])
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), sheet)
    return path


def measure_relief(frames, relief, crops_dir, settings_cv=True):
    """{setting: (seam excess DN, RMS %, wall s)} on one survey; writes its crops."""
    from lsgis.core.coverage import survey_grid
    from lsgis.testing.quality import albedo_on_grid, albedo_rms, mosaic_labels, seam_excess

    d = ensure_realistic(frames, relief)
    survey = load_survey(d)
    grid = survey_grid(survey)
    albedo = albedo_on_grid(d / "albedo.tif", grid.transform, grid.width, grid.height)
    labels = mosaic_labels(survey, grid)
    results, mosaics = {}, {}
    for name, (blend, correction, legacy) in LSGIS.items():
        t = time.perf_counter()
        m, v = lsgis_mosaic(survey, grid, blend, correction, legacy)
        wall = time.perf_counter() - t
        results[name] = (seam_excess(m, v, albedo, labels), albedo_rms(m, v, albedo), wall)
        mosaics[name] = (m, v)
        log(f"  relief {relief:g}: {name}: seam {results[name][0]:.2f} DN, RMS {results[name][1]:.1f} %, {wall:.1f} s")
    if settings_cv:
        frames_cache = {}
        for name, (blender, gains, seams, correction) in OPENCV.items():
            t = time.perf_counter()
            if correction not in frames_cache:
                frames_cache[correction] = warped_frames(survey, grid, correction)
            t_warp = time.perf_counter() - t
            t = time.perf_counter()
            m, v = opencv_mosaic(grid, frames_cache[correction], labels, blender, gains, seams)
            wall = time.perf_counter() - t + t_warp
            v &= labels >= 0
            results[name] = (seam_excess(m, v, albedo, labels), albedo_rms(m, v, albedo), wall)
            mosaics[name] = (m, v)
            log(f"  relief {relief:g}: {name}: seam {results[name][0]:.2f} DN, RMS {results[name][1]:.1f} %, "
                f"{wall:.1f} s")
    m0, v0 = mosaics[DEFAULT]
    truth = albedo * 255.0 * np.nanmean(m0[:, v0]) / max(np.nanmean(albedo[:, v0]) * 255.0, 1e-9)
    truth = np.nan_to_num(truth)
    sheets = []
    for what, point in (("seam", seam_point(labels, v0)), ("scarp", scarp_point(d, grid))):
        if point is None:
            continue
        crops = [("true albedo (scaled)", crop(truth, v0, point))]
        crops += [(name, crop(m, v, point)) for name, (m, v) in mosaics.items()]
        sheets.append(contact_sheet(crops, crops_dir / f"imagery-{what}-relief{relief:g}.png"))
    return results, sheets, {"grid": f"{grid.width} x {grid.height} px at {grid.pixel_size:g} m",
                             "frames": len(survey), "dir": d}


def lustre_cost(frames: int, repeats: int = 3, store_row: bool = True):
    """Wall time of ``lsgis cog`` new default vs ``--blend nadir --no-correction`` on the LUSTRE layout.

    The two settings run interleaved (old, new, old, new, ...) ``repeats`` times
    each, so a change in the machine's load hits both alike; returns
    ``{name: {"walls": [...], "rss": [...]}}``, the commands, and the load
    averages (1 min) before and after.
    """
    import os
    import shutil

    sys.path.insert(0, str(HERE))
    import run as bench

    survey, _, _ = bench.ensure_survey("lustre", bench.LUSTRE, frames, truth=False)
    settings = (("old default: --blend nadir --no-correction", "old", bench.NADIR_RAW), ("new default", "new", []),
                (NO_STORE, "nostore", None))[:3 if store_row else 2]
    out = {name: {"walls": [], "rss": [], "cpu": [], "stats": []} for name, _, _ in settings}
    commands = []
    load = [os.getloadavg()[0]]
    for r in range(repeats):
        for name, key, extra in settings:
            out_dir = DATA / "runs" / f"imagery-lustre-{frames}-{key}"
            if out_dir.exists():
                shutil.rmtree(out_dir)
            out_dir.mkdir(parents=True)
            if extra is None:  # the library's keep_frames=False, which has no CLI flag: what the store saves
                cmd = [sys.executable, "-c", NO_STORE_SCRIPT, str(survey), str(out_dir / "mosaic.tif"), bench.CRS,
                       str(bench.PIXEL)]
            else:
                cmd = bench.lsgis_cog_cmd(survey, out_dir, extra=extra)
            log(f"LUSTRE layout, {frames} frames, run {r + 1}/{repeats}: {name} (load {os.getloadavg()[0]:.1f})")
            m = bench.check(bench.run_measured(cmd), "lsgis cog")
            out[name]["walls"].append(m.wall)
            out[name]["rss"].append(m.rss_bytes)
            out[name]["cpu"].append(m.cpu)
            if r == 0:
                commands.append((name, bench.fmt_cmd(cmd)))
            out[name]["stats"].append(mosaic_statistics(out_dir / "mosaic.tif"))
            log(f"  {m.wall:.1f} s, peak RSS {bench.mib(m.rss_bytes)} MiB")
            shutil.rmtree(out_dir)
    load.append(os.getloadavg()[0])
    return out, commands, load


def mosaic_statistics(path) -> tuple:
    """(mean, standard deviation) of a mosaic's valid pixels, band 1, from the statistics lsgis writes into it:
    a cost run whose mosaic departs from the nadir run's (frames corrected white or black) shows."""
    import rasterio

    with rasterio.open(path) as ds:
        tags = ds.tags(1)
    return float(tags["STATISTICS_MEAN"]), float(tags["STATISTICS_STDDEV"])


#: The third setting of :func:`lustre_cost`: the new default with every frame decoded twice.
NO_STORE = "new default, frames decoded twice (keep_frames=False)"
NO_STORE_SCRIPT = (
    "import sys; from pathlib import Path; from lsgis.workflows import mosaic_from_files; "
    "d = Path(sys.argv[1]); mosaic_from_files(d / 'navigation.txt', sys.argv[2], sys.argv[3], "
    "camera_path=d / 'camera.json', pixel_size=float(sys.argv[4]), keep_frames=False)")


def cost_table(frames: int, cost: dict, load) -> list:
    """Markdown lines: each setting's median wall and CPU, its runs, peak RSS, and the ratios of medians."""
    old_name = next(iter(cost))
    med = {name: float(np.median(c["walls"])) for name, c in cost.items()}
    cpu = {name: float(np.median(c["cpu"])) if c.get("cpu") else float("nan") for name, c in cost.items()}
    runs = len(cost[old_name]["walls"])
    lines = ["", f"LUSTRE layout (`benchmarks/run.py`'s survey), {frames:,} frames, `lsgis cog` (default workers) in "
             f"the same run, the settings interleaved, {runs} runs each; load average (1 min) "
             f"{load[0]:.1f} before, {load[1]:.1f} after. CPU is user + system seconds of the whole process "
             f"(less sensitive than the wall time to what else the machine runs):", "",
             "| run | median wall s | runs s | x old (wall) | median CPU s | x old (CPU) | peak RSS MiB "
             "| mosaic mean, sd (DN) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, c in cost.items():
        walls = ", ".join(f"{w:.1f}" for w in c["walls"])
        stats = "; ".join(sorted({f"{m:.1f}, {sd:.1f}" for m, sd in c.get("stats", [])})) or "-"
        lines.append(f"| {name} | {med[name]:.1f} | {walls} | {med[name] / med[old_name]:.2f} | {cpu[name]:.1f} | "
                     f"{cpu[name] / cpu[old_name]:.2f} | {max(c['rss']) / 2**20:,.0f} | {stats} |")
    return lines


def saved(frames, relief) -> Path:
    return DATA / f"imagery-{frames}-relief{relief:g}-results.json"


def section_imagery(frames: int = 250, reliefs=(0.0, 0.3, 1.0), lustre_frames: int = 3000, crops_dir=IMG,
                    opencv: bool = True, reuse: bool = False, repeats: int = 3,
                    store_row: bool = True) -> tuple[str, list]:
    """The imagery section: a markdown text and the commands run.

    ``frames`` 0 skips the quality part, ``lustre_frames`` 0 the cost part.

    Each survey's measures are saved beside it (``benchmarks/data``); ``reuse``
    reads them instead of measuring again (so surveys can be measured by
    separate processes, then tabled together).
    """
    import json

    per_relief, sheets = {}, []
    reliefs = reliefs if frames else ()
    for relief in reliefs:
        path = saved(frames, relief)
        if reuse and path.exists():
            per_relief[relief] = {k: tuple(v) for k, v in json.loads(path.read_text()).items()}
            sheets += sorted(crops_dir.glob(f"imagery-*-relief{relief:g}.png"))
            continue
        per_relief[relief], s, _ = measure_relief(frames, relief, crops_dir, opencv)
        path.write_text(json.dumps(per_relief[relief]))
        sheets += s
    lines = []
    if reliefs:
        names = list(per_relief[reliefs[0]])
        head = " / ".join(f"{r:g} m" for r in reliefs)
        lines = ["### Imagery: seams and albedo error of the blend and illumination settings", "",
                 f"Realistic lamp-lit surveys (`realistic_options`, {frames} frames of 384 x 256, ~5 m altitude, "
                 f"true navigation), relief {head}. Seam excess (DN): residual step across nadir seams minus the "
                 "step inside frames; RMS (%): residual after a per-band scale, of the mean (`lsgis.testing.quality`). "
                 "Wall: this process, compositing (and planning the correction, and for OpenCV its warped "
                 "frames, compensation, seams and blending) of the flat survey.", "",
                 f"| setting | seam excess DN ({head}) | RMS vs albedo % ({head}) | wall s (flat) |",
                 "|---|---:|---:|---:|"]
        for name in names:
            seams = " / ".join(f"{per_relief[r][name][0]:.2f}" for r in reliefs)
            rms = " / ".join(f"{per_relief[r][name][1]:.1f}" for r in reliefs)
            lines.append(f"| {name} | {seams} | {rms} | {per_relief[reliefs[0]][name][2]:.1f} |")
    commands = []
    if lustre_frames:
        path = DATA / f"imagery-lustre-{lustre_frames}-results.json"
        if reuse and path.exists():
            cost, commands, load = json.loads(path.read_text())
            commands = [tuple(c) for c in commands]
        else:
            cost, commands, load = lustre_cost(lustre_frames, repeats, store_row)
            path.write_text(json.dumps([cost, commands, load]))
        lines += cost_table(lustre_frames, cost, load)
    if sheets:
        lines += ["", "Crops (seam near the centre; steepest slope of the DEM): "
                  + ", ".join(f"`{p.relative_to(ROOT)}`" for p in sheets)]
    lines.append("")
    return "\n".join(lines) + "\n", commands


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=250, help="Frames of each realistic survey, 0 to skip [250].")
    ap.add_argument("--reliefs", type=float, nargs="+", default=[0.0, 0.3, 1.0], help="Relief, m [0 0.3 1].")
    ap.add_argument("--lustre-frames", type=int, default=3000,
                    help="Frames of the LUSTRE-layout cost comparison, 0 to skip [3000].")
    ap.add_argument("--repeats", type=int, default=3, help="Runs of each setting in the cost comparison [3].")
    ap.add_argument("--no-opencv", action="store_true", help="Skip OpenCV's blenders.")
    ap.add_argument("--no-store-row", action="store_true",
                    help="Leave out the cost table's third setting (frames decoded twice).")
    ap.add_argument("--reuse", action="store_true",
                    help="Table the measures saved by earlier runs (one per survey) instead of measuring again.")
    ap.add_argument("--output", type=Path, help=f"Markdown report [{RESULTS.relative_to(ROOT)}; with --frames 0 "
                    f"{COST_RESULTS.relative_to(ROOT)}].")
    args = ap.parse_args(argv)
    if args.output is None:
        args.output = COST_RESULTS if args.frames == 0 else RESULTS
    t = time.perf_counter()
    text, commands = section_imagery(args.frames, tuple(args.reliefs), args.lustre_frames, IMG, not args.no_opencv,
                                     args.reuse, args.repeats, not args.no_store_row)
    text = (f"# lsgis imagery benchmark\n\nGenerated by `benchmarks/blend.py {' '.join(sys.argv[1:])}` on "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} in {(time.perf_counter() - t) / 60:.1f} min.\n\n"
            + text + "".join(f"\n- {n}: `{c}`" for n, c in commands) + "\n")
    args.output.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
