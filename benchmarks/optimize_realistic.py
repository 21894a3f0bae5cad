"""``lsgis optimize`` on realistic renders, before and after: a table for docs/benchmarks.md.

Renders three realistic surveys (:func:`lsgis.testing.synth.realistic_options`: lamps, water,
backscatter, vignetting, auto-exposure, noise, JPEG q85, basalt with sand patches) of
the same poses over flat ground, 0.3 m and 1 m of relief, with a drifting navigation
(a random walk of 0.09 m a frame, 3 degrees of heading noise, a fix every 25th frame of
sigma 0.1 m), then runs ``lsgis optimize`` from two source trees on each: the baseline
(``--baseline``, default main's commit, exported with ``git archive``) and this tree,
one after the other in the same session. Each run is measured against the true poses
with this tree's :mod:`lsgis.testing.synth`: misalignment over every truly overlapping pair
(median, p95, max), absolute position error (median, max), frames linked by method
(from the report's ``links`` layer), pairs tried / accepted, wall time.

    .venv/bin/python benchmarks/optimize_realistic.py [--frames 267] [--baseline main] [--after COMMIT]
        [--reliefs 0 0.3 1]
    .venv/bin/python benchmarks/run.py --section optimize-realistic [--frames 120]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "benchmarks" / "data"
RELIEFS = (0.0, 0.3, 1.0)
#: Seeds whose sand patches leave a few frames wholly on sand (7-9 at 267 frames).
SEEDS = {267: 9, 90: 6}


def survey_options(frames: int, relief: float):
    from lsgis.testing.synth import realistic_options

    return realistic_options(frames=frames, nav_drift=0.09 * math.sqrt(frames), heading_noise_deg=3.0,
                             fix_every=25, fix_sigma=0.1, relief=relief, seed=SEEDS.get(frames, 9))


def ensure_survey(frames: int, relief: float) -> Path:
    from lsgis.testing.synth import make_survey

    folder = DATA / f"optimize-realistic-{frames}-relief{relief:g}"
    if not (folder / "navigation_true.txt").is_file():
        make_survey(folder, survey_options(frames, relief))
    return folder


def export_tree(commit: str) -> Path:
    """The source tree of ``commit`` in a temporary folder (git archive)."""
    folder = Path(tempfile.mkdtemp(prefix="lsgis-baseline-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def run_optimize(tree: Path, survey: Path, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)  # lsgis refuses existing outputs (and an older tree knows no --overwrite)
    out.mkdir(parents=True)
    cmd = [sys.executable, "-m", "lsgis.cli.main", "optimize", str(survey / "navigation.txt"), "--camera",
           str(survey / "camera.json"), "--crs", "EPSG:32625", "--fixes", str(survey / "fixes.txt"),
           "--nav-sigma", "1.5", "-o", str(out / "nav_opt.txt"), "--report", str(out / "report.gpkg"), "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    started = time.perf_counter()
    # run from the tree itself: ``-m`` puts the working directory first on sys.path
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
    seconds = time.perf_counter() - started
    if done.returncode:
        raise SystemExit(f"optimize failed ({tree}):\n{done.stdout}\n{done.stderr}")
    m = re.search(r"^pairs: (\d+) tried, (\d+) accepted", done.stdout, re.M)
    return {"seconds": seconds, "tried": int(m.group(1)), "accepted": int(m.group(2)), "stdout": done.stdout,
            "cmd": cmd}


def measure(survey: Path, out: Path) -> dict:
    import pyogrio.raw

    from lsgis.io.camera import read_camera
    from lsgis.io.navigation import read_navigation
    from lsgis.testing.synth import overlapping_pairs, pair_misalignment, position_error

    camera = read_camera(survey / "camera.json")
    truth = read_navigation(survey / "navigation_true.txt")
    nav = read_navigation(out / "nav_opt.txt")
    pairs = overlapping_pairs(camera, truth)
    mis = pair_misalignment(camera, nav, truth, pairs) * 1000
    err = position_error(camera, nav, truth) * 1000
    meta, _, _, columns = pyogrio.raw.read(out / "report.gpkg", layer="links", read_geometry=False)
    links = dict(zip(meta["fields"], columns))
    method = links["method"] if "method" in links else np.full(len(links["index_a"]), "sift", object)
    linked = np.unique(np.concatenate([links["index_a"], links["index_b"]]))
    by_method = {m: int(np.sum(method == m)) for m in sorted(set(method))}
    return {"mis_median": float(np.median(mis)), "mis_p95": float(np.percentile(mis, 95)),
            "mis_max": float(mis.max()), "err_median": float(np.median(err)), "err_max": float(err.max()),
            "frames": len(nav), "linked": int(len(linked)), "by_method": by_method}


def section(frames: int | None = None, baseline: str = "main", after: str | None = None,
            reliefs=RELIEFS) -> tuple[str, list]:
    frames = frames or 267
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", baseline], check=True,
                            capture_output=True, text=True).stdout.strip()
    old_tree = export_tree(baseline)
    new_tree = ROOT if after is None else export_tree(after)
    rows, commands = [], []
    for relief in reliefs:
        survey = ensure_survey(frames, relief)
        for name, tree in (("before", old_tree), ("after", new_tree)):
            out = DATA / "runs" / f"optimize-realistic-{frames}-relief{relief:g}-{name}"
            run = run_optimize(tree, survey, out)
            numbers = measure(survey, out)
            warnings = [line for line in run["stdout"].splitlines() if line.startswith("warning: ")]
            rows.append((relief, name, run, numbers, warnings))
            print(f"relief {relief:g} m, {name}: {numbers} {run['seconds']:.0f} s", flush=True)
        commands.append((f"relief {relief:g} m", " ".join(map(str, run["cmd"]))))
    lines = [f"### lsgis optimize on realistic renders, {frames} frames: before ({baseline} = {commit}) and after",
             "",
             "| relief | code | misalignment median / p95 / max (mm) | absolute error median / max (mm) | "
             "frames linked (of all) | links by method | pairs tried / accepted | time (s) | warnings |",
             "|---|---|---:|---:|---:|---|---:|---:|---:|"]
    for relief, name, run, n, warnings in rows:
        methods = ", ".join(f"{m} {c}" for m, c in n["by_method"].items())
        lines.append(f"| {relief:g} m | {name} | {n['mis_median']:.1f} / {n['mis_p95']:.1f} / {n['mis_max']:.0f} | "
                     f"{n['err_median']:.0f} / {n['err_max']:.0f} | {n['linked']} / {n['frames']} | {methods} | "
                     f"{run['tried']} / {run['accepted']} | {run['seconds']:.0f} | {len(warnings)} |")
    lines.append("")
    for relief, name, run, n, warnings in rows:
        if name == "after" and warnings:
            lines += [f"Warnings after, {relief:g} m:", ""] + [f"- {w[len('warning: '):]}" for w in warnings] + [""]
    return "\n".join(lines), commands


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=267, help="Frames per survey [267].")
    ap.add_argument("--baseline", default="main", help="The commit to compare with [main].")
    ap.add_argument("--after", help="A commit to measure instead of this working tree.")
    ap.add_argument("--reliefs", type=float, nargs="+", default=list(RELIEFS), help="Reliefs, m [0 0.3 1].")
    args = ap.parse_args(argv)
    text, commands = section(args.frames, args.baseline, args.after, tuple(args.reliefs))
    print(text)
    for what, cmd in commands:
        print(f"{what}: {cmd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
