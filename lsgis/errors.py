"""Errors and warnings raised by lsgis.

One root, :class:`LsgisError`; each subclass also inherits the builtin it
resembles, so callers may catch either (as rasterio's ``errors`` module does).
Nothing here imports click: the CLI turns these into one-line messages.

Messages name the library's parameters, in backticks (```crs```,
```coverage_cell```), never a command-line flag: :meth:`LsgisError.spelled`
lets a caller name them its own way (the CLI as ``--crs``, ``--coverage-cell``).
"""

import re

#: A parameter named in a message: an identifier in backticks.
PARAMETER = re.compile(r"`([A-Za-z_][A-Za-z0-9_]*)`")


class LsgisError(Exception):
    """Root of every error lsgis raises on purpose."""

    def spelled(self, spell=None) -> str:
        """The message with each parameter it names (```name```) written as ``spell(name)``.

        ``spell`` None writes the bare name.

        Examples
        --------
        >>> err = OptionError("coverage_cell", "must be a positive number of metres, got -1")
        >>> str(err)
        '`coverage_cell`: must be a positive number of metres, got -1'
        >>> err.spelled(lambda name: "--" + name.replace("_", "-"))
        '--coverage-cell: must be a positive number of metres, got -1'
        """
        return PARAMETER.sub(lambda m: m.group(1) if spell is None else spell(m.group(1)), str(self))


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


class DemError(InputError):
    """A terrain model (``dem``) cannot be used: not a raster, no data under the survey, unknown convention."""


class FrameError(InputError):
    """A problem with one frame rather than with the whole input.

    ``skip_bad_frames`` turns these into :class:`BadFrameWarning`.
    """


class ImageError(FrameError):
    """A frame image is missing, unreadable, or not the camera's size."""


class HorizonError(FrameError):
    """A frame's view reaches the horizon: its footprint is unbounded."""


class OptionError(LsgisError, ValueError):
    """A parameter's value is invalid (a CRS pyproj does not know, a bad size).

    ``OptionError(parameter, reason)`` reads ```parameter```: reason``;
    ``OptionError(message)`` is a message that names its parameters itself
    (``give one of `camera_path`, `fov` or `resolution_at_1m```).
    """

    def __init__(self, parameter, reason=None):
        if reason is None:
            parameter, reason = None, parameter
        self.parameter = parameter
        self.reason = reason
        super().__init__(reason if parameter is None else f"`{parameter}`: {reason}")

    def __reduce__(self):  # pickled across processes (the engine's workers) with its parameter
        return type(self), (self.parameter, self.reason)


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


class ReliefWarning(LsgisWarning):
    """Frames over a terrain model that were projected less well than the rest (the message lists them)."""
