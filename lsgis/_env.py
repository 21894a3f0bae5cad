"""Process state lsgis sets, in one place: GDAL's cache and threads, OpenCV's log and threads, BLAS's
threads.

Nothing here acts on import. Each setting is made for the duration of a call
(a context manager) and undone after it, so a program that imports lsgis
(QGIS, a notebook) keeps its own GDAL and OpenCV configuration.

Units: rasterio hands an integer ``GDAL_CACHEMAX`` to ``GDALSetCacheMax64``,
which takes **bytes** (``GDAL_CACHEMAX=256`` is a 256-byte cache, not
256 MB), and refuses strings such as ``"256MB"``; so every size here is
bytes, named ``*_BYTES``.
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager

import cv2
import rasterio
from rasterio.env import get_gdal_config, set_gdal_config
from threadpoolctl import threadpool_limits

MiB = 1 << 20
#: GDAL block cache while lsgis writes rasters (pyramid levels, the COG copy,
#: the coverage raster). They stream: a block is written once and read once,
#: so a cache buys no speed, only memory. GDAL's default (5% of RAM) would make
#: peak memory grow with the machine; 256 MiB cost 263 MiB more peak RSS and
#: 10% more CPU than 16 MiB on 1,000 frames (benchmarks/gdal_cache.py,
#: docs/benchmarks.md). 16 MiB holds a tile row of 512 px RGB blocks of a
#: 10,000 px wide mosaic.
GDAL_CACHE_BYTES = 16 * MiB


def cpu_count() -> int:
    """Cores this process may run on (its affinity mask: a container's or a batch job's share)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def gdal_threads(workers=None) -> int:
    """GDAL's thread count for a ``workers`` parameter.

    ``None`` (lsgis's default: a thread per core) gives :func:`cpu_count`;
    ``1`` (one thread) gives 1; ``N`` processes give N threads for the steps
    that run in the parent (the COG copy).
    """
    if workers is None:
        return cpu_count()
    return max(1, int(workers))


