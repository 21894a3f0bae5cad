"""The repository stands alone: no file it tracks points outside it, or at an issue tracker a clone cannot see."""

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Upstream projects whose own public issues may be cited ("pyproj issues #1509").
UPSTREAM = re.compile(r"(pyproj|gdal|rasterio|opencv|qgis|numpy|shapely|pyogrio|click|dask|proj|geos|github)",
                      re.IGNORECASE)
#: The folders beside a checkout that a clone does not have (spelt in parts, so this file does not name them whole).
SIBLINGS = ("sha" + "red", ".lib" + "rary")
OUTSIDE = re.compile("|".join(re.escape("../" + name) for name in SIBLINGS))
ISSUE = re.compile(r"\b[Ii]ssues? ?#?\d+\b")
THIS_FILE = Path(__file__).resolve()


#: Folders that are not the project's own text (made by the build, the venvs, the benchmarks), for a tree
#: without git (a copied checkout, or a machine without git).
NOT_OURS = {".git", ".cache", "build", "dist", "node_modules", "data", "__pycache__", ".pytest_cache"}


def tracked_text_files():
    try:
        names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        names = names.splitlines()
    except (OSError, subprocess.CalledProcessError):
        names = []
        for folder, dirs, files in os.walk(ROOT):  # pruned: never into the venvs or the chroots under .cache
            dirs[:] = [d for d in dirs
                       if d not in NOT_OURS and not d.startswith(".venv") and not d.endswith(".egg-info")]
            names += [str((Path(folder) / f).relative_to(ROOT)) for f in files]
    assert len(names) > 100, names  # the repository, not an empty listing
    for name in names:
        path = ROOT / name
        if path.resolve() == THIS_FILE or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:4096]:
            continue  # binary
        yield name, data.decode("utf-8", errors="replace")


def test_no_file_points_outside_the_repository_or_at_its_issues():
    found = []
    for name, text in tracked_text_files():
        for k, line in enumerate(text.splitlines(), start=1):
            if OUTSIDE.search(line):
                found.append(f"{name}:{k}: {line.strip()[:100]}")
            for m in ISSUE.finditer(line):
                if not UPSTREAM.search(line[max(0, m.start() - 30):m.start()]):
                    found.append(f"{name}:{k}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


def test_the_check_finds_what_it_looks_for():
    assert OUTSIDE.search(f"see ../{SIBLINGS[0]}/spec/geometry.md") and ISSUE.search("as issue 12 asks")
    assert not UPSTREAM.search("the seed's") and UPSTREAM.search("pyproj issues ")
