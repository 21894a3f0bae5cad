"""Decoded frames kept between the two passes over a survey's pixels.

The lamp correction (:func:`lsgis.mosaic.illumination.plan_correction`) reads every
frame before the compositor reads them again. Decoding is the largest single
cost of a mosaic (a 576 x 384 PNG of seafloor texture: 3.7 ms; the same
pixels read back raw: under 0.1 ms), so the planning pass keeps each frame's
pixels, raw, in a hidden folder beside the mosaic, and the compositor reads
them from there instead of decoding the frame twice. Raw, not compressed: the
point is to cost nothing to read; the operating system's page cache holds
them as long as memory allows (they never count in the process's memory) and
the disk beyond.

The store takes frames while they fit in :data:`DISK_SHARE` of the free space
it found; frames beyond, and frames it could not write, are decoded again
(never a failure: the store only saves time).
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np

#: The store uses at most this share of the free disk space it finds when it is made.
DISK_SHARE = 0.5


class FrameStore:
    """Raw decoded frames of one survey, by survey position, in a folder of their own.

    Parameters
    ----------
    folder : path-like
        Made (emptied first if it exists); :meth:`remove` deletes it.
    budget_bytes : int, optional
        Most bytes kept; default :data:`DISK_SHARE` of the free space there.
    """

    def __init__(self, folder, budget_bytes: int | None = None):
        self.folder = Path(folder)
        shutil.rmtree(self.folder, ignore_errors=True)  # a killed run's leftovers
        self.folder.mkdir(parents=True)
        if budget_bytes is None:
            budget_bytes = int(shutil.disk_usage(self.folder).free * DISK_SHARE)
        self.budget = int(budget_bytes)
        self.used = 0
        self.kinds = {}  # position -> (shape, dtype str) of the frames kept
        self._lock = threading.Lock()

    @classmethod
    def beside(cls, mosaic_path, budget_bytes: int | None = None) -> "FrameStore":
        """A store in a hidden folder beside ``mosaic_path`` (the same disk as the work folder)."""
        mosaic_path = Path(mosaic_path)
        return cls(mosaic_path.with_name(f".{mosaic_path.name}.lsgis-frames"), budget_bytes)

    def __getstate__(self):  # pickled with a job to worker processes: no lock
        state = dict(self.__dict__)
        del state["_lock"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _path(self, position: int) -> Path:
        return self.folder / f"{int(position):07d}.raw"

    def put(self, position: int, image: np.ndarray) -> bool:
        """Keep frame ``position``'s pixels; False when they do not fit (or cannot be written)."""
        size = int(image.nbytes)
        with self._lock:
            if self.used + size > self.budget:
                return False
            self.used += size
        path = self._path(position)
        try:
            np.ascontiguousarray(image).tofile(path)
        except OSError:
            with self._lock:
                self.used -= size
            path.unlink(missing_ok=True)
            return False
        with self._lock:
            self.kinds[int(position)] = (tuple(image.shape), image.dtype.str)
        return True

    def get(self, position: int) -> np.ndarray | None:
        """Frame ``position`` as it was put, or None (never kept, or unreadable now)."""
        kind = self.kinds.get(int(position))
        if kind is None:
            return None
        shape, dtype = kind
        try:
            data = np.fromfile(self._path(position), dtype=np.dtype(dtype))
        except OSError:
            return None
        if data.size != int(np.prod(shape)):
            return None
        return data.reshape(shape)

    def __len__(self) -> int:
        return len(self.kinds)

    def remove(self) -> None:
        """Delete the folder and everything in it; never raises."""
        shutil.rmtree(self.folder, ignore_errors=True)
        self.kinds = {}
        self.used = 0

    def __repr__(self):  # stable: a job's fingerprint must not depend on where frames were kept
        return "FrameStore()"

