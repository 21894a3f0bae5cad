"""Faults injected into real runs: SIGKILL, a full disk, a read-only folder, concurrent runs.

Promise checked each time: nothing at the final output paths unless the run
succeeded, temporaries cleaned up (by the failed run, or by the next one
after a SIGKILL), a clear one-line error, and a re-run (or ``--resume``)
that completes with the result of an uninterrupted run.

The kills are placed by the run's own progress events (``--progress json``),
not by timing. Full disks and read-only folders are real where the machine
allows an unprivileged mount namespace (``unshare -rm``: a small tmpfs, a
read-only bind mount), and faked at the write layer (monkeypatch) everywhere.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import warnings

import numpy as np
import pyogrio.raw
import pytest
import rasterio
import rasterio.errors

from lsgis.io.output import OutputSet, remove_stale_temporaries, temporary_name
from lsgis.testing.synth import SynthOptions, make_survey

from .reliability import (
    CRS,
    LSGIS,
    Workspace,
    assert_clean_failure,
    can_unshare,
    in_namespace,
    invoke,
    leftovers,
    run_lsgis,
    snapshot,
)

# `make test-fast` skips these: each fault is injected into a whole run (kills, full disks, read-only folders).
pytestmark = pytest.mark.slow

#: One 300-frame line rendered at 4 mm: a 624 x 22838 px mosaic in 6 parts, 2-3 s a run.
LONG = SynthOptions(frames=300, width=64, height=48, altitude=3.0, spacing=0.3, line_spacing=1.2,
                    frames_per_line=300, truth=False, texture_size=512)
needs_namespace = pytest.mark.skipif(not can_unshare(), reason="no unprivileged mount namespace (unshare -rm)")


@pytest.fixture(scope="module")
def long_survey(tmp_path_factory):
    """The long survey and its uninterrupted mosaic and export, to compare interrupted runs with."""
    folder = tmp_path_factory.mktemp("long")
    s = make_survey(folder / "survey", LONG)
    ref = folder / "reference"
    args = cog_args(s, ref / "m.tif")
    assert run_lsgis(args + ["-q"]).returncode == 0
    assert run_lsgis(export_args(ref / "m.tif", ref / "area.tif") + ["-q"]).returncode == 0
    return s, ref


def cog_args(s, output):
    return ["cog", s["navigation"], "--camera", s["camera"], "--crs", CRS, "--pixel-size", "0.004", "-o", output]


def export_args(mosaic, output):
    return ["export", mosaic, "--window", "0", "0", "600", "22000", "-o", output]


def kill_at(args, message: str):
    """Start ``lsgis args --progress json``, SIGKILL it at the first event whose message starts with ``message``."""
    child = subprocess.Popen(LSGIS + [str(a) for a in args] + ["--progress", "json"], stderr=subprocess.PIPE,
                             stdout=subprocess.DEVNULL, text=True)
    seen = []
    for line in child.stderr:
        if line.startswith("{"):
            seen.append(json.loads(line)["message"])
            if seen[-1].startswith(message):
                child.send_signal(signal.SIGKILL)
                break
    child.stderr.close()
    assert child.wait() == -signal.SIGKILL, f"the run ended before the kill: {seen}"
    return seen


def same_raster(a, b):
    with rasterio.open(a) as x, rasterio.open(b) as y:
        return (x.transform == y.transform and np.array_equal(x.read(), y.read())
                and np.array_equal(x.dataset_mask(), y.dataset_mask()))


def same_footprints(a, b):
    _, _, ga, fa = pyogrio.raw.read(a, layer="footprints")
    _, _, gb, fb = pyogrio.raw.read(b, layer="footprints")
    return list(ga) == list(gb) and all(np.array_equal(x, y) for x, y in zip(fa, fb))


# ----------------------------------------------------------------------------- SIGKILL


def test_sigkill_while_compositing_then_resume(long_survey, tmp_path):
    s, ref = long_survey
    out = tmp_path / "out" / "m.tif"
    kill_at(cog_args(s, out), "compositing: 2/")
    names = leftovers(out.parent)
    assert not {"m.tif", "m.gpkg", "m.coverage.tif"} & set(names), names
    assert any(n.endswith(".done.json") for n in names), names  # finished parts kept for --resume
    child = run_lsgis(cog_args(s, out) + ["--resume", "--progress", "json"])
    assert child.returncode == 0, child.stderr
    assert "reused" in child.stderr
    assert leftovers(out.parent) == ["m.coverage.tif", "m.gpkg", "m.tif"]
    assert same_raster(out, ref / "m.tif") and same_footprints(out.with_suffix(".gpkg"), ref / "m.gpkg")


@pytest.mark.parametrize("stage", ["writing COG", "writing coverage"])
def test_sigkill_while_writing_then_rerun(long_survey, tmp_path, stage):
    s, ref = long_survey
    out = tmp_path / "out" / "m.tif"
    kill_at(cog_args(s, out), stage)
    names = leftovers(out.parent)
    assert not {"m.tif", "m.gpkg", "m.coverage.tif"} & set(names), names
    if stage == "writing coverage":  # the COG is whole and the GeoPackage half written, both as temporaries
        assert sum(".lsgis-" in n and ".tmp." in n for n in names) >= 2, names
    child = run_lsgis(cog_args(s, out) + ["-q"])
    assert child.returncode == 0, child.stderr
    assert leftovers(out.parent) == ["m.coverage.tif", "m.gpkg", "m.tif"]  # the next run removed them
    assert same_raster(out, ref / "m.tif") and same_footprints(out.with_suffix(".gpkg"), ref / "m.gpkg")


def test_sigkill_during_export_then_rerun(long_survey, tmp_path):
    _, ref = long_survey
    out = tmp_path / "out" / "area.tif"
    kill_at(export_args(ref / "m.tif", out), "exported 1024/")
    names = leftovers(out.parent)
    assert not {"area.tif", "area.tfw", "area.prj"} & set(names), names
    assert names, "the export had started writing"
    child = run_lsgis(export_args(ref / "m.tif", out) + ["-q"])
    assert child.returncode == 0, child.stderr
    assert leftovers(out.parent) == ["area.prj", "area.tfw", "area.tif"]
    assert same_raster(out, ref / "area.tif")
    assert (out.with_suffix(".tfw")).read_text() == (ref / "area.tfw").read_text()


#: A small drifting survey for ``lsgis optimize`` (tests/test_optimize.py's SMALL).
DRIFT = SynthOptions(frames=40, width=192, height=128, altitude=4.0, spacing=1.0, line_spacing=2.0, nav_drift=1.0,
                     heading_noise_deg=2.0, seed=5, truth=False)


@pytest.mark.parametrize("stage", ["round 1: registered 20/", "alignment: iteration 2"])
def test_sigkill_during_optimize_then_rerun(tmp_path, stage):
    s = make_survey(tmp_path / "drift", DRIFT)
    out = tmp_path / "out"

    def args(folder):
        return ["optimize", s["navigation"], "--camera", s["camera"], "--crs", CRS, "--nav-sigma", "1",
                "--rounds", "1", "-o", folder / "opt.txt", "--report", folder / "report.gpkg"]

    seen = kill_at(args(out), stage)
    assert seen[-1].startswith(stage)
    assert not {"opt.txt", "report.gpkg"} & set(leftovers(out)), leftovers(out)
    child = run_lsgis(args(out) + ["-q"])
    assert child.returncode == 0, child.stderr
    assert leftovers(out) == ["opt.txt", "report.gpkg"]
    reference = run_lsgis(args(tmp_path / "ref") + ["-q"])
    assert reference.returncode == 0, reference.stderr
    got = np.loadtxt(out / "opt.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6))
    want = np.loadtxt(tmp_path / "ref" / "opt.txt", skiprows=1, usecols=(1, 2, 3, 4, 5, 6))
    assert np.abs(got - want).max() < 1e-3  # the same solution (registration is seeded, up to thread order)


def test_stale_temporaries_of_live_processes_are_kept(tmp_path):
    final = tmp_path / "m.tif"
    mine = temporary_name(final)
    mine.write_bytes(b"a concurrent run's")
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = final.with_name(f".m.lsgis-{gone.pid}-0123abcd.tmp.tif")
    dead.write_bytes(b"a killed run's")
    other = tmp_path / ".n.lsgis-1-0123abcd.tmp.tif"  # another output's
    other.write_bytes(b"")
    assert remove_stale_temporaries(tmp_path) == [dead]
    assert mine.exists() and other.exists() and not dead.exists()


def test_replacing_an_output_removes_the_old_outputs_sidecars(tmp_path):
    """A client's statistics of the old file (QGIS writes m.tif.aux.xml) must not describe the new one."""
    final, kept = tmp_path / "m.tif", tmp_path / "m.png.aux.xml"
    final.write_bytes(b"old")
    for suffix in (".aux.xml", ".ovr", ".msk"):
        final.with_name(final.name + suffix).write_text("old statistics")
    kept.write_text("another output's")
    png, png_aux = tmp_path / "e.png", tmp_path / "e.png.aux.xml"
    with OutputSet() as out:
        out.add(final).write_bytes(b"new")
        out.add(png).write_bytes(b"png")
        out.add(png_aux).write_text("<PAMDataset/>")  # a sidecar that is part of the output set stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.png", "e.png.aux.xml", "m.png.aux.xml", "m.tif"]
    assert final.read_bytes() == b"new" and png_aux.read_text() == "<PAMDataset/>"