class _Shared:
    """A process-wide setting that lsgis's blocks hold, on any number of threads at once.

    The first block in saves the caller's value, each block sets its own, the
    last one out restores the caller's (a per-block restore would let one
    thread undo another's setting while that one still runs).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._users = 0
        self._saved = None

    @contextmanager
    def held(self, get, set_, value):
        with self._lock:
            if self._users == 0:
                self._saved = get()
            self._users += 1
            set_(value)
        try:
            yield
        finally:
            with self._lock:
                self._users -= 1
                if self._users == 0:
                    set_(self._saved)


_CACHE = _Shared()


@contextmanager
def gdal_config(cache_bytes: int | None = None, threads=None, **options):
    """A ``rasterio.Env`` with ``threads`` GDAL threads, and GDAL's block cache bounded while it runs.

    ``cache_bytes`` None: :data:`GDAL_CACHE_BYTES` (read at the call, so a
    benchmark can set it); ``threads`` None leaves ``GDAL_NUM_THREADS`` as it
    is. Other GDAL options pass through (e.g. ``GDAL_TIFF_INTERNAL_MASK=True``).

    The cache is process-wide (``GDALSetCacheMax64``), and parts of a mosaic
    are written on several threads at once: the first block in saves the
    caller's cache, the last one out restores it (rasterio's own restore
    happens per ``Env`` and would let one thread undo another's).
    """
    cache = int(GDAL_CACHE_BYTES if cache_bytes is None else cache_bytes)
    config = dict(options)
    if threads is not None:
        config["GDAL_NUM_THREADS"] = str(int(threads))
    with _CACHE.held(effective_cache_bytes, lambda v: set_gdal_config("GDAL_CACHEMAX", v), cache):
        with rasterio.Env(**config):
            yield


@contextmanager
def gdal_options(options: dict | None = None):
    """The caller's GDAL configuration options (``lsgis cog --config NAME=VALUE``) while the block runs.

    Names are GDAL's (``GDAL_CACHEMAX``, ``GDAL_TIFF_OVR_BLOCKSIZE``, ...),
    upper-cased; lsgis's own settings made inside the block (its threads, its
    bounded cache while writing) still apply to the calls they wrap.
    """
    if not options:
        yield
        return
    with rasterio.Env(**{str(k).upper(): v for k, v in options.items()}):
        yield


_OPENCV_LOG = _Shared()


@contextmanager
def opencv_quiet():
    """OpenCV's own log silenced while the block runs (lsgis reports a bad frame on one line itself).

    OpenCV's log level is process-wide, and frames are decoded on many
    threads at once: the first thread in saves the level, the last one out
    restores it.
    """
    with _OPENCV_LOG.held(*_opencv_log_functions(), OPENCV_SILENT):
        yield


#: OpenCV's ``LOG_LEVEL_SILENT``.
OPENCV_SILENT = 0

#: OpenCV's threads while lsgis runs its own. OpenCV splits each call (a warp, a resize) over a
#: pool of its own, whose threads spin (``sched_yield``) waiting for work: from lsgis's threads,
#: which already keep every core busy, that is work for nothing. On 2 cores, 3,000 frames
#: (docs/imagery.md, "Cost"): 5-7 % less CPU for a mosaic, nadir or multiband.
OPENCV_THREADS = 1

_OPENCV_THREADS = _Shared()


@contextmanager
def opencv_threads(threads: int | None = None):
    """OpenCV on ``threads`` threads (default :data:`OPENCV_THREADS`) while the block runs.

    ``cv2.setNumThreads`` is process-wide: held as a :class:`_Shared` setting.
    """
    with _OPENCV_THREADS.held(cv2.getNumThreads, cv2.setNumThreads,
                              int(OPENCV_THREADS if threads is None else threads)):
        yield


def _opencv_log_functions():
    """OpenCV's (get, set) log level: ``cv2.getLogLevel`` up to 4.11, ``cv2.utils.logging`` after."""
    if hasattr(cv2, "getLogLevel"):
        return cv2.getLogLevel, cv2.setLogLevel
    return cv2.utils.logging.getLogLevel, cv2.utils.logging.setLogLevel


def effective_cache_bytes() -> int:
    """The block cache GDAL has now, bytes (what ``GDALGetCacheMax64`` says, via rasterio)."""
    return int(get_gdal_config("GDAL_CACHEMAX"))


#: BLAS threads while lsgis runs its own threads. lsgis parallelises over frames and tiles itself;
#: OpenBLAS's threads on top of them spin against those (and anything else on the machine): on a
#: 2-core machine under load, a (40,000 x 64) Gram matrix took 89 ms with 2 BLAS threads against
#: 8.7 ms with 1, and the lamp fit 1.8 s against 0.6 s (docs/benchmarks.md).
BLAS_THREADS = 1


@contextmanager
def blas_threads(threads: int | None = None):
    """BLAS (OpenBLAS, MKL, BLIS) limited to ``threads`` (default :data:`BLAS_THREADS`) while the block runs.

    Through threadpoolctl, which finds the BLAS libraries loaded in the
    process and sets their thread count, then restores it on exit.
    """
    with threadpool_limits(limits=int(BLAS_THREADS if threads is None else threads), user_api="blas"):
        yield


def limit_blas_threads(threads: int | None = None) -> None:
    """:func:`blas_threads` for the rest of the process's life: for processes lsgis owns (its workers)."""
    threadpool_limits(limits=int(BLAS_THREADS if threads is None else threads), user_api="blas")


def limit_opencv_threads(threads: int | None = None) -> None:
    """:func:`opencv_threads` for the rest of the process's life: for processes lsgis owns (its workers)."""
    cv2.setNumThreads(int(OPENCV_THREADS if threads is None else threads))
