"""The plugin object QGIS loads: registers the provider, adds the menu, toolbar and map tool."""

from __future__ import annotations

from pathlib import Path

from qgis.core import QgsApplication
from qgis.PyQt.QtGui import QIcon

from .compat import QAction
from .processing.provider import LsgisProvider

ICONS = Path(__file__).resolve().parent / "icons"
MENU = "&lsgis"


class LsgisPlugin:
    """``initProcessing`` registers the provider (headless too: qgis_process calls only it),
    ``initGui`` adds the dialog and the map tool, ``unload`` removes everything."""

    def __init__(self, iface):
        self.iface = iface
        # Processing keeps only a C++ pointer: without this reference the
        # provider is garbage-collected and its algorithms are "not found".
        self.provider = None
        self.actions = []
        self.dialog = None
        self.tool = None

    def initProcessing(self):  # noqa: N802 (QGIS API)
        if self.provider is None:
            self.provider = LsgisProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):  # noqa: N802
        from .gui.maptool import IdentifyFramesTool

        self.initProcessing()
        window = self.iface.mainWindow()
        self.mosaic_action = QAction(QIcon(str(ICONS / "lsgis.svg")), "Build navigation mosaic…", window)
        self.mosaic_action.triggered.connect(self.show_dialog)
        self.identify_action = QAction(QIcon(str(ICONS / "identify.svg")), "Identify source frames", window)
        self.identify_action.setCheckable(True)
        self.identify_action.triggered.connect(self.toggle_tool)
        self.tool = IdentifyFramesTool(self.iface)
        self.tool.setAction(self.identify_action)
        for action in (self.mosaic_action, self.identify_action):
            self.iface.addPluginToMenu(MENU, action)
            self.iface.addToolBarIcon(action)
            self.actions.append(action)

    def show_dialog(self):
        from .gui.dialog import MosaicDialog

        if self.dialog is None:
            self.dialog = MosaicDialog(self.iface)
        self.dialog.show()
        self.dialog.raise_()
        return self.dialog

    def toggle_tool(self, checked=True):
        canvas = self.iface.mapCanvas()
        if checked:
            canvas.setMapTool(self.tool)
        elif canvas.mapTool() is self.tool:
            canvas.unsetMapTool(self.tool)

    def unload(self):
        for action in self.actions:
            self.iface.removePluginMenu(MENU, action)
            self.iface.removeToolBarIcon(action)
        self.actions = []
        if self.tool is not None:
            if self.iface.mapCanvas().mapTool() is self.tool:
                self.iface.mapCanvas().unsetMapTool(self.tool)
            self.tool.unload()
            self.tool = None
        if self.dialog is not None:
            self.dialog.close()
            self.dialog.deleteLater()
            self.dialog = None
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
