"""Outputs appear whole or not at all: write to a temporary name, then move.

Temporary files sit beside the final path (same filesystem, so the move is an
atomic rename) and keep its extension, so GDAL picks the same driver.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

from .errors import OutputError


def temporary_name(path) -> Path:
    """A hidden sibling of ``path`` with the same suffix."""
    path = Path(path)
    return path.with_name(f".{path.stem}.lsgis-{uuid.uuid4().hex[:8]}.tmp{path.suffix}")


def check_writable(path, inputs=()) -> Path:
    """Fail early when ``path`` cannot be written or would overwrite an input.

    A missing output folder is created, as a user giving ``-o out/m.tif`` expects.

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
    return path


def _remove(path: Path):
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    # GDAL may leave sidecars (.aux.xml, .ovr, -journal) beside a temporary.
    for sidecar in path.parent.glob(path.name + "*"):
        with contextlib.suppress(OSError):
            sidecar.unlink()


class OutputSet:
    """Several outputs committed together: all move into place, or none do.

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

    def add(self, path) -> Path:
        """Register a final path; returns the temporary path to write instead."""
        final = Path(path)
        tmp = temporary_name(final)
        self._pairs.append((tmp, final))
        return tmp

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
