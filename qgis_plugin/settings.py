"""The plugin's settings, kept in Processing's (Settings > Options > Processing > Providers > lsgis)."""

from __future__ import annotations

from qgis.core import Qgis, QgsMessageLog

from .backend import MODES, make_backend

#: Processing setting names.
MODE = "LSGIS_MODE"
EXECUTABLE = "LSGIS_EXECUTABLE"


def log(message, level=Qgis.MessageLevel.Info):
    """To the "lsgis" tab of the Log Messages panel."""
    QgsMessageLog.logMessage(message, "lsgis", level)


def current_mode() -> str:
    from processing.core.ProcessingConfig import ProcessingConfig

    index = ProcessingConfig.getSetting(MODE)
    return MODES[index] if isinstance(index, int) and 0 <= index < len(MODES) else "auto"


def current_executable() -> str | None:
    from processing.core.ProcessingConfig import ProcessingConfig

    return ProcessingConfig.getSetting(EXECUTABLE) or None


def set_mode(mode: str, executable: str | None = None):
    """Change the settings (as the Options dialog does); for scripts and tests."""
    from processing.core.ProcessingConfig import ProcessingConfig

    ProcessingConfig.setSettingValue(MODE, MODES.index(mode))
    if executable is not None:
        ProcessingConfig.setSettingValue(EXECUTABLE, executable)


def backend(log_to=None):
    """The :class:`~.backend.Backend` the settings ask for.

    Raises :class:`~.backend.LsgisRunError` when lsgis is nowhere to be found.
    """
    return make_backend(current_mode(), current_executable(), log=log_to or log)
