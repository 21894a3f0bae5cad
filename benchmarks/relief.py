"""Relief benchmarks: how well frames land over relief, and what ``--dem`` costs at LUSTRE'96 scale.

Run from the repository root::

    .venv/bin/python benchmarks/relief.py --section accuracy   # relief 0.3/1/3 m at 3-10 m altitude
    .venv/bin/python benchmarks/relief.py --section speed      # 20,823 frames, flat vs --dem, side by side

``accuracy``: synthetic lamp-lit surveys over hills and a scarp (``lsgis synth``'s
relief, a DVL altimeter, the vehicle's depth logged with 2 cm noise). Each
mosaic pixel is followed back into its frame through lsgis's geometry and
forward along the renderer's own camera ray onto the true terrain
(:func:`lsgis.testing.quality.pixel_ground_error`); errors are in mosaic pixels,
median / p95, where the ground is visible. Cases: (a) flat projection, (b)
``--dem`` with the true DEM and the true depth, and from the altitude alone
(the DVL modelled, and read as a vertical range; and with 5 cm of altimeter
noise, as read and smoothed along the track over 3 frames), (c) ``--dem`` with the grid
``lsgis bathymetry`` makes from the noisy depths. For (c) the stated bound is
the DEM's and the depth's own errors carried along the ray:
``e <= (|dDEM| + |d depth|) tan(theta) / (1 - s tan(theta))`` (+0.1 px),
``theta`` the ray's angle from the vertical, ``s`` the steepest true slope
between the pixel's point and where it truly is (the ray meets the true
ground ``tan(theta) |z_DEM - z_true(hit)|`` away, and ``z_true`` changes by at
most ``s`` per metre in between; none where ``s tan(theta) >= 1``); the table
gives the share of pixels within it.

``speed``: the 20,823-frame survey of ``benchmarks/run.py`` section 2 (reused
from ``benchmarks/data/``), a 0.5 m synthetic DEM over it, and ``lsgis cog``
without and with ``--dem`` (the altitude-only path: 4 DVL beams cast per frame),
interleaved, ``--repeat`` times each, both ``--blend nadir --no-correction``
as ``benchmarks/run.py``'s GDAL comparison (the warp is then the largest share
of the work, so the ratio is the least flattering); wall, CPU and peak RSS, medians.
"""

from __future__ import annotations

import argparse
import datetime
import os
import shutil
import statistics
import sys
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

import rasterio  # noqa: E402
from affine import Affine  # noqa: E402
from run import (  # noqa: E402
    CRS,
    DATA,
    LUSTRE,
    LUSTRE_FULL,
    NADIR_RAW,
    PIXEL,
    check,
    ensure_survey,
    log,
    lsgis_cmd,
    mib,
    run_measured,
)

from lsgis.core.coverage import survey_grid  # noqa: E402
from lsgis.core.survey import prepare_survey  # noqa: E402
from lsgis.errors import OptionError, ReliefWarning  # noqa: E402
from lsgis.io.camera import read_camera  # noqa: E402
from lsgis.io.dem import DemSource, load_relief  # noqa: E402
from lsgis.io.navigation import read_navigation  # noqa: E402
from lsgis.products.bathymetry import soundings_from_navigation, write_bathymetry  # noqa: E402
from lsgis.testing.quality import composite, pixel_ground_error  # noqa: E402
from lsgis.testing.synth import SynthOptions, make_survey, realistic_options  # noqa: E402

RESULTS = HERE / "results-relief-{}-latest.md"  # per section
UTM = rasterio.crs.CRS.from_user_input(CRS)
#: (relief m, altitude m, relief features): hills and a scarp, and once with boulders and a 2 m vent chimney.
CASES = [(0.3, 3.0, ()), (0.3, 6.0, ()), (0.3, 10.0, ()), (1.0, 3.0, ()), (1.0, 6.0, ()), (1.0, 10.0, ()),
         (1.0, 6.0, ("boulders", "chimney")), (3.0, 6.0, ()), (3.0, 10.0, ())]


def _stats(e) -> str:
    return f"{np.median(e):.3f} / {np.percentile(e, 95):.3f}"


