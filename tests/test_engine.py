"""The engine: same pixels for any number of workers and on dask; killed runs resume."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rasterio

from lsgis.mosaic import engine
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import mosaic_from_files

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tall_survey(tmp_path_factory):
    """Long lines, fine pixels: many tile rows, so several parts."""
    return make_survey(tmp_path_factory.mktemp("tall"), SynthOptions(
        frames=60, width=96, height=64, altitude=3.0, spacing=0.6, line_spacing=1.3, frames_per_line=30,
        attitude_deg=2, crab_deg=5))


def build(survey, out, **kw):
    return mosaic_from_files(survey["navigation"], out, crs="EPSG:32625", camera_path=survey["camera"],
                             pixel_size=0.002, **kw)


def pixels(path):
    out = []
    with rasterio.open(path) as src:
        out.append((src.read(), src.read_masks(1)))
        levels = len(src.overviews(1))
    for k in range(levels):
        with rasterio.open(path, overview_level=k) as src:
            out.append((src.read(), src.read_masks(1)))
    return out


def assert_same(a, b):
    pa, pb = pixels(a), pixels(b)
    assert len(pa) == len(pb) > 1
    for (da, ma), (db, mb) in zip(pa, pb):
        assert np.array_equal(da, db) and np.array_equal(ma, mb)


@pytest.fixture(scope="module")
def reference(tall_survey, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "one.tif"
    build(tall_survey, out, workers=1)
    return out


def test_survey_splits_into_several_parts(tall_survey, reference):
    from lsgis.core.coverage import survey_grid, tile_frames
    from lsgis.workflows import survey_from_files
    _, survey = survey_from_files(tall_survey["navigation"], "EPSG:32625", tall_survey["camera"])
    grid = survey_grid(survey, 0.002)
    assert len(engine.plan_parts(tile_frames(survey, grid), grid)) >= 3


def test_two_worker_processes_give_the_same_pixels(tall_survey, reference, tmp_path):
    build(tall_survey, tmp_path / "two.tif", workers=2)
    assert_same(reference, tmp_path / "two.tif")
    assert not engine.work_folder(tmp_path / "two.tif").exists()


def test_dask_local_cluster_gives_the_same_pixels(tall_survey, reference, tmp_path):
    import distributed
    # two threads a worker: parts that land in one process must not disturb each other
    with distributed.LocalCluster(n_workers=2, threads_per_worker=2, processes=True, dashboard_address=None) as cluster:
        build(tall_survey, tmp_path / "dask.tif", scheduler=cluster.scheduler_address)
    assert_same(reference, tmp_path / "dask.tif")


def test_unreachable_scheduler_is_a_clear_error(tall_survey, tmp_path):
    from lsgis.errors import OptionError
    with pytest.raises(OptionError, match="`scheduler`"):
        build(tall_survey, tmp_path / "x.tif", scheduler="tcp://127.0.0.1:9", scheduler_timeout=1.0)
    assert list(tmp_path.iterdir()) == []


def test_sigkill_half_way_then_resume(tall_survey, reference, tmp_path):
    out = tmp_path / "killed.tif"
    folder = engine.work_folder(out)
    cmd = [sys.executable, "-m", "lsgis.cli.main", "cog", str(tall_survey["navigation"]), "--camera",
           str(tall_survey["camera"]), "--crs", "EPSG:32625", "--pixel-size", "0.002", "-o", str(out),
           "--workers", "1"]
    proc = subprocess.Popen(cmd + ["-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(folder.glob("part*" + engine.MARKER))) < 2:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    markers = sorted(folder.glob("part*" + engine.MARKER))
    assert len(markers) >= 2, "the run finished no part before the kill"
    assert not out.exists() and not out.with_suffix(".gpkg").exists()
    before = {m: m.stat().st_mtime_ns for m in markers}

    res = subprocess.run(cmd + ["--resume", "--progress", "json"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    events = [json.loads(line) for line in res.stderr.splitlines() if line.startswith("{")]
    # the lamp correction's planning comes first; the parts' count opens the compositing
    events = [e for e in events if e["message"].startswith("compositing")]
    assert f"({len(markers)} reused)" in events[0]["message"]
    # the finished parts were not recomputed: the resumed run began with them done
    done, total = events[0]["message"].split(": ")[1].split(" ")[0].split("/")
    assert int(done) == len(markers) < int(total)
    computed = [e for e in events if e["message"].startswith("compositing: ")][1:]
    assert len(computed) == int(total) - int(done)  # one event per part computed now
    assert_same(reference, out)
    assert not folder.exists()
    assert all(not m.exists() for m in before)  # cleaned up with the folder once the COG was written


def test_resume_refuses_another_jobs_parts(tall_survey, tmp_path):
    from lsgis.errors import OptionError
    out = tmp_path / "m.tif"
    folder = engine.work_folder(out)
    folder.mkdir()
    (folder / "job.json").write_text(json.dumps({"fingerprint": "someone else"}))
    with pytest.raises(OptionError, match="different run"):
        build(tall_survey, out, resume=True)


def test_illumination_travels_to_worker_processes(tall_survey, tmp_path):
    build(tall_survey, tmp_path / "one.tif", workers=1, vignetting=True, normalise_gain=True)
    build(tall_survey, tmp_path / "two.tif", workers=2, vignetting=True, normalise_gain=True)
    assert_same(tmp_path / "one.tif", tmp_path / "two.tif")
