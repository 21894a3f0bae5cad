"""The mosaic engine: independent parts (bands of tile rows) run anywhere, resumably.

A part composites a range of tile rows and writes them, with their overview
levels, into a work folder beside the output (:class:`~lsgis.pyramid.PyramidWriter`).
Parts share nothing, so they run in this process, in local worker processes
(``workers``) or on a dask.distributed cluster (``scheduler``) with the same
result, pixel for pixel. A part is finished when its marker file exists; an
interrupted run keeps the finished parts, and ``resume`` reuses them.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import hashlib
import json
import multiprocessing
import os
import pickle
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import BadFrameWarning, ImageError, OptionError
from .grid import MosaicGrid
from .pyramid import PyramidWriter, reduce_for_pyramid

#: Tile rows per part: large enough that few frames straddle two parts (and
#: are decoded twice), small enough to spread over workers and lose little
#: to an interruption. 8 rows of 512 px are 61 m at 15 mm.
ROWS_PER_PART = 8
MARKER = ".done.json"


@dataclass
class Job:
    """Everything a part needs; pickled once per worker process."""

    survey: object
    grid: MosaicGrid
    crs: object
    blend: str
    skip_bad_frames: bool
    folder: str
    threads: int = 2
    index: dict | None = None
    illumination: object = None


def plan_parts(index: dict, grid: MosaicGrid, rows_per_part: int = ROWS_PER_PART) -> list:
    """Ranges ``(first, stop)`` of tile rows holding data, cut every ``rows_per_part`` rows."""
    rows = sorted({r for r, _ in index})
    parts, current = [], None
    for r in rows:
        if current is not None and r < current[0] + rows_per_part:
            current[1] = r + 1
        else:
            current = [r, r + 1]
            parts.append(current)
    return [tuple(p) for p in parts]


def part_stem(folder, rows) -> Path:
    return Path(folder) / f"part{rows[0]:05d}-{rows[1]:05d}.tif"


def run_part(job: Job, rows) -> dict:
    """Composite tile rows ``rows`` of ``job`` into its folder; returns the part's summary.

    The summary is written last, under a temporary name then renamed, so a
    part killed half way has no marker and is redone on resume.
    """
    from .mosaic import Compositor  # the engine is below the mosaic module

    stem = part_stem(job.folder, rows)
    compositor = Compositor(job.survey, job.grid, job.blend, job.skip_bad_frames, job.threads, job.index,
                            job.illumination)
    writer = None
    with warnings.catch_warnings():
        # Bad frames are reported once, by the caller, from the summary.
        warnings.simplefilter("ignore", BadFrameWarning)
        try:
            for window, data, mask, levels in compositor.tiles(None, reduce_for_pyramid(job.grid), range(*rows)):
                if writer is None:
                    writer = PyramidWriter(stem, job.grid, data.shape[0], data.dtype, job.crs, rows).__enter__()
                writer.write(window, data, mask, levels)
        except BaseException:
            if writer is not None:
                writer.__exit__(None, None, None)
                writer.cleanup()
            raise
    if writer is not None:
        writer.__exit__(None, None, None)
    kind = compositor.kind
    summary = {"rows": list(rows), "written": writer is not None,
               "bands": kind[0] if kind else None, "dtype": str(kind[1]) if kind else None,
               "bad": {str(k): v for k, v in compositor.bad_frames.items()},
               "first_frame": _first_good_frame(compositor, rows)}
    marker = stem.with_name(stem.name + MARKER)
    tmp = marker.with_name(marker.name + ".tmp")
    tmp.write_text(json.dumps(summary))
    os.replace(tmp, marker)
    return summary


def _first_good_frame(compositor, rows) -> int | None:
    used = {int(i) for (r, _), frames in compositor.index.items() if rows[0] <= r < rows[1] for i in frames}
    seen = sorted(used - set(compositor.bad_frames))
    return seen[0] if seen else None


_JOB = None


def _init_worker(job):
    global _JOB
    _JOB = job


def _run_in_worker(rows):
    return run_part(_JOB, rows)


def job_fingerprint(job: Job, navigation_bytes: bytes) -> str:
    """What must be equal for a resumed run to reuse parts: inputs, grid, options, version."""
    survey = job.survey
    h = hashlib.sha256()
    h.update(navigation_bytes)
    for arr in (survey.H, survey.index):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr((survey.camera, job.grid, job.crs.to_wkt(), job.blend, job.skip_bad_frames,
                   ROWS_PER_PART, __version__)).encode())
    h.update(pickle.dumps(job.illumination))  # its arrays in full (repr would elide them)
    return h.hexdigest()


def prepare_folder(folder, fingerprint: str, resume: bool) -> set:
    """Create (or, resuming, check) the work folder; returns the parts already finished.

    Raises
    ------
    OptionError
        When resuming a folder made by a different job.
    """
    folder = Path(folder)
    manifest = folder / "job.json"
    if resume and manifest.exists():
        if json.loads(manifest.read_text()).get("fingerprint") != fingerprint:
            raise OptionError(f"--resume: {folder} holds parts of a different run (other inputs or "
                              "options); run without --resume to start again")
        done = set()
        for marker in folder.glob("part*" + MARKER):
            done.add(tuple(json.loads(marker.read_text())["rows"]))
        return done
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    manifest.write_text(json.dumps({"fingerprint": fingerprint}))
    return set()


def load_summary(folder, rows) -> dict:
    stem = part_stem(folder, rows)
    return json.loads(stem.with_name(stem.name + MARKER).read_text())


def run_parts(job: Job, parts: list, done: set, workers: int | None = None, scheduler: str | None = None,
              progress=None) -> list:
    """Run the parts not in ``done``; returns every part's summary, in part order.

    ``workers`` local processes (default: all cores; 1 runs here), or the
    dask.distributed cluster at ``scheduler``. Workers must see the frames and
    ``job.folder`` at the same paths.
    """
    todo = [p for p in parts if p not in done]
    finished = len(parts) - len(todo)

    def report():
        if progress is not None:
            progress(finished / max(len(parts), 1), f"compositing: {finished}/{len(parts)} parts"
                     + (f" ({len(done)} reused)" if done else ""))

    report()
    workers = workers or os.cpu_count() or 1
    if scheduler is not None:
        for _ in _run_dask(job, todo, scheduler):
            finished += 1
            report()
    elif workers == 1 or len(todo) <= 1:
        local = Job(**{**job.__dict__, "threads": max(workers, 1)})
        for rows in todo:
            run_part(local, rows)
            finished += 1
            report()
    else:
        # spawn, not fork: the parent may hold GDAL state and threads.
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx,
                                                    initializer=_init_worker, initargs=(job,)) as pool:
            futures = [pool.submit(_run_in_worker, rows) for rows in todo]
            try:
                for future in concurrent.futures.as_completed(futures):
                    future.result()
                    finished += 1
                    report()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    return [load_summary(job.folder, rows) for rows in parts]


def _run_dask(job, todo, scheduler):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise OptionError("--scheduler: dask.distributed is not installed (pip install 'lsgis[dask]')") from None
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise OptionError(f"--scheduler: cannot reach {scheduler}: {exc}") from None
    with client:
        remote_job = client.scatter(job, broadcast=True)
        futures = client.map(run_part, [remote_job] * len(todo), todo, pure=False)
        for future in as_completed(futures):
            future.result()
            yield future


def check_kinds(summaries: list, survey) -> tuple:
    """The (bands, dtype) every part saw; frames of another kind are an error naming one."""
    kinds = {(s["bands"], s["dtype"]) for s in summaries if s["written"]}
    if len(kinds) > 1:
        first = min((s for s in summaries if s["written"]), key=lambda s: s["first_frame"])
        other = next(s for s in summaries if s["written"] and (s["bands"], s["dtype"]) != (first["bands"], first["dtype"]))
        i = other["first_frame"]
        nav = survey.nav
        raise ImageError(nav.source, f"image {nav.paths[i]}: {other['bands']} band(s) of {other['dtype']}, "
                         f"the survey's first frame has {first['bands']} of {first['dtype']}",
                         line=int(nav.lines[i]), field="image")
    return kinds.pop() if kinds else None


def work_folder(mosaic_path) -> Path:
    """Where a run keeps its parts: a hidden folder beside the mosaic."""
    mosaic_path = Path(mosaic_path)
    return mosaic_path.with_name(f".{mosaic_path.name}.lsgis-work")


def remove_folder(folder):
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(folder)
