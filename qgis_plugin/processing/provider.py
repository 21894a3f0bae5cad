"""The ``lsgis`` Processing provider: its algorithms and its settings page."""

from __future__ import annotations

import shutil
from pathlib import Path

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .. import settings
from ..backend import MODES
from .algorithms import ALGORITHMS
from .alignment import ALIGNMENT_ALGORITHMS
from .toolkit import TOOLKIT_ALGORITHMS

ICON = Path(__file__).resolve().parent.parent / "icons" / "lsgis.svg"


class LsgisProvider(QgsProcessingProvider):
    """Provider id ``lsgis``: ``lsgis:buildmosaic``, ``lsgis:footprints``, ``lsgis:findframes``, the
    toolkit's ``lsgis:exportarea``, ``lsgis:selectframes``, ``lsgis:comparemosaics``, ``lsgis:writegmml``,
    ``lsgis:joinnavigation``, ``lsgis:bathymetry``, and the alignment's ``lsgis:optimize``, ``lsgis:heading``."""

    def id(self):
        return "lsgis"

    def name(self):
        return "lsgis"

    def longName(self):  # noqa: N802
        return "lsgis: seafloor imaging surveys"

    def icon(self):
        return QIcon(str(ICON))

    def svgIconPath(self):  # noqa: N802
        return str(ICON)

    def versionInfo(self):  # noqa: N802
        from .. import plugin_version

        return f"lsgis plugin {plugin_version()}"

    def load(self):
        from processing.core.ProcessingConfig import ProcessingConfig, Setting

        ProcessingConfig.settingIcons[self.name()] = self.icon()
        ProcessingConfig.addSetting(Setting(
            self.name(), settings.MODE, self.tr("Run lsgis (auto: in QGIS's Python when it can import lsgis)"),
            MODES[0], valuetype=Setting.SELECTION, options=list(MODES)))
        ProcessingConfig.addSetting(Setting(
            self.name(), settings.EXECUTABLE,
            self.tr("lsgis executable (when lsgis is not installed in QGIS's Python)"),
            shutil.which("lsgis") or "", valuetype=Setting.FILE))
        ProcessingConfig.readSettings()
        self.refreshAlgorithms()
        return True

    def unload(self):
        from processing.core.ProcessingConfig import ProcessingConfig

        for name in (settings.MODE, settings.EXECUTABLE):
            if name in ProcessingConfig.settings:
                ProcessingConfig.removeSetting(name)

    def loadAlgorithms(self):  # noqa: N802
        for algorithm in (*ALGORITHMS, *TOOLKIT_ALGORITHMS, *ALIGNMENT_ALGORITHMS):
            self.addAlgorithm(algorithm())
