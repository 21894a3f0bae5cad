"""GDAL's block cache while ``lsgis cog`` writes: the cache lsgis asked for before and after the units fix.

Before the fix lsgis passed ``GDAL_CACHEMAX=256`` to ``rasterio.Env``, which
rasterio hands to ``GDALSetCacheMax64`` as bytes: a 256-byte cache. Now it is
``lsgis._env.GDAL_CACHE_BYTES``, bytes. The old cache and two candidates are
run here, alternately, in the same session: a child process per run sets the
cache, builds the mosaic of one synthetic survey with ``--workers 1``, and
reports its peak RSS (``os.wait4``), wall and CPU time and the cache GDAL
really had.

    .venv/bin/python benchmarks/gdal_cache.py --frames 300 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys
import lsgis._env as env
from lsgis.cli.main import cli
env.GDAL_CACHE_BYTES = int(sys.argv[1])
with env.gdal_config():
    seen = env.effective_cache_bytes()
print(json.dumps({"cache_bytes": seen}), file=sys.stderr)
sys.argv = ["lsgis", *sys.argv[2:]]
cli()
"""

#: (name, cache bytes the child sets)
VARIANTS = [("before: GDAL_CACHEMAX=256 (bytes)", 256), ("after: 16 MiB (GDAL_CACHE_BYTES)", 16 << 20),
            ("256 MiB (the cap the docs described)", 256 << 20)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    a = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="lsgis-cache-") as tmp:
        tmp = Path(tmp)
        # Rendered by a child: Linux counts the memory of the process a child was forked
        # from in the child's peak RSS, so this process must stay small (no lsgis import).
        subprocess.run([sys.executable, "-m", "lsgis.cli.main", "synth", str(tmp / "survey"), "--frames",
                        str(a.frames), "-q"], check=True, stdout=subprocess.DEVNULL,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
        survey = {"navigation": tmp / "survey" / "navigation.txt", "camera": tmp / "survey" / "camera.json"}
        rows = {name: {"wall": [], "cpu": [], "rss": [], "cache": None} for name, _ in VARIANTS}
        for k in range(a.repeats):
            for name, cache in VARIANTS:
                out = tmp / f"m{k}-{cache}.tif"
                args = ["cog", str(survey["navigation"]), "--camera", str(survey["camera"]), "--crs", "EPSG:32625",
                        "-o", str(out), "--workers", "1", "-q"]
                # wait4 on our own child: its peak RSS alone (ru_maxrss, KiB on Linux)
                start = time.monotonic()
                proc = subprocess.Popen([sys.executable, "-c", CHILD, str(cache), *args],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                        env={**os.environ, "PYTHONPATH": str(ROOT)})
                err = proc.stderr.read()
                _, status, usage = os.wait4(proc.pid, 0)
                wall = time.monotonic() - start
                if status != 0:
                    raise SystemExit(f"lsgis cog failed:\n{err}")
                seen = json.loads(next(line for line in err.splitlines() if line.startswith('{"cache_bytes"')))
                rows[name]["wall"].append(wall)
                rows[name]["rss"].append(usage.ru_maxrss / 1024)
                rows[name]["cpu"].append(usage.ru_utime + usage.ru_stime)
                rows[name]["cache"] = seen["cache_bytes"]
                for f in tmp.glob(f"m{k}-{cache}*"):
                    f.unlink()
    base = VARIANTS[0][0]
    print(f"lsgis cog, {a.frames} synthetic frames 576 x 384, --workers 1, {a.repeats} runs each, alternating "
          "(medians; CPU = user + sys of the child)\n")
    print("| cache | GDAL cache (bytes) | wall s | x before | CPU s | x before | peak RSS MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, _ in VARIANTS:
        r = rows[name]
        wall, cpu, rss = (statistics.median(r[k]) for k in ("wall", "cpu", "rss"))
        print(f"| {name} | {r['cache']} | {wall:.1f} | {wall / statistics.median(rows[base]['wall']):.2f} "
              f"| {cpu:.1f} | {cpu / statistics.median(rows[base]['cpu']):.2f} | {rss:.0f} |")


if __name__ == "__main__":
    main()