def test_a_failed_output_leaves_the_old_outputs_sidecars(tmp_path):
    final = tmp_path / "m.tif"
    final.write_bytes(b"old")
    aux = final.with_name("m.tif.aux.xml")
    aux.write_text("old statistics")
    with pytest.raises(RuntimeError):
        with OutputSet() as out:
            out.add(final).write_bytes(b"half")
            raise RuntimeError("disk full")
    assert final.read_bytes() == b"old" and aux.read_text() == "old statistics"


# ----------------------------------------------------------------------------- full disk

def navjoin_args(w, output) -> list:
    """A two-sample navigation series and one image between them, joined into ``output``."""
    series = w.write("n.csv", "time,x,y,altitude,heading,pitch,roll\n838083600,1,2,8,0,0,0\n838083601,1,2,8,0,0,0\n")
    return ["navjoin", str(series), "--images", str(w.write("l.txt", "a.png 838083600.5\n")), "-o", str(output), "-q"]


FULL_DISK = [
    ("cog", lambda w, d: w.cog(output=d / "m.tif")),
    ("footprints", lambda w, d: w.footprints(output=d / "f.gpkg")),
    ("export-tif", lambda w, d: w.export("--window", "0", "0", "135", "111", output=d / "a.tif")),
    ("export-png", lambda w, d: w.export("--window", "0", "0", "135", "111", output=d / "a.png")),
    ("compare", lambda w, d: w.compare(output=d / "d.tif")),
    ("gmml", lambda w, d: w.gmml_cmd(output=d / "s.gmml")),
    ("select", lambda w, d: w.select(output=d / "s.txt")),
    ("navjoin", lambda w, d: navjoin_args(w, d / "n.txt")),
]


