#!/usr/bin/env python3
"""lsgis benchmarks: ``lsgis cog`` against the stock GDAL route, and at LUSTRE'96 scale.

Run with the project's venv (``make benchmark`` does)::

    .venv/bin/python benchmarks/run.py                       # both sections
    .venv/bin/python benchmarks/run.py --section gdal        # 400 frames, lsgis vs GDAL
    .venv/bin/python benchmarks/run.py --section lustre      # 20,823 frames, lsgis alone
    .venv/bin/python benchmarks/run.py --section gdal --frames 40 --repeat 1   # quick check
    .venv/bin/python benchmarks/run.py --section align       # global alignment, 20,000 frames, vs scipy
    .venv/bin/python benchmarks/run.py --section align --frames 2000 --align-baseline-frames 300  # quick
    .venv/bin/python benchmarks/run.py --section optimize    # lsgis optimize + heading, 1,000 drifting frames
    .venv/bin/python benchmarks/run.py --section seamlines   # what the seamlines cost, 1,389 LUSTRE frames

Surveys are rendered with ``lsgis synth`` into ``benchmarks/data/`` (git-ignored)
and reused while their ``synth.json`` matches. The tables go to stdout and,
with the machine, versions and exact commands, to ``benchmarks/results-latest.md``.
See ``docs/benchmarks.md`` for what each column means.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import math
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATA = HERE / "data"
RESULTS = HERE / "results-latest.md"

CRS = "EPSG:32625"
PIXEL = 0.015  # m, both sections
GDAL_TOOLS = ("gdal_translate", "gdalwarp", "gdalbuildvrt", "gdalinfo")
GDAL_JOBS = 2  # per-frame gdal_translate + gdalwarp run two at a time (the machine's cores)

#: Section 1: 400 frames of 576 x 384, 45 x 31 deg, 8.5-9.5 m altitude, some attitude.
SMALL = dict(frames=400, size=(576, 384), fov=(45.0, 31.0), altitude=9.0, attitude_deg=2.0, crab_deg=5.0,
             spacing=3.0, line_spacing=6.0, frames_per_line=None, seed=0)
#: Section 2: LUSTRE'96 scale, 20,823 frames, 45 lines of 463, ~1174 m x 1392 m at 15 mm.
LUSTRE = dict(frames=20823, size=(576, 384), fov=(45.0, 31.0), altitude=10.0, attitude_deg=2.0, crab_deg=5.0,
              spacing=3.0, line_spacing=26.5, frames_per_line=463, seed=0)
LUSTRE_FULL = 20823
#: The targets for the full LUSTRE'96 survey on 2 cores.
TARGET_WALL_S = 150.0
TARGET_RSS_BYTES = 2e9

#: ``--progress json`` messages whose first appearance marks a stage boundary, in order.
STAGE_EVENTS = [
    ("compositing", "compositing starts"),
    ("writing COG", "compositing done, COG copy starts"),
    ("COG written", "COG written"),
    ("writing footprints", "GeoPackage: footprints"),
    ("writing track", "GeoPackage: track"),
    ("writing seamlines", "GeoPackage: seamlines"),
    ("writing coverage", "GeoPackage: coverage raster"),
    ("GeoPackage written", "GeoPackage written"),
    ("done", "done"),
]


def log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def fmt_cmd(cmd) -> str:
    """A command as a shell line, with paths inside the checkout relative to it (reports name no machine)."""
    root = f"{ROOT}{os.sep}"
    return " ".join(shlex.quote(str(c)[len(root):] if str(c).startswith(root) else str(c)) for c in cmd)


# ---------------------------------------------------------------- measuring

class Measured:
    """One child process: wall time, peak RSS (its own, from ``os.wait4``), exit code, output."""

    def __init__(self, cmd, wall, maxrss_kib, returncode, stdout, stderr, events=None, cpu=None):
        self.cmd, self.wall, self.maxrss_kib = cmd, wall, maxrss_kib
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr
        self.events = events or {}
        self.cpu = cpu  # user + system CPU seconds of the child (and of children it waited for)

    @property
    def rss_bytes(self) -> int:
        return self.maxrss_kib * 1024


def run_measured(cmd, on_stderr_line=None, cwd=None) -> Measured:
    """Run ``cmd``; measure wall time to its exit and its peak RSS via ``os.wait4``.

    ``os.wait4`` returns the rusage of that child alone (and of any children it
    waited for), unlike ``getrusage(RUSAGE_CHILDREN)``, whose ``ru_maxrss`` is
    the maximum over every child ever reaped and so is useless across repeats.
    ``on_stderr_line(t, line)`` gets each stderr line as it arrives, ``t``
    seconds after the start.
    """
    cmd = [str(c) for c in cmd]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    out, err = [], []

    def pump(stream, sink, callback):
        for line in stream:
            sink.append(line)
            if callback is not None:
                callback(time.perf_counter() - t0, line)
        stream.close()

    readers = [threading.Thread(target=pump, args=(proc.stdout, out, None), daemon=True),
               threading.Thread(target=pump, args=(proc.stderr, err, on_stderr_line), daemon=True)]
    for r in readers:
        r.start()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    for r in readers:
        r.join()
    return Measured(cmd, wall, usage.ru_maxrss, proc.returncode, "".join(out), "".join(err),
                    cpu=usage.ru_utime + usage.ru_stime)


def check(m: Measured, what: str) -> Measured:
    if m.returncode != 0:
        sys.stderr.write(m.stderr[-4000:])
        raise SystemExit(f"benchmarks: {what} failed (exit {m.returncode}): {fmt_cmd(m.cmd)}")
    return m


def median(values):
    return statistics.median(values) if values else float("nan")


# ---------------------------------------------------------------- environment

def ensure_gdal(required: bool) -> bool:
    """Debian's gdal-bin: install it when root and a tool is missing (apt-get update first)."""
    missing = [t for t in GDAL_TOOLS if shutil.which(t) is None]
    if not missing:
        return True
    log(f"GDAL command-line tools missing: {', '.join(missing)}")
    if os.geteuid() == 0 and shutil.which("apt-get"):
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        for cmd in (["apt-get", "update"], ["apt-get", "install", "-y", "gdal-bin"]):
            log(f"running: {fmt_cmd(cmd)}")
            rc = subprocess.call(cmd, env=env, stdout=sys.stderr)
            if rc != 0:
                raise SystemExit(f"benchmarks: {fmt_cmd(cmd)} failed (exit {rc})")
        missing = [t for t in GDAL_TOOLS if shutil.which(t) is None]
        if not missing:
            log("gdal-bin installed")
            return True
    if required:
        raise SystemExit("benchmarks: the GDAL section needs Debian's gdal-bin "
                         "(sudo apt-get install gdal-bin): missing " + ", ".join(missing))
    return False


def lsgis_cmd() -> list:
    """The ``lsgis`` console script of this interpreter's environment."""
    script = Path(sys.executable).parent / "lsgis"
    if script.exists():
        return [str(script)]
    found = shutil.which("lsgis")
    return [found] if found else [sys.executable, "-m", "lsgis.cli.main"]


def capture(cmd) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=False).stdout.rstrip()
    except OSError as exc:
        return f"({cmd[0]}: {exc})"


