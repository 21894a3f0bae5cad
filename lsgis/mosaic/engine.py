"""The mosaic engine: independent parts (bands of tile rows) run anywhere, resumably.

A part composites a range of tile rows and writes them, with their overview
levels, into a work folder beside the output (:class:`~lsgis.mosaic.pyramid.PyramidWriter`).
Parts share nothing, so they run in this process, in local worker processes
(``workers``) or on a dask.distributed cluster (``scheduler``) with the same
result, pixel for pixel. A part is finished when its marker file exists; an
interrupted run keeps the finished parts, and ``resume`` reuses them. Each
part also keeps its seamline pieces (:mod:`lsgis.mosaic.seamlines`), written before
its marker, so they are reused with it.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import hashlib
import json
import multiprocessing
import os
import pickle
import shutil
import signal
import sys
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lsgis import __version__
from lsgis._env import gdal_options, limit_blas_threads, limit_opencv_threads
from lsgis.core.grid import MosaicGrid
from lsgis.errors import BadFrameWarning, ImageError, OptionError
from lsgis.mosaic.blend import BLEND_METHODS
from lsgis.mosaic.compositor import Compositor
from lsgis.mosaic.parts import part_seamlines, part_stem
from lsgis.mosaic.pyramid import PyramidWriter, reduce_for_pyramid
from lsgis.mosaic.seamlines import PartSeamlines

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
    #: Vectorise the labels into seamline pieces (off only to measure what they cost).
    seamlines: bool = True
    #: Histogram the valid pixels for the COG's statistics (off only to measure what they cost).
    statistics: bool = True
    #: Frames the planning pass decoded, read instead of decoding them again (lsgis.mosaic.framestore).
    store: object = None
    #: The caller's GDAL configuration options (lsgis._env.gdal_options), in every worker too.
    gdal_options: dict | None = None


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


_PART_LOCK = threading.Lock()


def run_part(job: Job, rows) -> dict:
    """Composite tile rows ``rows`` of ``job`` into its folder; returns the part's summary.

    The summary is written last, under a temporary name then renamed, so a
    part killed half way has no marker and is redone on resume. Parts run one
    at a time in a process (a dask worker may offer several threads): rasterio's
    GDAL configuration is process-wide, and a part already uses ``job.threads``.
    """
    return run_part_sequence(job, [rows])[0]


def run_part_sequence(job: Job, parts: list, on_done=None) -> list:
    """Composite several parts one after the other through one compositor.

    One compositor keeps its frame cache and read-ahead across the parts'
    boundaries, so a frame on a boundary is decoded once; each part still
    gets its own files and marker. ``on_done(summary)`` follows each part.
    """
    parts = sorted(tuple(p) for p in parts)
    row_part = {r: p for p in parts for r in range(*p)}
    summaries, writer, current = [], None, None
    seams = PartSeamlines() if job.seamlines else None
    with _PART_LOCK, gdal_options(job.gdal_options):
        compositor = Compositor(job.survey, job.grid, job.blend, job.skip_bad_frames, job.threads, job.index,
                                job.illumination, job.store)

        def finish(part):
            nonlocal writer
            if writer is not None:
                writer.__exit__(None, None, None)
            if seams is not None:
                seams.write(part_seamlines(job.folder, part))  # before the marker: reused with it
            summary = _mark_done(job, part, compositor, writer is not None)
            writer = None
            summaries.append(summary)
            if on_done is not None:
                on_done(summary)

        with warnings.catch_warnings():
            # Bad frames are reported once, by the caller, from the summaries.
            warnings.simplefilter("ignore", BadFrameWarning)
            try:
                for window, data, mask, labels, levels in compositor.tiles(None, reduce_for_pyramid(job.grid),
                                                                   set(row_part)):
                    part = row_part[window.row_off // job.grid.tile_size]
                    while current != part:
                        if current is not None:
                            finish(current)
                        current = parts[parts.index(current) + 1] if current is not None else parts[0]
                    if writer is None:
                        writer = PyramidWriter(part_stem(job.folder, part), job.grid, data.shape[0], data.dtype,
                                               job.crs, part, histogram=job.statistics).__enter__()
                    writer.write(window, data, mask, levels)
                    if seams is not None:
                        seams.add(window, labels)
                # parts after the last tile (their frames all bad) still get their markers
                while current != parts[-1]:
                    if current is not None:
                        finish(current)
                    current = parts[parts.index(current) + 1] if current is not None else parts[0]
                finish(current)
            except BaseException:
                if writer is not None:
                    # Closing may fail too (a full disk): the error that stopped the part is the one to report.
                    with contextlib.suppress(Exception):
                        writer.__exit__(None, None, None)
                    writer.cleanup()
                raise
    return summaries


def _mark_done(job, rows, compositor, written) -> dict:
    kind = compositor.kind
    summary = {"rows": list(rows), "written": written,
               "bands": kind[0] if kind else None, "dtype": str(kind[1]) if kind else None,
               "bad": {str(k): v for k, v in compositor.bad_frames.items()},
               "first_frame": _first_good_frame(compositor, rows)}
    stem = part_stem(job.folder, rows)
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
    # The worker's whole life is lsgis's own parallel work (lsgis._env.blas_threads, opencv_threads).
    limit_blas_threads()
    limit_opencv_threads()
    # A worker must not outlive its parent: a killed run (SIGKILL) would
    # otherwise leave workers writing into the folder a --resume reads.
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _run_in_worker(rows):
    return run_part(_JOB, rows)


def job_fingerprint(job: Job, navigation_bytes: bytes) -> str:
    """What must be equal for a resumed run to reuse parts: inputs, grid, options, version."""
    survey = job.survey
    h = hashlib.sha256()
    h.update(navigation_bytes)
    for arr in (survey.H, survey.index, survey.P):
        if arr is not None:
            h.update(np.ascontiguousarray(arr).tobytes())
    if survey.relief is not None:
        h.update(np.ascontiguousarray(survey.relief.terrain.z).tobytes())
    h.update(repr((survey.camera, job.grid, job.crs.to_wkt(), job.blend, job.skip_bad_frames,
                   ROWS_PER_PART, __version__, job.seamlines, job.statistics)).encode())
    h.update(pickle.dumps(job.illumination))  # its arrays in full (repr would elide them)

    h.update(repr(getattr(BLEND_METHODS.get(job.blend), "split", None)).encode())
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
            raise OptionError("resume", f"{folder} holds parts of a different run (other inputs or "
                              "options); run without `resume` to start again")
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
    """The summary a finished part wrote beside its GeoTIFF (its marker)."""
    stem = part_stem(folder, rows)
    return json.loads(stem.with_name(stem.name + MARKER).read_text())


#: Seconds to wait for a dask scheduler before saying it cannot be reached.
SCHEDULER_TIMEOUT = 20.0


def run_parts(job: Job, parts: list, done: set, workers: int | None = None, scheduler: str | None = None,
              progress=None, scheduler_timeout: float = SCHEDULER_TIMEOUT) -> list:
    """Run the parts not in ``done``; returns every part's summary, in part order.

    By default the parts run here, with one thread per core; ``workers``
    >= 2 runs them in that many local processes, ``workers`` = 1 here on one
    thread; ``scheduler`` sends them to a dask.distributed cluster. Workers
    must see the frames and ``job.folder`` at the same paths. Threads are the
    default because a library caller (a QGIS plugin, a script without a
    ``__main__`` guard) cannot always spawn processes; on 2 cores they cost
    little (docs/benchmarks.md: 132 s with threads, 125 s with 2 processes,
    LUSTRE'96 scale).
    """
    todo = [p for p in parts if p not in done]
    finished = len(parts) - len(todo)

    def report():
        if progress is not None:
            progress(finished / max(len(parts), 1), f"compositing: {finished}/{len(parts)} parts"
                     + (f" ({len(done)} reused)" if done else ""))

    report()
    if scheduler is not None:
        for _ in _run_dask(job, todo, scheduler, scheduler_timeout):
            finished += 1
            report()
    elif workers is None or workers == 1 or len(todo) <= 1:
        threads = workers or os.cpu_count() or 1
        local = Job(**{**job.__dict__, "threads": threads})

        def done_one(_summary):
            nonlocal finished
            finished += 1
            report()

        if todo:
            run_part_sequence(local, todo, done_one)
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


def _run_dask(job, todo, scheduler, timeout=SCHEDULER_TIMEOUT):
    try:
        from distributed import Client, as_completed  # optional: lsgis[dask], only for a scheduler
        from distributed import wait as distributed_wait  # optional, as above
    except ImportError:
        raise OptionError("scheduler", "dask.distributed is not installed (pip install 'lsgis[dask]')") from None
    try:
        client = Client(scheduler, timeout=f"{float(timeout):g}s")
    except (OSError, TimeoutError) as exc:
        raise OptionError("scheduler", f"cannot reach {scheduler}: {exc}") from None
    with client:
        remote_job = client.scatter(job, broadcast=True)
        futures = client.map(run_part, [remote_job] * len(todo), todo, pure=False)
        try:
            for future in as_completed(futures):
                future.result()
                yield future
        except BaseException:
            # Parts still running would write into a folder being removed.
            client.cancel(futures)
            with contextlib.suppress(Exception):
                distributed_wait(futures, timeout=60)
            raise


def check_kinds(summaries: list, survey) -> tuple:
    """The (bands, dtype) every part saw; frames of another kind are an error naming one."""
    kinds = {(s["bands"], s["dtype"]) for s in summaries if s["written"]}
    if len(kinds) > 1:
        first = min((s for s in summaries if s["written"]), key=lambda s: s["first_frame"])
        kind = (first["bands"], first["dtype"])
        other = next(s for s in summaries if s["written"] and (s["bands"], s["dtype"]) != kind)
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
    """Remove a work folder; never raises (a cleanup must not hide the error that caused it)."""
    shutil.rmtree(folder, ignore_errors=True)
