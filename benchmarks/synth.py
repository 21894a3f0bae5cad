#!/usr/bin/env python3
"""Rendering speed of ``lsgis synth``: idealised (the baseline) against realistic frames.

    .venv/bin/python benchmarks/synth.py                    # 120 frames of 384 x 256, 3 runs each
    .venv/bin/python benchmarks/synth.py --frames 40 --repeat 1

Each configuration renders the same survey (``realistic_options()``'s poses
and size) into a temporary folder; the table gives the median wall time over
the runs, per frame, and the ratio to the idealised renderer. Texture
generation and the albedo/DEM rasters are included (``--no-truth`` style
runs are the ``frames only`` column: ``truth=False``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lsgis.testing.synth import SynthOptions, make_survey, realistic_options  # noqa: E402


def configurations(frames: int) -> dict:
    real = realistic_options(frames=frames)
    geometry = {k: getattr(real, k) for k in ("frames", "width", "height", "altitude", "attitude_deg", "crab_deg",
                                             "spacing", "line_spacing", "pattern", "colour")}
    return {
        "idealised (baseline)": SynthOptions(**geometry),
        "realistic preset": real,
        "realistic + 1.5 m relief": realistic_options(frames=frames, relief=1.5),
    }


def timed(opts: SynthOptions) -> float:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        make_survey(d, opts)
        return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows, base = [], None
    for name, opts in configurations(args.frames).items():
        runs = [timed(opts) for _ in range(args.repeat)]
        frames_only = [timed(SynthOptions(**{**opts.__dict__, "truth": False})) for _ in range(args.repeat)]
        med, med_frames = statistics.median(runs), statistics.median(frames_only)
        base = base or med_frames
        rows.append((name, med, med_frames, 1000 * med_frames / args.frames, med_frames / base))
    print(f"{args.frames} frames of {opts.width} x {opts.height}, median of {args.repeat} run(s)\n")
    print("| configuration | total s | frames only s | ms/frame | ratio to idealised |")
    print("|---|---:|---:|---:|---:|")
    for name, total, frames_s, per_frame, ratio in rows:
        print(f"| {name} | {total:.1f} | {frames_s:.1f} | {per_frame:.0f} | {ratio:.1f} |")


if __name__ == "__main__":
    main()