def accuracy_case(relief: float, altitude: float, features: tuple, frames: int, out: Path) -> dict:
    folder = out / (f"relief{relief:g}-alt{altitude:g}" + "".join(f"-{f}" for f in features))
    # Line and frame spacing scale with the footprint, so every case overlaps as a survey would.
    spacing = 0.25 * altitude
    paths = make_survey(folder, realistic_options(frames=frames, width=240, height=160, altitude=altitude,
                                                  relief=relief, relief_features=features,
                                                  altimeter="dvl", depth_noise=0.02,
                                                  spacing=spacing, line_spacing=2.2 * spacing,
                                                  jpeg_quality=None, noise=0.0))
    nav_true = read_navigation(paths["navigation_true"])
    nav = read_navigation(paths["navigation"])
    cam = read_camera(paths["camera"])
    scene, pose = paths["scene"], paths["pose"]
    flat = prepare_survey(nav, cam)
    grid = survey_grid(flat)
    no_depth = nav.subset(np.arange(len(nav)))
    no_depth.depth = None
    bathy = folder / "bathymetry.tif"
    write_bathymetry(bathy, UTM, soundings_from_navigation(nav, cam), cell=0.1)
    runs = {"(a) flat": flat,
            "(b) DEM, depth": prepare_survey(nav_true, cam, relief=load_relief(paths["dem"], UTM, nav_true, cam))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ReliefWarning)
        for altimeter in ("dvl", "vertical"):
            relief_ = load_relief(DemSource(paths["dem"], altimeter=altimeter), UTM, no_depth, cam)
            runs[f"(b) DEM, altitude ({altimeter})"] = prepare_survey(no_depth, cam, relief=relief_)
        # A noisy altimeter (5 cm), as read, and with the implied elevation smoothed along the track.
        noisy = no_depth.subset(np.arange(len(no_depth)))
        noisy.altitude = noisy.altitude + np.random.default_rng(1).normal(0.0, 0.05, len(noisy))
        for smoothing in (0.0, 3.0):
            relief_ = load_relief(DemSource(paths["dem"], smoothing=smoothing), UTM, noisy, cam)
            runs[f"(b) DEM, altitude +-5 cm, smoothing {smoothing:g}"] = prepare_survey(noisy, cam, relief=relief_)
        runs["(c) bathymetry DEM, noisy depth"] = prepare_survey(nav, cam, relief=load_relief(bathy, UTM, nav, cam))
    row = {"relief": f"{relief:g}" + (" + " + ", ".join(features) if features else ""), "altitude": altitude,
           "pixel_mm": grid.pixel_size * 1e3}
    for name, survey in runs.items():
        _, _, labels = composite(survey, grid, "nadir")
        d = pixel_ground_error(survey, grid, labels, scene, pose, step=3, detail=True)
        e = d["error"] / grid.pixel_size
        row[name] = _stats(e)
        if name.startswith("(c)"):
            est = survey.relief.terrain.height(d["x"], d["y"])
            true = scene.height(d["x"], d["y"]) - scene.opts.seafloor_depth
            ddepth = np.abs(nav.depth - nav_true.depth)[d["frame"]]
            # The steepest true slope between the pixel's point and where it truly is (16 samples, central
            # differences over 1 cm: the hills are bilinear, so their own normals understate it).
            slope = np.zeros(len(e))
            for f in np.linspace(0.0, 1.0, 16):
                px, py = d["x"] + f * (d["hit_x"] - d["x"]), d["y"] + f * (d["hit_y"] - d["y"])
                gx = scene.height(px + 0.01, py) - scene.height(px - 0.01, py)
                gy = scene.height(px, py + 0.01) - scene.height(px, py - 0.01)
                slope = np.maximum(slope, np.hypot(gx, gy) / 0.02)
            grow = 1.0 - slope * d["tan"]
            bound = np.where(grow > 0, (np.abs(est - true) + ddepth) * d["tan"] / np.where(grow > 0, grow, 1.0),
                             np.inf) / grid.pixel_size + 0.1
            row["(c) bound"] = _stats(bound)
            row["(c) within bound"] = f"{100 * np.mean(e <= bound):.1f} %"
            row["(c) DEM error, cm"] = f"{100 * np.median(np.abs(est - true)):.1f} / " \
                                       f"{100 * np.percentile(np.abs(est - true), 95):.1f}"
    shutil.rmtree(folder / "images", ignore_errors=True)
    return row