#: Outputs larger than a page: on an empty one-page tmpfs they fill it half way through.
FILL_UP = {"cog", "footprints", "export-tif", "export-png", "compare"}


FULL_DISK_RUNS = [(n, b, when) for when in ("full-from-the-start", "fills-while-writing") for n, b in FULL_DISK
                  if when == "full-from-the-start" or n in FILL_UP]


@needs_namespace
@pytest.mark.parametrize("name,build,when", FULL_DISK_RUNS, ids=[f"{n}-{when}" for n, _, when in FULL_DISK_RUNS])
def test_full_disk_tmpfs(tiny_template, tmp_path, name, build, when):
    w, disk = Workspace(tiny_template, tmp_path), folder_in(tmp_path, "disk")
    args = build(w, disk)
    before = snapshot(w.inp)
    # One page of tmpfs; the listing is taken before the namespace (and the tmpfs) goes.
    fill = f" && head -c 4096 /dev/zero > {disk}/full" if when == "full-from-the-start" else ""
    child = in_namespace(f"mount -t tmpfs -o size=4k tmpfs {disk}{fill}", args, after=f"ls -A {disk}")
    assert child.returncode == 1, child.stdout + child.stderr
    lines = child.stderr.strip().splitlines()
    assert lines[-1].startswith("lsgis: error: ") and "Traceback" not in child.stderr, child.stderr
    assert "no space left" in lines[-1].lower(), lines[-1]
    # Only GDAL's own complaints come before lsgis's line (docs/reliability.md).
    assert all("No space left on device" in line for line in lines[:-1]), lines
    left = child.stdout.split("@@", 1)[1].split()
    assert left == (["full"] if fill else []), f"temporaries left on the full disk: {left}"
    assert snapshot(w.inp) == before


