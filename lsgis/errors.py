"""Errors and warnings raised by lsgis.

One root, :class:`LsgisError`; each subclass also inherits the builtin it
resembles, so callers may catch either (as rasterio's ``errors`` module does).
Nothing here imports click: the CLI turns these into one-line messages.
"""


class LsgisError(Exception):
    """Root of every error lsgis raises on purpose."""


class InputError(LsgisError, ValueError):
    """An input file is malformed.

    The message names the file, and where it applies the line and the field,
    so that the CLI can print it on one line.
    """

    def __init__(self, path, message, line=None, field=None):
        self.path = str(path) if path is not None else None
        self.line = line
        self.field = field
        self.reason = message
        where = self.path or "<input>"
        if line is not None:
            where += f", line {line}"
        if field is not None:
            where += f", field '{field}'"
        super().__init__(f"{where}: {message}")


class NavigationError(InputError):
    """A navigation file is malformed or holds impossible values."""


class CameraError(InputError):
    """A camera file or camera parameters are malformed."""


class FixesError(InputError):
    """A fixes or fiducials file (``lsgis optimize``) is malformed or names an unknown image."""


class FrameError(InputError):
    """A problem with one frame rather than with the whole input.

    ``skip_bad_frames`` turns these into :class:`BadFrameWarning`.
    """


class ImageError(FrameError):
    """A frame image is missing, unreadable, or not the camera's size."""


class HorizonError(FrameError):
    """A frame's view reaches the horizon: its footprint is unbounded."""


class OptionError(LsgisError, ValueError):
    """An option value is invalid (a CRS pyproj does not know, a bad size)."""


class OutputError(LsgisError, OSError):
    """An output cannot be written (folder missing or read-only, disk full)."""


class OptimizeError(LsgisError, RuntimeError):
    """Global alignment cannot give a trustworthy result (no overlaps, a worse cost)."""


class CancelledError(LsgisError):
    """The caller's progress callback asked to stop."""


class LsgisWarning(UserWarning):
    """Root of lsgis warnings."""


class BadFrameWarning(LsgisWarning):
    """A frame was skipped; the run lists every one of these at its end."""