def section_accuracy(frames: int) -> str:
    out = DATA / "relief"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for relief, altitude, features in CASES:
        log(f"relief {relief} m {' + '.join(features)} at {altitude} m")
        try:
            rows.append(accuracy_case(relief, altitude, features, frames, out))
        except OptionError as exc:  # a case the synthetic survey cannot fly is reported, not fatal
            log(f"  not flown: {exc}")
            rows.append({"relief": f"{relief:g}", "altitude": altitude, "skipped": str(exc)})
    names = ["(a) flat", "(b) DEM, depth", "(b) DEM, altitude (dvl)", "(b) DEM, altitude (vertical)",
             "(b) DEM, altitude +-5 cm, smoothing 0", "(b) DEM, altitude +-5 cm, smoothing 3",
             "(c) bathymetry DEM, noisy depth", "(c) DEM error, cm", "(c) bound", "(c) within bound"]
    lines = [f"### Relief: georeferencing error, px (median / p95), {frames} frames of 240 x 160 a case", "",
             "| relief, m | altitude, m | pixel, mm | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['relief']} | {r['altitude']:g} | | not flown: {r['skipped']} |")
            continue
        lines.append(f"| {r['relief']} | {r['altitude']:g} | {r['pixel_mm']:.1f} | "
                     + " | ".join(r[n] for n in names) + " |")
    return "\n".join(lines)


def write_dem(survey: Path, path: Path, cell: float = 0.5) -> Path:
    """A 0.5 m DEM over the survey: hills of +-2 m and a 2 m scarp, around -1700 m (tagged elevation)."""
    nav = read_navigation(survey / "navigation.txt")
    x0, x1, y0, y1 = nav.x.min() - 30, nav.x.max() + 30, nav.y.min() - 30, nav.y.max() + 30
    w, h = int((x1 - x0) / cell), int((y1 - y0) / cell)
    xs, ys = x0 + (np.arange(w) + 0.5) * cell, y1 - (np.arange(h) + 0.5) * cell
    with rasterio.open(path, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32", crs=CRS,
                       transform=Affine(cell, 0, x0, 0, -cell, y1), tiled=True, compress="DEFLATE",
                       predictor=3) as dst:
        for r0 in range(0, h, 512):
            y = ys[r0:r0 + 512, None]
            z = -1700 + 2.0 * np.sin(xs / 37.0) * np.cos(y / 23.0) + np.tanh((xs - y - (x0 - y0) - 300) / 2.0)
            dst.write(z.astype(np.float32)[None], window=rasterio.windows.Window(0, r0, w, z.shape[0]))
        dst.update_tags(LSGIS_DEM_CONVENTION="elevation")
    return path