def folder_in(tmp_path, name, *files):
    """A fresh folder (to mount something on), holding ``files``."""
    folder = tmp_path / name
    folder.mkdir()
    for f in files:
        (folder / f).write_text("already here")
    return folder


def _enospc(*_args, **_kw):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_full_disk_while_writing_the_cog(tiny_template, tmp_path, monkeypatch, capfd):
    import lsgis.mosaic.cog

    def half_then_full(src, dst, **kw):  # GDAL's copy stopped by the disk, half a file written
        with open(dst, "wb") as f:
            f.write(b"II*\x00" + b"\0" * 4096)
        raise rasterio.errors.RasterioIOError("TIFFAppendToStrip:Write error at scanline 0")

    monkeypatch.setattr(lsgis.mosaic.cog.rasterio.shutil, "copy", half_then_full)
    monkeypatch.setattr("lsgis.io.output.shutil.disk_usage", lambda _p: type("U", (), {"free": 0})())
    w = Workspace(tiny_template, tmp_path)
    capfd.readouterr()
    result = invoke(w.cog())
    assert_clean_failure(result, capfd.readouterr().err, ("cannot write COG", "Write error"))
    assert leftovers(w.out) == []


@pytest.mark.parametrize("command", ["select", "gmml", "navjoin"])
def test_full_disk_at_the_python_write_layer(tiny_template, tmp_path, monkeypatch, capfd, command):
    w = Workspace(tiny_template, tmp_path)
    args = {"select": w.select, "gmml": w.gmml_cmd, "navjoin": lambda: navjoin_args(w, w.out / "n.txt")}[command]()
    real_write_text = type(w.nav).write_text

    def write_text(self, *a, **kw):  # a temporary that gets half its text, then ENOSPC
        if ".lsgis-" in self.name:
            real_write_text(self, "half")
            _enospc()
        return real_write_text(self, *a, **kw)

    monkeypatch.setattr(type(w.nav), "write_text", write_text)
    words = ("cannot write", "No space left on device")
    if command == "gmml":  # lxml writes itself, and says IO_ENOSPC
        from lxml import etree

        import lsgis.io.gmml

        real_tree = lsgis.io.gmml.gmml_tree

        class Full:
            def __init__(self, tree):
                self.tree = tree

            def write(self, path, **kw):
                self.tree.write(path, **kw)
                raise etree.SerialisationError("IO_ENOSPC")

        monkeypatch.setattr(lsgis.io.gmml, "gmml_tree", lambda *a, **kw: Full(real_tree(*a, **kw)))
        monkeypatch.setattr("lsgis.io.output.shutil.disk_usage", lambda _p: type("U", (), {"free": 0})())
        words = ("cannot write: no space left on the device", "IO_ENOSPC")
    before = snapshot(w.inp)
    capfd.readouterr()
    result = invoke(args)
    assert_clean_failure(result, capfd.readouterr().err, words)
    assert leftovers(w.out) == [] and snapshot(w.inp) == before


# ----------------------------------------------------------------------------- read-only folders

READ_ONLY = [
    ("cog", lambda w, d: w.cog(output=d / "m.tif")),
    ("cog-gmml", lambda w, d: ["cog", "--gmml", str(w.gmml), "-o", str(d / "m.tif"), "-q"]),
    ("footprints", lambda w, d: w.footprints(output=d / "f.gpkg")),
    ("select", lambda w, d: w.select(output=d / "s.txt")),
    ("gmml", lambda w, d: w.gmml_cmd(output=d / "s.gmml")),
    ("export", lambda w, d: w.export("--window", "0", "0", "5", "5", output=d / "a.tif")),
    ("compare", lambda w, d: w.compare(output=d / "d.tif")),
    ("frames", lambda w, d: w.frames("--index", "0", "--frames-dir", str(d / "g"), "--navigation", str(w.nav),
                                     "--camera", str(w.camera))),
    ("navjoin", lambda w, d: navjoin_args(w, d / "n.txt")),
]


