"""Load: 20,000 frames with 1% bad ones, and navigation files read as streams.

The 20k-frame survey has LUSTRE'96's size in frames (20,823) with 32 x 24 px
frames, so the whole run takes seconds (docs/reliability.md has the times):
``lsgis cog --skip-bad-frames`` must complete and list exactly the 200 bad
frames, each with its reason, and the GeoPackage must hold exactly the others.
"""

from __future__ import annotations

import re
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pyogrio.raw
import pytest

import lsgis.io.navigation as navigation
from lsgis.io.navigation import read_navigation
from lsgis.testing.synth import SynthOptions, make_survey

from .reliability import CRS, run_lsgis

# `make test-fast` skips these: surveys of 20,000 frames and long files.
pytestmark = pytest.mark.slow

FRAMES = 20_000
#: Bad frame kinds, 50 of each (1% in all), and the words their listing must hold.
BAD = {"missing": "not found", "truncated": "damaged or truncated PNG", "size": "16x12 pixels, the camera is 32x24",
       "horizon": "sees the horizon"}


@pytest.fixture(scope="module")
def large_survey(tmp_path_factory):
    s = make_survey(tmp_path_factory.mktemp("load") / "survey",
                    SynthOptions(frames=FRAMES, width=32, height=24, altitude=3.0, spacing=0.8, line_spacing=1.0,
                                 frames_per_line=200, truth=False, texture_size=256))
    rng = np.random.default_rng(7)
    chosen = rng.choice(FRAMES, size=4 * 50, replace=False)
    expected = {}
    lines = s["navigation"].read_text().splitlines()
    for kind, frames in zip(BAD, np.split(chosen, 4)):
        for i in map(int, frames):
            image = s["dir"] / "images" / f"frame_{i:05d}.png"
            if kind == "missing":
                image.unlink()
            elif kind == "truncated":
                image.write_bytes(image.read_bytes()[:60])
            elif kind == "size":
                image.write_bytes(cv2.imencode(".png", np.zeros((12, 16), np.uint8))[1].tobytes())
            else:
                row = lines[i + 1].split()
                row[5] = "1.4"  # pitch, radians: the view reaches the horizon
                lines[i + 1] = " ".join(row)
            expected[i + 2] = kind  # navigation line of frame i (the header is line 1)
    s["navigation"].write_text("\n".join(lines) + "\n")
    return s, expected


@pytest.mark.slow
def test_20k_frames_with_1_percent_bad_complete_with_the_exact_list(large_survey, tmp_path):
    s, expected = large_survey
    out = tmp_path / "out" / "m.tif"
    child = run_lsgis(["cog", s["navigation"], "--camera", s["camera"], "--crs", CRS, "--pixel-size", "0.2",
                       "--skip-bad-frames", "-o", out, "-q"])
    assert child.returncode == 0, child.stderr[-2000:]
    lines = child.stderr.splitlines()
    assert f"lsgis: skipped {len(expected)} bad frame(s):" in lines
    listed = [line for line in lines if line.startswith("  ")]
    found = {}
    for line in listed:
        m = re.search(r"navigation\.txt, line (\d+), field '(\w+)': (.*)", line)
        assert m, line
        found[int(m.group(1))] = m.group(3)
    assert len(found) == len(listed) == len(expected)  # each bad frame once
    assert set(found) == set(expected)
    for line, kind in expected.items():
        assert BAD[kind] in found[line], (line, kind, found[line])
    meta, _, geometry, fields = pyogrio.raw.read(out.with_suffix(".gpkg"), layer="footprints")
    index = dict(zip(meta["fields"], fields))["index"]
    assert len(geometry) == FRAMES - len(expected)
    assert set(index.tolist()) == set(range(FRAMES)) - {line - 2 for line in expected}


def _write_navigation(path: Path, rows: int) -> Path:
    with open(path, "w") as f:
        f.write("Image Path UTMX UTMY Altitude Heading Pitch Roll\n")
        f.writelines(f"images/frame_{i:08d}.png {564300 + i * 0.01:.4f} 4127100.0000 2.934111 0.1 0.01 -0.01\n"
                     for i in range(rows))
    return path


def test_navigation_is_read_as_a_stream(tmp_path, monkeypatch):
    path = _write_navigation(tmp_path / "nav.txt", 50_000)
    # Never the whole file at once...
    for name in ("read_bytes", "read_text"):
        monkeypatch.setattr(Path, name, lambda self, *a, **kw: pytest.fail(f"the whole file was read ({name})"))
    # ... and at most one block of rows pending.
    monkeypatch.setattr(navigation, "BLOCK_ROWS", 1024)
    tracemalloc.start()
    try:
        nav = read_navigation(path)
        kept, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(nav) == 50_000 and nav.lines[-1] == 50_001 and nav.x[-1] == pytest.approx(564300 + 499.99)
    # Beyond what it returns, reading took less than half the file's size (a whole-file reader: twice it).
    assert peak - kept < 0.5 * path.stat().st_size, (peak, kept, path.stat().st_size)


def test_a_bad_row_deep_in_a_long_file_names_its_line(tmp_path):
    path = _write_navigation(tmp_path / "nav.txt", 200_000)
    with open(path, "a") as f:
        f.write("images/last.png 564300 4127100 nan 0 0 0\n")
    with pytest.raises(navigation.NavigationError, match=r"line 200002, field 'altitude'"):
        read_navigation(path)