def section_speed(frames: int, repeat: int) -> str:
    survey, _, _ = ensure_survey("lustre", LUSTRE, frames, truth=False)
    dem = write_dem(survey, DATA / "relief-lustre-dem.tif")
    with rasterio.open(dem) as src:
        dem_desc = f"{src.width} x {src.height} cells of 0.5 m, {dem.stat().st_size / 1e6:.1f} MB"
    os.environ["PYTHONPATH"] = str(ROOT)  # the lsgis of this checkout, whatever the venv's script points at
    results = {"flat": [], "--dem": []}
    for k in range(repeat):
        for name, extra in (("flat", []), ("--dem", ["--dem", str(dem)])):
            out = DATA / "runs" / f"relief-speed-{name.strip('-')}"
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir(parents=True)
            cmd = lsgis_cmd() + ["cog", str(survey / "navigation.txt"), "--camera", str(survey / "camera.json"),
                                 "--crs", CRS, "--pixel-size", str(PIXEL), "-o", str(out / "mosaic.tif"), "-q",
                                 "--overwrite"] + NADIR_RAW + extra
            log(f"run {k + 1}/{repeat} {name}: {' '.join(cmd[-4:])}")
            m = check(run_measured(cmd), f"lsgis cog {name}")
            log(f"  {m.wall:.1f} s, CPU {m.cpu:.0f} s, peak RSS {mib(m.rss_bytes)} MiB")
            results[name].append(m)
    med = {n: (statistics.median(m.wall for m in ms), statistics.median(m.cpu for m in ms),
               statistics.median(m.rss_bytes for m in ms)) for n, ms in results.items()}
    ratio = med["--dem"][0] / med["flat"][0]
    lines = [f"### Relief: lsgis cog on {frames:,} frames, flat vs --dem ({dem_desc}), median of {repeat}", "",
             "| run | wall, s | CPU, s | peak RSS, MiB |", "|---|---|---|---|"]
    for n, (w, c, r) in med.items():
        lines.append(f"| {n} | {w:.1f} | {c:.0f} | {mib(r)} |")
    lines += ["", f"--dem / flat wall time: **{ratio:.2f}x** (target <= 1.5x)."]
    return "\n".join(lines)


def section_picture(path: Path) -> str:
    """docs' picture: the scarp of a 2 m relief survey, the true orthophoto, flat and ``--dem`` mosaics."""
    import cv2

    from lsgis.testing.quality import albedo_on_grid

    folder = DATA / "relief" / "picture"
    # Even light and clear water: the picture is about where things land, not about their colour.
    paths = make_survey(folder, SynthOptions(frames=60, width=320, height=224, altitude=5.0, relief=2.0,
                                             altimeter="dvl", spacing=1.0, line_spacing=2.2, seabed="basalt",
                                             colour=True, attitude_deg=2.0, crab_deg=3.0, pattern="grid"))
    nav, cam = read_navigation(paths["navigation"]), read_camera(paths["camera"])
    flat = prepare_survey(nav, cam)
    grid = survey_grid(flat)
    dem = prepare_survey(nav, cam, relief=load_relief(paths["dem"], UTM, nav, cam))
    t = paths["scene"].terrain
    # 3 m across the scarp, centred on it.
    c = int((t.centre[0] - grid.x0) / grid.pixel_size)
    r = int((grid.y0 - t.centre[1]) / grid.pixel_size)
    half = int(1.5 / grid.pixel_size)
    win = (slice(r - half, r + half), slice(c - half, c + half))
    panels = []
    truth = albedo_on_grid(paths["albedo"], grid.transform, grid.width, grid.height)
    for data in (truth[(slice(None),) + win], composite(flat, grid, "nadir")[0][(slice(None),) + win],
                 composite(dem, grid, "nadir")[0][(slice(None),) + win]):
        d = np.nan_to_num(np.moveaxis(data, 0, -1))
        lo, hi = np.percentile(d, 1), np.percentile(d, 99)
        panels.append(np.clip((d - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8))
    gap = np.full((panels[0].shape[0], 8, 3), 255, np.uint8)
    image = np.hstack([panels[0], gap, panels[1], gap, panels[2]])
    image = cv2.resize(image, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return f"picture: {path} ({image.shape[1]} x {image.shape[0]} px: truth | flat | --dem)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--section", choices=["accuracy", "speed", "picture", "all"], default="all")
    ap.add_argument("--frames", type=int, default=36, help="frames per accuracy survey")
    ap.add_argument("--speed-frames", type=int, default=LUSTRE_FULL)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    parts = [f"# Relief benchmarks, {datetime.date.today().isoformat()}", ""]
    if args.section in ("accuracy", "all"):
        parts += [section_accuracy(args.frames), ""]
    if args.section in ("speed", "all"):
        parts += [section_speed(args.speed_frames, args.repeat), ""]
    if args.section == "picture":
        print(section_picture(ROOT / "docs" / "img" / "relief-scarp.png"))
        return 0
    text = "\n".join(parts)
    print(text)
    Path(str(RESULTS).format(args.section)).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
