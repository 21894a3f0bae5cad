"""HTTP requests GDAL makes to open and read a COG over ``/vsicurl/``, with and without EMPTY_DIR.

A mosaic COG (from a small synthetic survey) is served on 127.0.0.1 by
Python's ``http.server`` with byte ranges added (the stock handler ignores
``Range``, which no COG reader can use). A fresh child process per run opens
the COG through rasterio, reads its statistics, one overview and one
full-resolution window, with GDAL's defaults or with
``GDAL_DISABLE_READDIR_ON_OPEN=EMPTY_DIR``; the server's log counts the
requests. Loopback only; each child has a time limit.

    .venv/bin/python benchmarks/http_requests.py --repeats 3
"""

from __future__ import annotations

import argparse
import collections
import http.server
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import sys, rasterio
from rasterio.windows import Window
url = sys.argv[1]
with rasterio.open(url) as src:
    src.tags(1)
    src.read(1, out_shape=(max(1, src.height // 4), max(1, src.width // 4)))
    src.read(window=Window(src.width // 2, src.height // 2, 256, 256))
"""

#: (name, environment added for the child)
VARIANTS = [("GDAL defaults", {}), ("GDAL_DISABLE_READDIR_ON_OPEN=EMPTY_DIR",
                                    {"GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR"})]


class RangeHandler(http.server.SimpleHTTPRequestHandler):
    """``http.server``'s file handler, answering ``Range: bytes=a-b`` with 206 and logging each request."""

    log = None

    def send_head(self):
        m = re.fullmatch(r"bytes=(\d+)-(\d*)", self.headers.get("Range", ""))
        path = Path(self.translate_path(self.path))
        if not m or not path.is_file():
            return super().send_head()
        size = path.stat().st_size
        start = int(m.group(1))
        end = min(int(m.group(2)) if m.group(2) else size - 1, size - 1)
        f = open(path, "rb")
        f.seek(start)
        self.send_response(206)
        self.send_header("Content-Type", "image/tiff")
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        self._remaining = end - start + 1
        return f

    def copyfile(self, source, outputfile):
        remaining = getattr(self, "_remaining", None)
        if remaining is None:
            return super().copyfile(source, outputfile)
        outputfile.write(source.read(remaining))
        self._remaining = None

    def log_request(self, code="-", size="-"):
        self.log.append((self.command, self.path, int(code) if str(code).isdigit() else code))

    def log_message(self, *args):
        pass


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    a = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory(prefix="lsgis-http-") as tmp:
        tmp = Path(tmp)
        subprocess.run([sys.executable, "-m", "lsgis.cli.main", "synth", str(tmp / "survey"), "--frames", "48", "-q"],
                       check=True, stdout=subprocess.DEVNULL, env=env)
        served = tmp / "served"
        subprocess.run([sys.executable, "-m", "lsgis.cli.main", "cog", str(tmp / "survey" / "navigation.txt"),
                        "--camera", str(tmp / "survey" / "camera.json"), "--crs", "EPSG:32625", "-o",
                        str(served / "m.tif"), "-q"], check=True, stdout=subprocess.DEVNULL, env=env)
        log = []
        handler = type("Logged", (RangeHandler,), {"log": log})
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), partial(handler, directory=str(served)))
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        url = f"/vsicurl/http://127.0.0.1:{server.server_address[1]}/m.tif"
        results = {}
        try:
            for _ in range(a.repeats):
                for name, extra in VARIANTS:
                    log.clear()
                    subprocess.run([sys.executable, "-c", CHILD, url], check=True, timeout=60, env={**env, **extra})
                    results.setdefault(name, []).append(list(log))
        finally:
            server.shutdown()
            server.server_close()
        files = sorted(p.name for p in served.iterdir())
    print(f"Served folder: {files}; {a.repeats} fresh processes per variant; requests per run:\n")
    print("| variant | requests (median) | on m.tif | on other paths (404s: sidecars, listings) |")
    print("|---|---:|---:|---|")
    for name, runs in results.items():
        counts = sorted(len(r) for r in runs)
        last = runs[-1]
        on_file = sum(1 for _, p, _ in last if p == "/m.tif")
        others = collections.Counter(f"{c} {p} {s}" for c, p, s in last if p != "/m.tif")
        print(f"| {name} | {counts[len(counts) // 2]} | {on_file} | "
              f"{'; '.join(f'{k} x{v}' for k, v in sorted(others.items())) or 'none'} |")
    print("\nLast run's requests:", json.dumps({name: runs[-1] for name, runs in results.items()}))


if __name__ == "__main__":
    main()
