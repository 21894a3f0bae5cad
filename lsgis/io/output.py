"""Outputs appear whole or not at all: write to a temporary name, then move.

Temporary files sit beside the final path (same filesystem, so the move is an
atomic rename) and keep its extension, so GDAL picks the same driver. Their
names hold the writing process's id: those of a run killed outright are
removed by the next run writing into the same folder (docs/reliability.md).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import uuid
from pathlib import Path

from lsgis.errors import OutputError


def temporary_name(path) -> Path:
    """A hidden sibling of ``path`` with the same suffix, naming the process that writes it."""
    path = Path(path)
    return path.with_name(f".{path.stem}.lsgis-{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp{path.suffix}")


_TEMPORARY = re.compile(r"\.lsgis-(\d+)-[0-9a-f]{8}\.tmp")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process
        return True
    return True


def remove_stale_temporaries(folder) -> list:
    """Remove the temporaries that killed runs left in ``folder`` (their process is gone).

    A run killed outright (SIGKILL, power loss) cannot clean up; the next run
    writing into the same folder does. Temporaries of a live process (a
    concurrent run) are left alone. Only on POSIX, where a process id can be
    probed harmlessly; returns the files removed.
    """
    folder = Path(folder)
    if os.name != "posix" or not folder.is_dir():
        return []
    removed = []
    for stale in folder.glob(".*.lsgis-*.tmp*"):
        m = _TEMPORARY.search(stale.name)
        if m and not _alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                stale.unlink()
                removed.append(stale)
    return removed


#: Folders this process has swept of stale temporaries (once each: a folder of 20k frame GeoTIFFs
#: is listed once, not once a frame).
_SWEPT = set()


def check_writable(path, inputs=(), overwrite: bool = True) -> Path:
    """Fail early when ``path`` cannot be written or would overwrite an input.

    A missing output folder is created, as a user giving ``-o out/m.tif`` expects.
    With ``overwrite`` False an existing ``path`` is refused too (the CLI's
    default, as ``rio``'s: ``--overwrite`` replaces it).

    Raises
    ------
    OutputError
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        try:
            folder.mkdir(parents=True)
        except OSError as exc:
            raise OutputError(f"{path}: cannot create output folder {folder}: {exc.strerror}") from None
    if not folder.is_dir():
        raise OutputError(f"{path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: output folder {folder} is not writable")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, expected a file name")
    resolved = path.resolve()
    for item in inputs:
        if item is not None and Path(item).resolve() == resolved:
            raise OutputError(f"{path}: output would overwrite the input {item}")
    refuse_existing(path, overwrite)
    return path


def refuse_existing(path, overwrite: bool = False) -> None:
    """Fail when ``path`` exists and ``overwrite`` is False (after the checks that say more: an input, a frame).

    Raises
    ------
    OutputError
    """
    if not overwrite and Path(path).exists():
        raise OutputError(f"{path}: exists (`overwrite` replaces it)")


def refuse_inputs(path, inputs, what="input") -> None:
    """Fail when ``path`` is one of many inputs (a survey's frames), cheaply.

    Only inputs with the output's file name are resolved, so a 20k-frame list
    costs string comparisons.

    Raises
    ------
    OutputError
    """
    path = Path(path)
    resolved = path.resolve()
    names = {path.name, resolved.name}
    for item in inputs:
        if os.path.basename(item) in names and Path(item).resolve() == resolved:
            raise OutputError(f"{path}: output would overwrite the {what} {item}")


#: A device with less free space than this after a failed write is taken to be full.
FULL_BYTES = 1 << 20


def write_error(path, exc) -> OutputError:
    """The :class:`OutputError` for a write to ``path`` that failed with ``exc``.

    GDAL reports a full disk as a bare "write error"; the free space of the
    device says whether that was why. An :class:`OutputError` already saying
    why comes back unchanged unless the disk is full.
    """
    reason = getattr(exc, "strerror", None) or str(exc)
    if "See previous exception" in reason and exc.__cause__ is not None:  # rasterio's wrapper of GDAL's error
        reason = str(exc.__cause__)
    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    full = free is not None and free < FULL_BYTES
    if isinstance(exc, OutputError) and not full:
        return exc
    if full and "No space left" not in reason:
        reason = f"no space left on the device ({free} bytes free): {reason}"
    return OutputError(f"{path}: cannot write: {reason}")


def _remove(path: Path):
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    # GDAL may leave sidecars (.aux.xml, .ovr, -journal) beside a temporary.
    for sidecar in path.parent.glob(path.name + "*"):
        with contextlib.suppress(OSError):
            sidecar.unlink()


#: Files GDAL keeps beside a dataset and prefers to what is inside it: a client's statistics
#: (QGIS writes ``<file>.aux.xml`` when it first renders an output), external overviews, masks.
#: Left from an earlier output at the same path they describe the old data (a coverage legend
#: of the old maximum), so committing an output removes them unless they are part of the set.
STALE_SIDECARS = (".aux.xml", ".ovr", ".msk")


class OutputSet:
    """Several outputs committed together: all move into place, or none do.

    Sidecars of an earlier output at a final path (:data:`STALE_SIDECARS`)
    are removed when the new one moves into place.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with OutputSet() as out:
    ...     tmp = out.add(d / "a.txt")
    ...     _ = tmp.write_text("done")
    >>> (d / "a.txt").read_text()
    'done'
    """

    def __init__(self):
        self._pairs = []
        self._obsolete = []

    def add(self, path) -> Path:
        """Register a final path; returns the temporary path to write instead."""
        final = Path(path)
        folder = final.parent.resolve()
        if folder not in _SWEPT:
            remove_stale_temporaries(folder)
            _SWEPT.add(folder)
        tmp = temporary_name(final)
        self._pairs.append((tmp, final))
        return tmp

    def obsolete(self, path) -> None:
        """Register a file an earlier run left that this set replaces with nothing (an output not asked
        for again, e.g. ``--no-coverage-tif``): removed, with its sidecars, only when the set commits.
        """
        self._obsolete.append(Path(path))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.discard()
            return False
        for tmp, _ in self._pairs:
            if not tmp.exists():
                self.discard()
                raise OutputError(f"{tmp}: temporary output was not written")
        try:
            for tmp, final in self._pairs:
                os.replace(tmp, final)
        except OSError as exc:
            self.discard()
            raise OutputError(f"cannot move output into place: {exc}") from None
        finals = {final for _, final in self._pairs}
        for old in self._obsolete:
            if old not in finals:
                with contextlib.suppress(FileNotFoundError):
                    old.unlink()
        for _, final in self._pairs + [(None, old) for old in self._obsolete]:
            for suffix in STALE_SIDECARS:
                sidecar = final.with_name(final.name + suffix)
                if sidecar not in finals:
                    with contextlib.suppress(OSError):
                        sidecar.unlink()
        return False

    def discard(self):
        """Remove every temporary file (called on any failure)."""
        for tmp, _ in self._pairs:
            _remove(tmp)


@contextlib.contextmanager
def atomic_path(path):
    """Context manager yielding a temporary path that replaces ``path`` on success."""
    with OutputSet() as out:
        yield out.add(path)