def machine_info() -> dict:
    import rasterio

    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    git = capture(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"])
    dirty = capture(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no", "lsgis"])
    return {
        "date": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "host": platform.node(),
        "nproc": capture(["nproc"]),
        "cpu": cpu,
        "free": capture(["free", "-g"]),
        "load": "%.2f %.2f %.2f" % os.getloadavg(),
        "gdal_cli": capture(["gdalinfo", "--version"]) if shutil.which("gdalinfo") else "(not installed)",
        "rasterio": f"rasterio {rasterio.__version__}, GDAL {rasterio.__gdal_version__}",
        "python": platform.python_version(),
        "lsgis": f"{git}{' + uncommitted changes in lsgis/' if dirty else ''}",
    }


# ---------------------------------------------------------------- surveys

def synth_args(spec: dict, frames: int) -> list:
    args = ["--frames", frames, "--size", *spec["size"], "--fov", *spec["fov"], "--altitude", spec["altitude"],
            "--attitude-deg", spec["attitude_deg"], "--crab-deg", spec["crab_deg"], "--spacing", spec["spacing"],
            "--line-spacing", spec["line_spacing"], "--seed", spec["seed"]]
    if spec["frames_per_line"]:
        args += ["--frames-per-line", spec["frames_per_line"]]
    flags = {"pattern": "--pattern", "nav_drift": "--nav-drift", "heading_noise_deg": "--heading-noise",
             "fix_every": "--fix-every", "fix_sigma": "--fix-sigma"}
    for key, value in spec.get("extra", {}).items():
        args += [flags[key], value]
    return [str(a) for a in args]


def survey_matches(survey: Path, spec: dict, frames: int) -> bool:
    """``survey`` was fully rendered with these options (``synth.json`` is written last)."""
    try:
        meta = json.loads((survey / "synth.json").read_text())
    except (OSError, ValueError):
        return False
    want = {"frames": frames, "width": spec["size"][0], "height": spec["size"][1], "hfov_deg": spec["fov"][0],
            "vfov_deg": spec["fov"][1], "altitude": spec["altitude"], "attitude_deg": spec["attitude_deg"],
            "crab_deg": spec["crab_deg"], "spacing": spec["spacing"], "line_spacing": spec["line_spacing"],
            "frames_per_line": spec["frames_per_line"], "seed": spec["seed"], "image_format": "png", "bits": 8,
            "colour": False, "distortion": None, **spec.get("extra", {})}
    for key, value in want.items():
        got = meta.get(key)
        if isinstance(value, float) or isinstance(got, float):
            if got is None or value is None or abs(float(got) - float(value)) > 1e-9:
                return False
        elif got != value:
            return False
    images = survey / "images"
    return images.is_dir() and sum(1 for _ in os.scandir(images)) == frames


def ensure_survey(name: str, spec: dict, frames: int, truth: bool) -> tuple[Path, float | None, list]:
    """Render the survey under ``benchmarks/data/`` unless a matching one is there.

    Returns (directory, synth seconds or None if reused, the synth command).
    """
    survey = DATA / f"{name}-{frames}"
    cmd = lsgis_cmd() + ["synth", str(survey)] + synth_args(spec, frames) + ([] if truth else ["--no-truth"])
    cmd += ["--progress", "json"]
    if survey_matches(survey, spec, frames):
        log(f"reusing {survey.relative_to(ROOT)} (synth.json matches)")
        return survey, None, cmd
    if survey.exists():
        assert DATA in survey.parents
        log(f"removing stale {survey.relative_to(ROOT)}")
        shutil.rmtree(survey)
    survey.parent.mkdir(parents=True, exist_ok=True)
    log(f"rendering {frames} frames: {fmt_cmd(cmd)}")
    shown = {"t": 0.0}

    def on_line(t, line):
        if t - shown["t"] >= 30:
            shown["t"] = t
            try:
                log(f"  {t:6.0f} s  {json.loads(line)['message']}")
            except (ValueError, KeyError, TypeError):
                pass

    m = check(run_measured(cmd, on_line), "lsgis synth")
    log(f"synth took {m.wall:.1f} s")
    return survey, m.wall, cmd


def survey_geometry(survey: Path):
    """Camera and seafloor footprints (N, 4, 2) of a synthetic survey, from lsgis.core.geometry."""
    from lsgis.core.geometry import frame_footprints, frame_homography
    from lsgis.io.camera import read_camera
    from lsgis.io.navigation import read_navigation

    nav = read_navigation(survey / "navigation.txt")
    camera = read_camera(survey / "camera.json")
    H = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    return nav, camera, frame_footprints(camera, H)


def file_size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def dir_size(path: Path) -> int:
    return sum(e.stat().st_size for e in os.scandir(path) if e.is_file()) if path.is_dir() else 0


def mb(n_bytes) -> str:
    return f"{n_bytes / 1e6:,.1f}"


def mib(n_bytes) -> str:
    return f"{n_bytes / 2**20:,.0f}"


# ---------------------------------------------------------------- section 1: lsgis vs GDAL

#: The GDAL comparison measures geometry with the nadir rule on raw pixels, as the GDAL route has.
NADIR_RAW = ["--blend", "nadir", "--no-correction"]


def lsgis_cog_cmd(survey: Path, out_dir: Path, quiet=True, extra=()) -> list:
    return lsgis_cmd() + ["cog", str(survey / "navigation.txt"), "--camera", str(survey / "camera.json"),
                          "--crs", CRS, "--pixel-size", str(PIXEL), "-o", str(out_dir / "mosaic.tif")] + \
        (["-q"] if quiet else ["--progress", "json"]) + list(extra)


def run_lsgis(survey: Path, out_dir: Path) -> dict:
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    m = check(run_measured(lsgis_cog_cmd(survey, out_dir, extra=NADIR_RAW)), "lsgis cog")
    return {"wall": m.wall, "rss": m.rss_bytes, "size": file_size(out_dir / "mosaic.tif"),
            "gpkg": file_size(out_dir / "mosaic.gpkg"), "mosaic": out_dir / "mosaic.tif", "stdout": m.stdout,
            "stages": {}}


def gdal_frame_cmds(image: Path, corners, width: int, height: int, gcp_tif: Path, warped: Path, tps: bool):
    """gdal_translate (4 corner GCPs) and gdalwarp commands for one frame."""
    translate = ["gdal_translate", "-q", "-of", "GTiff", "-a_srs", CRS]
    for (u, v), (x, y) in zip([(0, 0), (width, 0), (width, height), (0, height)], corners):
        translate += ["-gcp", str(u), str(v), f"{x:.4f}", f"{y:.4f}"]
    translate += [str(image), str(gcp_tif)]
    warp = ["gdalwarp", "-q", "-overwrite", "-tr", str(PIXEL), str(PIXEL), "-tap", "-r", "bilinear", "-dstalpha"]
    warp += (["-tps"] if tps else []) + [str(gcp_tif), str(warped)]
    return translate, warp


def run_gdal(survey: Path, out_dir: Path, geometry, tps: bool, jobs: int = GDAL_JOBS) -> dict:
    """The stock GDAL route: per-frame GCP + warp (``jobs`` at a time), gdalbuildvrt, COG."""
    nav, camera, footprints = geometry
    if out_dir.exists():
        shutil.rmtree(out_dir)
    (out_dir / "gcp").mkdir(parents=True)
    (out_dir / "warped").mkdir()
    warped = [out_dir / "warped" / (Path(name).stem + ".tif") for name in nav.images]

    def one(i):
        stem = Path(nav.images[i]).stem
        t, w = gdal_frame_cmds(nav.paths[i], footprints[i], camera.width, camera.height,
                               out_dir / "gcp" / f"{stem}.tif", warped[i], tps)
        mt = check(run_measured(t), "gdal_translate")
        mw = check(run_measured(w), "gdalwarp")
        return max(mt.rss_bytes, mw.rss_bytes)

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(jobs) as pool:
        frame_rss = max(pool.map(one, range(len(nav))))
    t_frames = time.perf_counter() - t0
    listing = out_dir / "warped.txt"
    listing.write_text("".join(f"{p}\n" for p in warped))
    vrt = out_dir / "mosaic.vrt"
    mb_ = check(run_measured(["gdalbuildvrt", "-q", "-input_file_list", listing, vrt]), "gdalbuildvrt")
    cog = out_dir / "mosaic.tif"
    mc = check(run_measured(["gdal_translate", "-q", "-of", "COG", "-co", "COMPRESS=DEFLATE", "-co", "PREDICTOR=2",
                             vrt, cog]), "gdal_translate -of COG")
    wall = time.perf_counter() - t0
    return {"wall": wall, "rss": max(frame_rss, mb_.rss_bytes, mc.rss_bytes), "size": file_size(cog),
            "mosaic": cog, "intermediate": dir_size(out_dir / "gcp") + dir_size(out_dir / "warped"),
            "stages": {"frames": t_frames, "buildvrt": mb_.wall, "cog": mc.wall},
            "stage_rss": {"frames": frame_rss, "buildvrt": mb_.rss_bytes, "cog": mc.rss_bytes}}


def mosaic_quality(path: Path, survey: Path) -> dict:
    """Geometric error against the synthetic seafloor, and the mask's valid fraction."""
    import numpy as np
    import rasterio

    from lsgis.testing.synth import georeferencing_error, load_seafloor

    with rasterio.open(path) as src:
        mask = src.read_masks(1)
        info = {"width": src.width, "height": src.height, "count": src.count,
                "mask_flags": [f.name for f in src.mask_flag_enums[0]],
                "valid_mpx": float((mask > 0).sum()) / 1e6, "partial_alpha": int(((mask > 0) & (mask < 255)).sum())}
    del mask
    err = georeferencing_error(path, load_seafloor(survey), block=64)
    info.update(blocks=int(err.size), median_px=float(np.median(err)) if err.size else float("nan"),
                p90_px=float(np.percentile(err, 90)) if err.size else float("nan"))
    return info


def section_gdal(frames: int, repeat: int, keep_tps: bool = True) -> tuple[str, list]:
    survey, synth_s, synth_cmd = ensure_survey("survey", SMALL, frames, truth=True)
    geometry = survey_geometry(survey)
    runs = DATA / "runs" / f"gdal-{frames}"
    routes = [("lsgis", "lsgis cog"), ("affine", "GDAL, gdalwarp affine (order 1)")]
    if keep_tps:
        routes.append(("tps", "GDAL, gdalwarp -tps"))
    results = {key: [] for key, _ in routes}
    load = "%.2f %.2f %.2f" % os.getloadavg()
    for r in range(repeat):
        # Interleaved, so a change in the machine's load hits every route alike.
        for key, label in routes:
            log(f"repeat {r + 1}/{repeat}: {label} ({frames} frames)")
            if key == "lsgis":
                res = run_lsgis(survey, runs / "lsgis")
            else:
                res = run_gdal(survey, runs / key, geometry, tps=(key == "tps"))
            log(f"  {res['wall']:.1f} s, peak RSS {mib(res['rss'])} MiB")
            results[key].append(res)
    quality = {}
    for key, label in routes:
        log(f"georeferencing error of {label}")
        quality[key] = mosaic_quality(results[key][-1]["mosaic"], survey)

    mm = PIXEL * 1000
    base = median([r["wall"] for r in results["lsgis"]])
    base_err = quality["lsgis"]
    lines = [f"### Section 1: {frames} frames, lsgis vs the stock GDAL route", "",
             f"Median of {repeat} repeat(s); error against the synthetic seafloor's ground truth in 64 px "
             f"blocks (1 px = {mm:g} mm).", "",
             "| route | wall s | x lsgis | peak RSS MiB | mosaic MB | error median px (mm) | error p90 px (mm) "
             "| blocks | valid Mpx |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    summary = {}
    for key, label in routes:
        rs, q = results[key], quality[key]
        wall, rss, size = median([x["wall"] for x in rs]), max(x["rss"] for x in rs), rs[-1]["size"]
        summary[key] = dict(wall=wall, rss=rss, size=size, **q)
        lines.append(f"| {label} | {wall:.1f} | {wall / base:.2f} | {mib(rss)} | {mb(size)} | "
                     f"{q['median_px']:.3f} ({q['median_px'] * mm:.1f}) | {q['p90_px']:.3f} ({q['p90_px'] * mm:.1f}) "
                     f"| {q['blocks']} | {q['valid_mpx']:.1f} |")
    for key, label in routes[1:]:
        s, b = summary[key], summary["lsgis"]
        lines.append(f"| ratio {key} / lsgis | | {s['wall'] / b['wall']:.2f} | {s['rss'] / b['rss']:.2f} | "
                     f"{s['size'] / b['size']:.2f} | {s['median_px'] / base_err['median_px']:.1f} | "
                     f"{s['p90_px'] / base_err['p90_px']:.1f} | | |")
    lines += ["", "- Per-repeat wall times (s): " + "; ".join(
        f"{label}: " + ", ".join(f"{x['wall']:.1f}" for x in results[key]) for key, label in routes)]
    for key, label in routes[1:]:
        st = results[key]
        lines.append(f"- {label} stages (median s): per-frame gdal_translate + gdalwarp "
                     f"{median([x['stages']['frames'] for x in st]):.1f}, gdalbuildvrt "
                     f"{median([x['stages']['buildvrt'] for x in st]):.2f}, gdal_translate -of COG "
                     f"{median([x['stages']['cog'] for x in st]):.1f}; peak RSS per step (MiB): frames "
                     f"{mib(st[-1]['stage_rss']['frames'])}, buildvrt {mib(st[-1]['stage_rss']['buildvrt'])}, "
                     f"COG {mib(st[-1]['stage_rss']['cog'])}; intermediate files {mb(st[-1]['intermediate'])} MB.")
    lsg = results["lsgis"][-1]
    lines += [
        "",
        "Notes:",
        f"- Survey: `lsgis synth` {frames} frames of {SMALL['size'][0]}x{SMALL['size'][1]}, --fov "
        f"{SMALL['fov'][0]:g} {SMALL['fov'][1]:g}, altitude {SMALL['altitude']:g} m +-0.5 m, --attitude-deg "
        f"{SMALL['attitude_deg']:g} --crab-deg {SMALL['crab_deg']:g}, lawnmower {SMALL['spacing']:g} m along "
        f"track, {SMALL['line_spacing']:g} m between lines; pixel size {PIXEL} m for every route.",
        f"- lsgis cog runs with its default --workers (all {os.cpu_count()} cores) and also writes the "
        f"GeoPackage ({mb(lsg['gpkg'])} MB, footprints/track/coverage), which the GDAL route does not make; "
        "its time is included. Its blending is nadir-closest; its mosaic has an internal mask.",
        f"- GDAL route: per frame `gdal_translate` with the 4 image corners as GCPs (seafloor corners from "
        f"lsgis.core.geometry, computed beforehand and not timed) then `gdalwarp`, {GDAL_JOBS} frames at a time "
        "(a ThreadPoolExecutor launching the processes, as a reasonable user script would on 2 cores); then "
        "`gdalbuildvrt` in navigation order (the last frame is on top) and `gdal_translate -of COG`. "
        "The mosaic's mask is its alpha band (read through rasterio's read_masks).",
        "- gdalwarp's default GCP transform for 4 GCPs is a least-squares polynomial of order 1 (affine), "
        "which cannot represent the frame's perspective homography; -tps fits the 4 corners exactly but "
        "bends in between.",
        "- Peak RSS: lsgis is the one process's; for GDAL the largest single process of the route "
        f"(during the per-frame step {GDAL_JOBS} run at once).",
        "- x lsgis: route wall time / lsgis wall time; the ratio rows divide each column by lsgis's.",
        f"- Machine load average before the first repeat: {load} (1, 5, 15 min).",
    ]
    if synth_s is not None:
        lines.append(f"- Rendering the survey (not benchmarked) took {synth_s:.1f} s.")
    t, w = gdal_frame_cmds(geometry[0].paths[0], geometry[2][0], geometry[1].width, geometry[1].height,
                           runs / "affine/gcp/frame_00000.tif", runs / "affine/warped/frame_00000.tif", False)
    commands = [
        ("survey", fmt_cmd(synth_cmd)),
        ("lsgis", fmt_cmd(lsgis_cog_cmd(survey, runs / "lsgis", extra=NADIR_RAW))),
        ("GDAL, per frame (frame 0 shown)", fmt_cmd(t) + "\n" + fmt_cmd(w)),
        ("GDAL, mosaic", f"gdalbuildvrt -q -input_file_list {runs / 'affine/warped.txt'} {runs / 'affine/mosaic.vrt'}\n"
                         f"gdal_translate -q -of COG -co COMPRESS=DEFLATE -co PREDICTOR=2 {runs / 'affine/mosaic.vrt'} "
                         f"{runs / 'affine/mosaic.tif'}"),
    ]
    if keep_tps:
        commands.insert(3, ("GDAL, -tps variant", "the same, with gdalwarp -tps, in runs/.../tps/"))
    lines += ["", "Mask check (rasterio `read_masks(1)`): " + "; ".join(
        f"{label}: {quality[key]['count']} band(s), mask flags {'|'.join(quality[key]['mask_flags'])}, "
        f"{quality[key]['partial_alpha']} px with 0 < mask < 255" for key, label in routes)]
    return "\n".join(lines) + "\n", commands


# ---------------------------------------------------------------- section 2: LUSTRE'96 scale

def section_lustre(frames: int) -> tuple[str, list]:
    survey, synth_s, synth_cmd = ensure_survey("lustre", LUSTRE, frames, truth=False)
    from lsgis.core.geometry import polygon_areas

    _, camera, fp = survey_geometry(survey)
    xmin, ymin = fp[..., 0].min(), fp[..., 1].min()
    xmax, ymax = fp[..., 0].max(), fp[..., 1].max()
    extent = (xmax - xmin) * (ymax - ymin)
    import shapely

    covered = shapely.union_all(shapely.polygons(fp)).area / extent
    out_dir = DATA / "runs" / f"lustre-{frames}"
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    cmd = lsgis_cog_cmd(survey, out_dir, quiet=False)
    events, last = {}, {}

    def on_line(t, line):
        try:
            msg = json.loads(line)["message"]
        except (ValueError, KeyError, TypeError):
            return
        for prefix, _ in STAGE_EVENTS:
            if msg.startswith(prefix) and prefix not in events:
                events[prefix] = t
        if msg.startswith("compositing") and t - last.get("log", -1e9) > 30:
            last["log"] = t
            log(f"  {t:6.1f} s  {msg}")

    load = "%.2f %.2f %.2f" % os.getloadavg()
    log(f"lsgis cog, {frames} frames: {fmt_cmd(cmd)}")
    m = check(run_measured(cmd, on_line), "lsgis cog")
    log(f"  {m.wall:.1f} s, peak RSS {mib(m.rss_bytes)} MiB")
    mosaic, gpkg = out_dir / "mosaic.tif", out_dir / "mosaic.gpkg"
    import rasterio

    with rasterio.open(mosaic) as src:
        width, height = src.width, src.height
    full = frames == LUSTRE_FULL
    wall_ok = "yes" if m.wall <= TARGET_WALL_S else "NO"
    rss_ok = "yes" if m.rss_bytes <= TARGET_RSS_BYTES else "NO"
    scale = LUSTRE_FULL / frames
    lines = [f"### Section 2: LUSTRE'96 scale, lsgis cog on {frames:,} frames"
             + ("" if full else f" (a {frames:,}-frame part of the 20,823-frame survey)"), "",
             "| measure | target (20,823 frames, 2 cores) | measured | meets target |",
             "|---|---:|---:|---|",
             f"| wall time, s | <= {TARGET_WALL_S:g} | {m.wall:.1f} | {wall_ok if full else 'n/a (not full scale)'} |",
             f"| peak RSS, MiB | <= {TARGET_RSS_BYTES / 2**20:,.0f} (2 GB) | {mib(m.rss_bytes)} | "
             f"{rss_ok if full else 'n/a (not full scale)'} |"]
    if not full:
        lines.append(f"| wall time extrapolated to 20,823 frames (x{scale:.2f}, linear), s | <= {TARGET_WALL_S:g} "
                     f"| {m.wall * scale:.0f} | rough guide only |")
    lines += [f"| mosaic (COG), MB | | {mb(file_size(mosaic))} | |",
              f"| GeoPackage, MB | | {mb(file_size(gpkg))} | |",
              f"| mosaic size, px | 78,212 x 92,540 (LUSTRE'96) | {width:,} x {height:,} | |",
              f"| footprint extent, m | ~1173 x 1388 | {xmax - xmin:,.0f} x {ymax - ymin:,.0f} | |",
              f"| covered fraction of the extent (footprint union) | ~0.20 (LUSTRE'96) | {covered:.2f} | |",
              f"| footprint area sum / extent | | {polygon_areas(fp).sum() / extent:.2f} | |", ""]
    lines += ["Stages (from `--progress json`: the time each message first appeared on stderr):", "",
              "| from | to | start s | duration s |", "|---|---|---:|---:|"]
    seen = [(p, label, events[p]) for p, label in STAGE_EVENTS if p in events]
    bounds = [("start", "process start", 0.0)] + seen + [("exit", "process exit", m.wall)]
    for (_, a, ta), (_, b, tb) in zip(bounds[:-1], bounds[1:]):
        lines.append(f"| {a} | {b} | {ta:.1f} | {tb - ta:.1f} |")
    lines += ["", "Notes:",
              f"- Survey: `lsgis synth` {frames:,} frames, {LUSTRE['frames_per_line']} a line, --altitude "
              f"{LUSTRE['altitude']:g} --spacing {LUSTRE['spacing']:g} --line-spacing {LUSTRE['line_spacing']:g} "
              f"--attitude-deg {LUSTRE['attitude_deg']:g} --crab-deg {LUSTRE['crab_deg']:g}; pixel size {PIXEL} m.",
              "- 'process start -> compositing starts' covers reading the navigation, the frame checks, the "
              "homographies and the spatial index.",
              f"- Peak RSS is the lsgis process's (os.wait4); machine load average at the start: "
              f"{load} (1, 5, 15 min)."]
    if synth_s is not None:
        lines.append(f"- Rendering the survey (not benchmarked) took {synth_s:.0f} s, "
                     f"{mb(dir_size(survey / 'images'))} "
                     "MB of PNG.")
    else:
        lines.append("- Survey reused from an earlier run (rendering time not measured this run).")
    commands = [("survey", fmt_cmd(synth_cmd)), ("lsgis", fmt_cmd(cmd))]
    return "\n".join(lines) + "\n", commands


# ---------------------------------------------------------------- main

# ---------------------------------------------------------------- section 3: the engine at scale

def tree_rss(root_pids) -> int:
    """Summed RSS (bytes) of processes ``root_pids`` and all their descendants, from /proc."""
    children = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0, list(root_pids)
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
        except OSError:
            pass
    return total


def run_tree_measured(cmd, extra_pids=()):
    """Wall time and peak summed RSS of ``cmd``'s process tree (plus ``extra_pids``' trees), sampled at 5 Hz."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak, stop = 0, threading.Event()

    def sample():
        nonlocal peak
        while not stop.is_set():
            peak = max(peak, tree_rss([proc.pid, *extra_pids]))
            stop.wait(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    err = proc.stderr.read()
    proc.wait()
    stop.set()
    sampler.join()
    if proc.returncode != 0:
        sys.stderr.write(err[-4000:])
        raise SystemExit(f"benchmarks: failed (exit {proc.returncode}): {fmt_cmd(cmd)}")
    return time.perf_counter() - t0, peak


def nav_subset(survey: Path, frames: int) -> Path:
    """The first ``frames`` rows of the survey's navigation, beside it (same image paths)."""
    path = survey / f"navigation-first-{frames}.txt"
    lines = (survey / "navigation.txt").read_text().splitlines()
    path.write_text("\n".join(lines[:frames + 1]) + "\n")
    return path


def section_scale(sizes=(5000, 10000, LUSTRE_FULL), dask_frames=5000) -> tuple[str, list]:
    survey, _, _ = ensure_survey("lustre", LUSTRE, LUSTRE_FULL, truth=False)
    out = DATA / "runs" / "scale"
    cmds, rows = [], []

    def cog(nav, tag, *extra, extra_pids=()):
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        cmd = lsgis_cmd() + ["cog", nav, "--camera", survey / "camera.json", "--crs", "EPSG:32625",
                             "--pixel-size", PIXEL, "-o", out / "mosaic.tif", "-q", *extra]
        log(f"{tag}: {fmt_cmd(cmd)}")
        wall, peak = run_tree_measured(cmd, extra_pids)
        log(f"  {wall:.1f} s, peak RSS of the process tree {peak / 2**20:.0f} MiB")
        cmds.append((tag, fmt_cmd(cmd)))
        return wall, peak

    for n in sizes:
        wall, peak = cog(nav_subset(survey, n), f"{n} frames, 2 workers", "--workers", "2")
        rows.append((f"{n:,} frames, --workers 2", wall, peak, wall / n * 1000))
    wall1, peak1 = cog(nav_subset(survey, sizes[-1]), f"{sizes[-1]} frames, 1 worker", "--workers", "1")
    rows.append((f"{sizes[-1]:,} frames, --workers 1", wall1, peak1, wall1 / sizes[-1] * 1000))

    from distributed import Client, LocalCluster

    nav = nav_subset(survey, dask_frames)
    local_wall, local_peak = cog(nav, f"{dask_frames} frames, local", "--workers", "2")
    with LocalCluster(n_workers=2, threads_per_worker=2, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        dask_wall, dask_peak = cog(nav, f"{dask_frames} frames, dask LocalCluster", "--scheduler",
                                   cluster.scheduler_address, extra_pids=pids)
    lines = ["### Section 3: the engine at scale", "",
             "Peak RSS here is the sum over the lsgis process and its worker processes (and, for dask, "
             "the cluster's workers), sampled from /proc at 5 Hz.", "",
             "| run | wall s | peak RSS MiB | ms per frame |", "|---|---:|---:|---:|"]
    lines += [f"| {t} | {w:.1f} | {p / 2**20:.0f} | {ms:.2f} |" for t, w, p, ms in rows]
    lines += ["", f"1 vs 2 workers at {sizes[-1]:,} frames: {wall1 / rows[len(sizes) - 1][1]:.2f}x.", "",
              f"| {dask_frames:,} frames | wall s | peak RSS MiB |", "|---|---:|---:|",
              f"| local, --workers 2 | {local_wall:.1f} | {local_peak / 2**20:.0f} |",
              f"| dask LocalCluster (2 workers x 2 threads) | {dask_wall:.1f} | {dask_peak / 2**20:.0f} |",
              "", f"dask / local: {dask_wall / local_wall:.2f}x.", ""]
    return "\n".join(lines), cmds



# ---------------------------------------------------------------- section 4: global alignment

#: LUSTRE'96's alignment problem (seed 3.2.3): ~20,000 frames, ~28,000 pairs, 8 points a pair.
#: 40 lines of 500 frames, 3 m apart along a line and 6 m between lines (footprints ~8.2 x 5.5 m
#: at 10 m), consecutive pairs plus 40% of the frames facing each other on adjacent lines.
ALIGN = dict(frames=20000, frames_per_line=500, n_outliers=20, seed=0)
#: The baseline (scipy least_squares, finite differences over jac_sparsity) on smaller cuts.
ALIGN_BASELINE_FRAMES = (500, 1000, 2000)
ALIGN_BASELINE_TIMEOUT_S = 900
TARGET_ALIGN_S = 120.0


def _peak_rss_reset() -> bool:
    """Reset this process's peak RSS (VmHWM) to its current RSS (Linux >= 4.0)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _vm(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    return 0


def align_worker(spec: dict) -> dict:
    """One alignment run in this (child) process: build, solve, measure against the truth."""
    import gc
    import resource

    import numpy as np

    from lsgis.align.alignment import _pair_rms, _Problem, align_poses, ground_points
    from lsgis.testing.problems import synthetic_problem

    frames = spec["frames"]
    per_line = spec.get("frames_per_line") or None
    t0 = time.perf_counter()
    prob = synthetic_problem(frames, per_line, n_outliers=spec["n_outliers"], seed=spec["seed"])
    build_s = time.perf_counter() - t0
    gc.collect()
    reset = _peak_rss_reset()
    rss_start = _vm("VmRSS")
    t0, c0 = time.perf_counter(), time.process_time()
    if spec["solver"] == "lsgis":
        res = align_poses(prob.camera, prob.priors, prob.matches, prob.fixes)
        poses = res.pose_array()
        info = dict(iterations=res.iterations, converged=res.converged, message=res.message,
                    cost_before=res.cost_before, cost_after=res.cost_after)
        weight = res.pair_weight
    else:
        from scipy.optimize import least_squares

        problem = _Problem(prob.camera, prob.priors, prob.matches, prob.fixes, None, 1.0)
        out = least_squares(problem.residuals, prob.priors.pose_array().ravel(), jac_sparsity=problem.sparsity(),
                            loss=spec["loss"], f_scale=3.0, x_scale="jac", method="trf")
        poses = out.x.reshape(-1, 6)
        info = dict(iterations=int(out.njev), nfev=int(out.nfev), converged=bool(out.status > 0),
                    message=out.message)
        weight = None
    solve_s, solve_cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = _vm("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    problem = _Problem(prob.camera, prob.priors, prob.matches, None, None, 1.0)
    nav = prob.priors.pose_array()
    good = np.setdiff1d(np.arange(len(prob.matches.pairs)), prob.outlier_pairs)
    before, after = _pair_rms(problem, nav)[good], _pair_rms(problem, poses)[good]
    gsd = float(np.median(prob.priors.altitude)) / math.sqrt(prob.camera.fx * prob.camera.fy)
    far = before >= 1.0
    idx = np.arange(frames)
    centre = np.repeat([[prob.camera.cx, prob.camera.cy]], frames, axis=0)

    def position(p):
        return np.hypot(p[:, 0] - prob.truth[:, 0], p[:, 1] - prob.truth[:, 1])

    def footprint(p):
        return np.hypot(*(ground_points(prob.camera, p, idx, centre) - ground_points(prob.camera, prob.truth, idx,
                                                                                      centre)).T)

    def stats(a):
        return [float(np.median(a)), float(np.percentile(a, 90)), float(np.max(a))]

    fixes = prob.fixes.frame
    result = dict(spec=spec, frames=frames, pairs=len(prob.matches.pairs), points=len(prob.matches.pair_of_point),
                  parameters=6 * frames, build_s=build_s, solve_s=solve_s, solve_cpu_s=solve_cpu,
                  rss_start=rss_start, rss_peak=peak, peak_is_solve=reset, gsd=gsd,
                  rms_before=stats(before), rms_after=stats(after),
                  far_pairs=int(far.sum()), far_after_median=float(np.median(after[far])) if far.any() else None,
                  pos_before=stats(position(nav)), pos_after=stats(position(poses)),
                  pos_fix_after=stats(position(poses)[fixes]), fp_before=stats(footprint(nav)),
                  fp_after=stats(footprint(poses)), fix_sigma=float(prob.fixes.sigma[0]),
                  worse_than_nav=int(np.sum(position(poses) > np.maximum(position(nav), 4 * prob.fixes.sigma[0]))),
                  heading_err_deg=float(np.degrees(np.max(np.abs((poses[:, 3] - prob.truth[:, 3] + np.pi)
                                                                  % (2 * np.pi) - np.pi)))),
                  n_outliers=len(prob.outlier_pairs), **info)
    if weight is not None:
        result["outlier_weight_max"] = float(np.max(weight[prob.outlier_pairs])) if len(prob.outlier_pairs) else None
        result["good_weight_above_0_8"] = float(np.mean(weight[good] > 0.8))
    return result


def run_align(spec: dict, timeout: float | None = None):
    """``align_worker(spec)`` in a child process (its own peak RSS); None on timeout."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--align-worker", json.dumps(spec)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return None, cmd
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"benchmarks: alignment worker failed: {fmt_cmd(cmd)}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), cmd


def section_align(frames: int, baseline_frames=ALIGN_BASELINE_FRAMES) -> tuple[str, list]:
    spec = dict(ALIGN, frames=frames, solver="lsgis")
    if frames != ALIGN["frames"]:
        spec["frames_per_line"] = None
    load = "%.2f %.2f %.2f" % os.getloadavg()
    log(f"alignment, {frames} frames (lsgis)")
    r, cmd = run_align(spec)
    log(f"  solve {r['solve_s']:.1f} s, {r['iterations']} iterations, peak RSS {mib(r['rss_peak'])} MiB")
    cmds = [(f"lsgis align_poses, {frames} frames", fmt_cmd(cmd))]
    full = frames == ALIGN["frames"]
    px = r["gsd"]

    def mpx(v):
        return f"{v:.3f} m ({v / px:.1f} px)" if v >= 0.1 else f"{v * 1000:.1f} mm ({v / px:.2f} px)"

    ok = "yes" if r["solve_s"] <= TARGET_ALIGN_S else "NO"
    lines = [f"### Section 4: global alignment, {frames:,} frames", "",
             f"{r['frames']:,} frames ({r['parameters']:,} parameters), {r['pairs']:,} pairs, {r['points']:,} "
             f"correspondences ({2 * r['points']:,} residuals), {r['n_outliers']} pairs with random "
             f"correspondences; nadir pixel {px * 1000:.1f} mm.", "",
             "| measure | target | measured |", "|---|---:|---:|",
             f"| build the synthetic problem, s | | {r['build_s']:.1f} |",
             f"| solve, wall s | <= {TARGET_ALIGN_S:g} (2 cores) | {r['solve_s']:.1f} "
             f"({ok if full else 'n/a, not full scale'}) |",
             f"| solve, CPU s (this process) | | {r['solve_cpu_s']:.1f} |",
             f"| iterations (linearisations) | | {r['iterations']} "
             f"({'converged' if r['converged'] else 'NOT converged'}: {r['message']}) |",
             f"| peak RSS of the solve, MiB | | {mib(r['rss_peak'])} (from {mib(r['rss_start'])} at its start"
             f"{'' if r['peak_is_solve'] else '; process peak, includes the build'}) |",
             f"| pair RMS before, median / p90 | | {mpx(r['rms_before'][0])} / {mpx(r['rms_before'][1])} |",
             f"| pair RMS after, median / p90 | <= 30 mm (2 px) | {mpx(r['rms_after'][0])} / "
             f"{mpx(r['rms_after'][1])} |",
             f"| pair RMS after, median over the {r['far_pairs']:,} pairs >= 1 m before | <= 30 mm | "
             f"{mpx(r['far_after_median']) if r['far_after_median'] is not None else 'n/a'} |",
             "| position error before, median / p90 / max, m | | "
             + " / ".join(f"{v:.3f}" for v in r["pos_before"]) + " |",
             "| position error after, median / p90 / max, m | no worse than the navigation | "
             + " / ".join(f"{v:.3f}" for v in r["pos_after"]) + " |",
             f"| position error after at the fixes, median / p90 / max, m | ~ fix sigma {r['fix_sigma']:g} | "
             + " / ".join(f"{v:.3f}" for v in r["pos_fix_after"]) + " |",
             f"| frames worse than the navigation (by more than 4 fix sigma) | 0 | {r['worse_than_nav']} |",
             f"| image-centre seafloor error before / after, median / max, m | | {r['fp_before'][0]:.3f} / "
             f"{r['fp_before'][2]:.3f} -> {r['fp_after'][0]:.3f} / {r['fp_after'][2]:.3f} |",
             f"| largest heading error after, deg | | {r['heading_err_deg']:.2f} |",
             f"| wrong pairs: largest weight; good pairs with weight > 0.8 | low; ~all | "
             f"{r['outlier_weight_max']:.3f}; {100 * r['good_weight_above_0_8']:.2f}% |", ""]

    log("baseline: scipy least_squares, finite differences over jac_sparsity")
    rows = []
    for n in baseline_frames:
        for loss in ("cauchy", "linear"):
            small = dict(ALIGN, frames=n, frames_per_line=None, n_outliers=max(1, n // 1000), solver="scipy",
                         loss=loss)
            b, bcmd = run_align(small, timeout=ALIGN_BASELINE_TIMEOUT_S)
            cmds.append((f"baseline, {n} frames, loss {loss}", fmt_cmd(bcmd)))
            o, _ = run_align(dict(small, solver="lsgis"))
            if b is None:
                log(f"  {n} frames, {loss}: timed out after {ALIGN_BASELINE_TIMEOUT_S} s")
                rows.append((n, loss, None, o))
                continue
            log(f"  {n} frames, {loss}: {b['solve_s']:.1f} s (lsgis {o['solve_s']:.2f} s)")
            rows.append((n, loss, b, o))
    lines += ["Baseline: `scipy.optimize.least_squares` (trf, sparse, so LSMR) on the same residual vector "
              "with `jac_sparsity` and its default finite differences, `x_scale='jac'`, `f_scale=3`; the loss "
              "there applies to every residual component (lsgis: to each correspondence's 2-D norm, priors "
              "quadratic) and there is no graduated start. Same problem generator, smaller cuts, each "
              "beside lsgis on the very same problem:", "",
              "| frames | scipy loss | scipy s | scipy Jacobians / residual evals | scipy pair RMS median / p90 "
              "| scipy position error median, m | lsgis s | lsgis iterations | lsgis pair RMS median / p90 "
              "| lsgis position error median, m | scipy / lsgis time |",
              "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, loss, b, o in rows:
        lsg = (f"{o['solve_s']:.2f} | {o['iterations']} | {mpx(o['rms_after'][0])} / {mpx(o['rms_after'][1])} | "
               f"{o['pos_after'][0]:.3f}")
        if b is None:
            lines.append(f"| {n:,} | {loss} | > {ALIGN_BASELINE_TIMEOUT_S} (stopped) | | | | {lsg} | > "
                         f"{ALIGN_BASELINE_TIMEOUT_S / o['solve_s']:.0f}x |")
        else:
            lines.append(f"| {n:,} | {loss} | {b['solve_s']:.1f} | {b['iterations']} / {b['nfev']} | "
                         f"{mpx(b['rms_after'][0])} / {mpx(b['rms_after'][1])} | {b['pos_after'][0]:.3f} | {lsg} | "
                         f"{b['solve_s'] / o['solve_s']:.0f}x |")
    lines += ["", "The cauchy baseline stops (xtol) with the pairs still decimetres apart: with no graduated "
              "start every correspondence begins deep in the loss's tail, so its time is that of giving up. The "
              "linear one reaches the pairs but is dragged by the wrong pairs (its p90) and stops short in "
              "absolute position."]
    done = [(n, b) for n, loss, b, _ in rows if b is not None and loss == "linear"]
    if done:
        n, b = done[-1]
        lines += ["", f"Extrapolated, not measured: the scipy baseline (loss linear) at {frames:,} frames, linear "
                  f"in frames from its {n:,}-frame time, would take >= {b['solve_s'] * frames / n / 60:.0f} min "
                  "(a lower bound: LSMR's iterations grow with the problem), against lsgis's "
                  f"{r['solve_s']:.0f} s measured."]
    lines += ["", "Notes:",
              "- Navigation: truth + a 2-D random walk peaking at 2 m + 0.3 m white noise; heading noise 4 deg, "
              "pitch/roll 0.5 deg, altitude 0.1 m; priors nav_sigma 2 m, heading 5 deg, attitude 1 deg, "
              "altitude 0.3 m. A fix (sigma 0.1 m) every 25th frame. Correspondences: the true projection "
              "plus 0.5 px noise. Errors are against the true poses.",
              "- Position error is that of the navigation reference point; part of it trades with pitch and roll "
              "(a 1 deg tilt moves the footprint 17 cm at 10 m), which is why the image-centre error on the "
              "seafloor is quoted too.",
              "- Peak RSS is read from /proc (VmHWM reset just before the solve) in a child process that "
              "builds and solves one problem.",
              f"- Machine load average at the start: {load} (1, 5, 15 min): other work on the machine "
              "stretches wall times; CPU seconds are quoted beside them."]
    return "\n".join(lines) + "\n", cmds


# ---------------------------------------------------------------- section 5: lsgis optimize and lsgis heading

#: A seed-like survey with drifting navigation: 576 x 384 frames at 10 m (~15 mm pixels), 3 m apart,
#: north-south lines 6 m apart and then east-west lines across them; the recorded navigation drifts
#: (random walk reaching 2 m), its heading has 4 deg of noise; a fix every 25th frame (sigma 0.1 m).
OPTIMIZE = dict(frames=1000, size=(576, 384), fov=(45.0, 31.0), altitude=10.0, attitude_deg=1.5, crab_deg=5.0,
                spacing=3.0, line_spacing=6.0, frames_per_line=None, seed=0,
                extra={"pattern": "grid", "nav_drift": 2.0, "heading_noise_deg": 4.0, "fix_every": 25,
                       "fix_sigma": 0.1})
#: The targets.
TARGET_MISALIGNMENT_PX = 2.0
TARGET_HEADING_DEG = 2.0


def _angle_error_deg(a, b):
    import numpy as np

    return np.degrees(np.abs((a - b + np.pi) % (2 * np.pi) - np.pi))


def _stats(values, digits=3) -> str:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return (f"{np.median(v):.{digits}f} / {np.percentile(v, 90):.{digits}f} / {v.max():.{digits}f}"
            if v.size else "n/a")


def section_optimize(frames: int) -> tuple[str, list]:
    import math

    import numpy as np

    from lsgis.io.camera import read_camera
    from lsgis.io.navigation import read_navigation, write_navigation
    from lsgis.testing.synth import overlapping_pairs, pair_misalignment, position_error

    survey, synth_s, synth_cmd = ensure_survey("optimize", OPTIMIZE, frames, truth=False)
    out_dir = DATA / "runs" / f"optimize-{frames}"
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    camera = read_camera(survey / "camera.json")
    truth = read_navigation(survey / "navigation_true.txt")
    recorded = read_navigation(survey / "navigation.txt")
    gsd = OPTIMIZE["altitude"] / math.sqrt(camera.fx * camera.fy)

    # 1. lsgis optimize
    cmd = lsgis_cmd() + ["optimize", survey / "navigation.txt", "--camera", survey / "camera.json", "--crs", CRS,
                         "-o", out_dir / "nav_opt.txt", "--fixes", survey / "fixes.txt",
                         "--report", out_dir / "report.gpkg", "--progress", "json"]
    shown = {"t": -1e9}

    def on_line(t, line):
        try:
            msg = json.loads(line)["message"]
        except (ValueError, KeyError, TypeError):
            return
        if t - shown["t"] > 30:
            shown["t"] = t
            log(f"  {t:6.1f} s  {msg}")

    log(f"lsgis optimize, {frames} frames: {fmt_cmd(cmd)}")
    m = check(run_measured(cmd, on_line), "lsgis optimize")
    log(f"  {m.wall:.1f} s, peak RSS {mib(m.rss_bytes)} MiB")
    optimised = read_navigation(out_dir / "nav_opt.txt")
    summary = [line.replace(f"{ROOT}/", "") for line in m.stdout.splitlines() if line.strip()]

    pairs = overlapping_pairs(camera, truth, min_overlap=0.2)
    mis_before = pair_misalignment(camera, recorded, truth, pairs)
    mis_after = pair_misalignment(camera, optimised, truth, pairs)
    far = mis_before >= 1.0
    err_before = position_error(camera, recorded, truth)
    err_after = position_error(camera, optimised, truth)
    fixed = np.arange(0, frames, OPTIMIZE["extra"]["fix_every"])
    near_fix = np.zeros(frames, bool)
    near_fix[np.clip(np.concatenate([fixed - 1, fixed, fixed + 1]), 0, frames - 1)] = True

    # 2. lsgis heading, with the compass replaced by garbage (uniform on 0..2 pi)
    rng = np.random.default_rng(1)
    garbage = recorded.subset(np.arange(frames))
    garbage.heading = rng.uniform(0, 2 * math.pi, frames)
    write_navigation(survey / "navigation-garbage-heading.txt", garbage)
    heading_runs = []
    for label, extra in (("lsgis heading (window 20, least-squares fit)", []),
                         ("the seed's rule (window 10, first three frames, disjoint sets)",
                          ["--window", "10", "--step", "10", "--fit", "seed"])):
        out = out_dir / f"nav_heading{'_seed' if extra else ''}.txt"
        hcmd = lsgis_cmd() + ["heading", survey / "navigation-garbage-heading.txt", "--camera",
                              survey / "camera.json", "-o", out, "-q", *extra]
        log(f"{label}: {fmt_cmd(hcmd)}")
        hm = check(run_measured(hcmd), "lsgis heading")
        err = _angle_error_deg(read_navigation(out).heading, truth.heading)
        heading_runs.append((label, hm, err, hcmd))
    compass_err = _angle_error_deg(recorded.heading, truth.heading)

    px = lambda v: np.asarray(v) / gsd  # noqa: E731
    after_far = np.nanmedian(mis_after[far]) / gsd if far.any() else float("nan")
    lines = [f"### Section 5: lsgis optimize and lsgis heading, {frames:,} frames with drifting navigation", "",
             f"Survey: `lsgis synth --pattern grid` ({frames:,} frames of {OPTIMIZE['size'][0]} x "
             f"{OPTIMIZE['size'][1]} at {OPTIMIZE['altitude']:g} m, {gsd * 1000:.1f} mm pixels; north-south lines "
             f"{OPTIMIZE['line_spacing']:g} m apart, then east-west lines across them). The frames are rendered "
             f"from the true poses; the recorded navigation drifts as a random walk reaching "
             f"{OPTIMIZE['extra']['nav_drift']:g} m, with {OPTIMIZE['extra']['heading_noise_deg']:g} deg of heading "
             f"noise; fixes every {OPTIMIZE['extra']['fix_every']}th frame, sigma "
             f"{OPTIMIZE['extra']['fix_sigma']:g} m. Errors are measured against the truth "
             "(`navigation_true.txt`), which lsgis never sees.", "",
             f"Misalignment: for each of the {len(pairs):,} truly overlapping pairs (>= 20% overlap), the median "
             "distance between where the mosaic puts the same seafloor point from its two frames "
             "(`lsgis.testing.synth.pair_misalignment`). Median / p90 / max.", "",
             "| measure | recorded navigation (baseline) | lsgis optimize | target |", "|---|---:|---:|---|",
             f"| misalignment, m | {_stats(mis_before)} | {_stats(mis_after, 4)} | |",
             f"| misalignment, px | {_stats(px(mis_before), 1)} | {_stats(px(mis_after), 2)} | "
             f"<= {TARGET_MISALIGNMENT_PX:g} px median |",
             f"| misalignment of the pairs >= 1 m off before ({int(far.sum())}), px median | "
             f"{np.nanmedian(px(mis_before[far])) if far.any() else float('nan'):.1f} | {after_far:.2f} | "
             f"<= {TARGET_MISALIGNMENT_PX:g} px: {'yes' if after_far <= TARGET_MISALIGNMENT_PX else 'NO'} |",
             f"| absolute error (principal point on the seafloor), m | {_stats(err_before)} | {_stats(err_after)} | |",
             f"| absolute error at and next to fixes, m | {_stats(err_before[near_fix])} | "
             f"{_stats(err_after[near_fix])} | within the fixes' sigma ({OPTIMIZE['extra']['fix_sigma']:g} m) |",
             f"| frames worse than the navigation by > 5 cm | | {int(np.sum(err_after > err_before + 0.05))} | 0 |",
             f"| heading error, deg | {_stats(compass_err, 2)} | "
             f"{_stats(_angle_error_deg(optimised.heading, truth.heading), 2)} | |",
             f"| wall time, s / peak RSS, MiB | | {m.wall:.1f} / {mib(m.rss_bytes)} | |", ""]
    lines += ["`lsgis optimize` printed (its `registration:` line splits the time between registering "
              "and solving):", "", "```", *summary, "```", "",
              "Heading recovery with the compass column replaced by uniform noise (median / p90 / max error "
              "against the truth, deg):", "",
              "| method | heading error, deg | wall s | target |", "|---|---:|---:|---|",
              f"| recorded compass (4 deg noise), for reference | {_stats(compass_err, 2)} | | |"]
    for label, hm, err, _ in heading_runs:
        lines.append(f"| {label} | {_stats(err, 2)} | {hm.wall:.1f} | <= {TARGET_HEADING_DEG:g} deg: "
                     f"{'yes' if err.max() <= TARGET_HEADING_DEG else 'NO (max)'} |")
    lines.append("")
    if synth_s is not None:
        lines.append(f"Rendering the survey (not benchmarked) took {synth_s:.0f} s.")
    commands = [("survey", fmt_cmd(synth_cmd)), ("optimize", fmt_cmd(cmd))]
    commands += [(f"heading: {label}", fmt_cmd(c)) for label, _, _, c in heading_runs]
    return "\n".join(lines) + "\n", commands

# ---------------------------------------------------------------- section 6: what the seamlines cost

#: Frames of the seamlines section: three of the LUSTRE survey's lines (its density, a fraction of its area).
SEAMLINE_FRAMES = 3 * LUSTRE["frames_per_line"]
#: Tile rows composited for the per-tile measure.
SEAMLINE_TILE_ROWS = 24


def seamline_tile_costs(survey: Path, factors=(1, 2, 4, 8)) -> tuple[list, int, float]:
    """CPU per tile of compositing, and of vectorising the labels at each decimation factor.

    In this process: the first ``SEAMLINE_TILE_ROWS`` tile rows with data are
    composited (CPU time of all threads), then their labels vectorised row by
    row as the engine does (:class:`lsgis.mosaic.seamlines.PartSeamlines`).
    """
    import tempfile

    from lsgis.core.coverage import survey_grid
    from lsgis.mosaic.compositor import Compositor
    from lsgis.mosaic.seamlines import PartSeamlines
    from lsgis.workflows import survey_from_files

    _, sv = survey_from_files(survey / "navigation.txt", CRS, survey / "camera.json")
    grid = survey_grid(sv, PIXEL)
    comp = Compositor(sv, grid)
    rows = sorted({r for r, _ in comp.index})[:SEAMLINE_TILE_ROWS]
    t0 = time.process_time()
    tiles = [(w, labels.copy()) for w, _, _, labels in comp.tiles(rows=set(rows))]
    composite = (time.process_time() - t0) / len(tiles)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for f in factors:
            seams = PartSeamlines(f)
            t0 = time.process_time()
            for w, labels in tiles:
                seams.add(w, labels)
            seams.write(Path(tmp) / f"f{f}.wkb")
            out.append((f, (time.process_time() - t0) / len(tiles)))
    return out, len(tiles), composite


def section_seamlines(frames: int, repeat: int) -> tuple[str, list]:
    survey, _, synth_cmd = ensure_survey("lustre", LUSTRE, frames, truth=False)
    costs, ntiles, composite = seamline_tile_costs(survey)
    from lsgis.mosaic.seamlines import FACTOR

    lines = [f"### Section 6: what the seamlines cost ({frames:,} frames of the LUSTRE'96-scale survey)", "",
             f"Per tile, CPU time (all threads), {ntiles} tiles of the first {SEAMLINE_TILE_ROWS} tile rows:", "",
             "| work | factor | CPU ms / tile | / compositing | seamline tolerance, m |", "|---|---:|---:|---:|---:|",
             f"| compositing (warps, blend) | | {composite * 1e3:.2f} | 1 | |"]
    for f, c in costs:
        mark = " (used)" if f == FACTOR else ""
        lines.append(f"| vectorising the labels{mark} | 1/{f} | {c * 1e3:.2f} | {c / composite:.3f} | "
                     f"{f * math.sqrt(2) * PIXEL:.3f} |")
    code = ("import sys; from lsgis.workflows import mosaic_from_files; "
            "mosaic_from_files(sys.argv[1], sys.argv[2], sys.argv[3], camera_path=sys.argv[4], "
            "pixel_size=float(sys.argv[5]), seamlines=sys.argv[6] == 'on')")
    walls = {"off": [], "on": []}
    cmds = {}
    out_dir = DATA / "runs" / f"seamlines-{frames}"
    for k in range(repeat):
        for mode in ("off", "on"):  # alternated, so drifting machine load hits both alike
            if out_dir.exists():
                shutil.rmtree(out_dir)
            out_dir.mkdir(parents=True)
            cmd = [sys.executable, "-c", code, str(survey / "navigation.txt"), str(out_dir / "mosaic.tif"), CRS,
                   str(survey / "camera.json"), str(PIXEL), mode]
            cmds[mode] = cmd
            m = check(run_measured(cmd), f"mosaic, seamlines {mode}")
            walls[mode].append(m.wall)
            log(f"  run {k + 1}/{repeat}, seamlines {mode}: {m.wall:.1f} s")
    off, on = median(walls["off"]), median(walls["on"])
    lines += ["", f"Whole mosaic (`build_mosaic`, default workers), wall time, median of {repeat} alternated runs:", "",
              "| seamlines | runs, s | median, s | ratio |", "|---|---|---:|---:|",
              f"| off (before) | {', '.join(f'{w:.1f}' for w in walls['off'])} | {off:.1f} | 1 |",
              f"| on (after) | {', '.join(f'{w:.1f}' for w in walls['on'])} | {on:.1f} | {on / off:.3f} |", "",
              "Notes:",
              f"- Tolerance: a seamline's edge is within one cell (factor x sqrt(2) pixels) of the true pixel "
              f"boundary; pixel size {PIXEL} m.",
              f"- Machine load average at the end: {'%.2f %.2f %.2f' % os.getloadavg()} (1, 5, 15 min)."]
    commands = [("survey", fmt_cmd(synth_cmd))] + [(f"seamlines {k}", fmt_cmd(c)) for k, c in cmds.items()]
    return "\n".join(lines) + "\n", commands


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", choices=["gdal", "lustre", "scale", "align", "optimize", "seamlines", "imagery",
                                          "optimize-realistic", "all"], default="all",
                    help="gdal: 400 frames, lsgis vs the GDAL route; lustre: 20,823 frames, lsgis alone [all]")
    ap.add_argument("--frames", type=int, help="Override the selected section(s)' frame count "
                    "(default 400 for gdal, 20823 for lustre).")
    ap.add_argument("--gdal-frames", type=int, help="Frames of the gdal section only (beats --frames).")
    ap.add_argument("--lustre-frames", type=int, help="Frames of the lustre section only (beats --frames).")
    ap.add_argument("--align-frames", type=int, help="Frames of the align section only (beats --frames) "
                    f"[{ALIGN['frames']}].")
    ap.add_argument("--align-baseline-frames", type=int, nargs="+", default=list(ALIGN_BASELINE_FRAMES),
                    help="Problem sizes of the scipy baseline in the align section "
                    f"[{' '.join(map(str, ALIGN_BASELINE_FRAMES))}].")
    ap.add_argument("--optimize-frames", type=int, help="Frames of the optimize section only (beats --frames) "
                    f"[{OPTIMIZE['frames']}].")
    ap.add_argument("--seamline-frames", type=int, help="Frames of the seamlines section only (beats --frames) "
                    f"[{SEAMLINE_FRAMES}].")
    ap.add_argument("--align-worker", help=argparse.SUPPRESS)
    ap.add_argument("--repeat", type=int, default=3, help="Repeats of the gdal section; medians quoted [3].")
    ap.add_argument("--no-tps", action="store_true", help="Skip the gdalwarp -tps variant.")
    ap.add_argument("--output", type=Path, default=RESULTS, help=f"Markdown report [{RESULTS.relative_to(ROOT)}].")
    args = ap.parse_args(argv)
    if args.align_worker:
        print(json.dumps(align_worker(json.loads(args.align_worker))))
        return 0
    gdal_frames = args.gdal_frames or args.frames or SMALL["frames"]
    lustre_frames = args.lustre_frames or args.frames or LUSTRE_FULL
    if args.repeat < 1 or min(gdal_frames, lustre_frames) < 2:
        ap.error("--repeat must be >= 1 and the frame counts >= 2")
    align_frames = args.align_frames or args.frames or ALIGN["frames"]
    optimize_frames = args.optimize_frames or args.frames or OPTIMIZE["frames"]
    seamline_frames = args.seamline_frames or args.frames or SEAMLINE_FRAMES
    sections = ["gdal", "lustre", "scale", "align", "optimize", "seamlines"] if args.section == "all" \
        else [args.section]
    ensure_gdal(required="gdal" in sections)
    info = machine_info()
    t_start = time.perf_counter()
    parts, commands = [], []
    for section in sections:
        if section == "gdal":
            text, cmds = section_gdal(gdal_frames, args.repeat, keep_tps=not args.no_tps)
        elif section == "lustre":
            text, cmds = section_lustre(lustre_frames)
        elif section == "align":
            text, cmds = section_align(align_frames, args.align_baseline_frames)
        elif section == "optimize":
            text, cmds = section_optimize(optimize_frames)
        elif section == "seamlines":
            text, cmds = section_seamlines(seamline_frames, args.repeat)
        elif section == "imagery":  # benchmarks/blend.py: seams and albedo error of the blend modes
            from blend import section_imagery

            text, cmds = section_imagery()
        elif section == "optimize-realistic":
            from optimize_realistic import section as section_optimize_realistic
            text, cmds = section_optimize_realistic(args.frames)
        else:
            text, cmds = section_scale()
        print(text, flush=True)
        parts.append(text)
        commands += [(f"{section}: {what}", c) for what, c in cmds]
    total = time.perf_counter() - t_start

    header = [
        "# lsgis benchmark results", "",
        f"Generated by `benchmarks/run.py {' '.join(sys.argv[1:] if argv is None else argv)}` on {info['date']} "
        f"in {total / 60:.1f} min (including any survey rendering).", "",
        "## Machine", "",
        f"- host {info['host']}, `nproc` = {info['nproc']}, CPU {info['cpu']}",
        f"- load average at start: {info['load']} (other work on the machine skews the numbers)",
        f"- GDAL command-line tools: {info['gdal_cli']}",
        f"- {info['rasterio']} (lsgis's own GDAL, the wheel's)",
        f"- Python {info['python']}, lsgis {info['lsgis']}", "",
        "`free -g`:", "", "```", info["free"], "```", "",
        "## Results", "",
    ]
    cmd_lines = ["## Commands", ""]
    for what, c in commands:
        cmd_lines += [f"{what}:", "", "```", c.replace(f"{ROOT}/", ""), "```", ""]
    args.output.write_text("\n".join(header) + "\n" + "\n".join(parts) + "\n" + "\n".join(cmd_lines))
    log(f"wrote {args.output} ({total:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