@needs_namespace
@pytest.mark.parametrize("name,build", READ_ONLY, ids=[n for n, _ in READ_ONLY])
def test_read_only_folder_is_refused_before_any_work(tiny_template, tmp_path, name, build):
    w, folder = Workspace(tiny_template, tmp_path), folder_in(tmp_path, "ro", "keep.txt")
    before = snapshot(folder)
    args = [a for a in build(w, folder) if a != "-q"] + ["--progress", "json"]
    child = in_namespace(f"mount --bind {folder} {folder} && mount -o remount,ro,bind {folder}", args)
    assert child.returncode == 1, child.stderr
    lines = child.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: "), child.stderr  # no progress event: no work
    assert "not writable" in lines[0] or "Read-only file system" in lines[0], lines[0]
    assert snapshot(folder) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a folder whatever its mode")
def test_read_only_folder_by_permissions(tiny_template, tmp_path, capfd):
    w, folder = Workspace(tiny_template, tmp_path), folder_in(tmp_path, "ro")
    folder.chmod(0o555)
    try:
        capfd.readouterr()
        result = invoke(w.cog(output=folder / "m.tif"))
        assert_clean_failure(result, capfd.readouterr().err, ("not writable",))
        assert leftovers(folder) == []
    finally:
        folder.chmod(0o755)


def test_read_only_folder_checked_before_decoding(tiny_template, tmp_path, monkeypatch, capfd):
    import lsgis.mosaic.compositor

    def no_work(*_a, **_kw):
        raise AssertionError("a frame was decoded before the output was checked")

    w = Workspace(tiny_template, tmp_path)
    w.out.mkdir()
    access = os.access
    monkeypatch.setattr(lsgis.mosaic.compositor, "read_frame", no_work)
    monkeypatch.setattr(os, "access", lambda path, mode: access(path, mode) and os.path.realpath(path) != str(w.out))
    capfd.readouterr()
    result = invoke(w.cog())
    assert_clean_failure(result, capfd.readouterr().err, ("output folder", "is not writable"))


# ----------------------------------------------------------------------------- concurrency and outputs over inputs


def test_two_concurrent_runs_into_different_outputs(long_survey, tmp_path):
    s, ref = long_survey
    outs = [tmp_path / "out" / "a.tif", tmp_path / "out" / "b.tif"]
    (tmp_path / "out").mkdir()
    children = [subprocess.Popen(LSGIS + [str(a) for a in cog_args(s, o)] + ["-q"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True) for o in outs]
    errors = [c.communicate()[1] for c in children]
    assert [c.returncode for c in children] == [0, 0], errors
    assert leftovers(tmp_path / "out") == ["a.coverage.tif", "a.gpkg", "a.tif",
                                           "b.coverage.tif", "b.gpkg", "b.tif"]
    for o in outs:
        assert same_raster(o, ref / "m.tif") and same_footprints(o.with_suffix(".gpkg"), ref / "m.gpkg")


OVER_INPUTS = [
    ("cog-symlink-to-navigation", lambda w: w.cog(output=symlink(w, "link.txt", w.nav))),
    ("cog-dotted-path-to-camera", lambda w: w.cog(output=w.inp / "images" / ".." / "camera.json")),
    ("cog-frame-by-symlinked-folder", lambda w: w.cog(output=symlink(w, "pics", w.inp / "images") / "frame_00002.png")),
    ("footprints-symlink-to-camera", lambda w: w.footprints(output=symlink(w, "c.gpkg", w.camera))),
    ("select-dotted-path", lambda w: w.select(output=w.inp / "." / "navigation.txt")),
    ("export-symlink-to-mosaic", lambda w: w.export("--window", "0", "0", "5", "5",
                                                    output=symlink(w, "l.tif", w.mosaic))),
    ("compare-changes-over-b", lambda w: w.compare("--changes", str(w.mosaic))),
    ("gmml-over-the-gmml-of-cog", lambda w: ["cog", "--gmml", str(w.gmml), "-o", str(w.gmml), "-q"]),
]


def symlink(w, name, target):
    link = w.inp / name
    link.symlink_to(target)
    return link


@pytest.mark.parametrize("name,build", OVER_INPUTS, ids=[n for n, _ in OVER_INPUTS])
def test_output_equal_to_an_input_is_refused(tiny_template, tmp_path, capfd, name, build):
    w = Workspace(tiny_template, tmp_path)
    args = build(w)
    before = snapshot(w.inp)
    capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = invoke(args)
    assert_clean_failure(result, capfd.readouterr().err, ("output would overwrite the",))
    assert snapshot(w.inp) == before
