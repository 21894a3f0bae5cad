""""Identify source frames": click the map, see the frames that saw that spot, add one as a layer."""

from __future__ import annotations

from pathlib import Path

from qgis.core import Qgis, QgsCoordinateTransform, QgsGeometry, QgsMessageLog, QgsProject, QgsRasterLayer
from qgis.gui import QgsMapToolEmitPoint
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtGui import QCursor
from qgis.PyQt.QtWidgets import QApplication

from .. import compat, settings
from ..backend import DEM_KEYS, LsgisRunError
from ..styles import survey_of
from .frames_panel import FramesPanel, source_frame

FRAMES_GROUP = "lsgis frames"


def footprint_layers(project=None) -> list:
    """Footprint layers the plugin made (tagged with the survey), in layer-tree order."""
    project = project or QgsProject.instance()
    layers = [node.layer() for node in project.layerTreeRoot().findLayers()]
    return [lyr for lyr in layers if lyr is not None and lyr.type() == compat.LAYER_VECTOR
            and survey_of(lyr) is not None]


def gpkg_of(layer) -> str:
    """The GeoPackage file behind an OGR layer ("path|layername=footprints")."""
    return layer.source().split("|", 1)[0]


class IdentifyFramesTool(QgsMapToolEmitPoint):
    """The map tool. :meth:`identify` is the click, for scripts and tests too."""

    def __init__(self, iface):
        super().__init__(iface.mapCanvas())
        self.iface = iface
        self.panel = None
        self.layer = None  # the footprints layer of the last query
        self.frames = []
        self.source = None  # the frame the mosaic took the last clicked pixel from
        self.canvasClicked.connect(lambda point, button: self.identify(point))
        self.setCursor(QCursor(Qt.CursorShape.WhatsThisCursor))

    def ensure_panel(self):
        if self.panel is None:
            self.panel = FramesPanel(self.iface.mainWindow())
            self.panel.frameActivated.connect(self.add_frame)
            self.iface.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self.panel)
        self.panel.show()
        return self.panel

    def choose_layer(self):
        """The active layer when it is a tagged footprints layer, else the first one in the project."""
        active = self.iface.activeLayer()
        if active is not None and active.type() == compat.LAYER_VECTOR and survey_of(active):
            return active
        layers = footprint_layers()
        return layers[0] if layers else None

    def identify(self, point):
        """The frames whose footprint contains ``point`` (canvas CRS), shown in the panel.

        With a mosaic's GeoPackage the one the mosaic took that pixel from is
        marked and kept as :attr:`source`.
        """
        layer = self.choose_layer()
        if layer is None:
            self.iface.messageBar().pushWarning(
                "lsgis", "no lsgis footprints layer in the project: build a mosaic or footprints first")
            return []
        canvas_crs = self.canvas().mapSettings().destinationCrs()
        geometry = QgsGeometry.fromPointXY(point)
        if canvas_crs.isValid() and canvas_crs != layer.crs():
            geometry.transform(QgsCoordinateTransform(canvas_crs, layer.crs(), QgsProject.instance()))
        survey = survey_of(layer)
        nav = survey.get("navigation")
        base = str(Path(nav).resolve().parent) if nav else None
        try:
            frames = settings.backend().find_frames(gpkg_of(layer), geometry.asWkt(17), base_dir=base)
        except LsgisRunError as exc:
            self._fail(str(exc))
            return []
        self.layer, self.frames, self.source = layer, frames, source_frame(frames)
        p = geometry.asPoint() if geometry.type() == compat.GEOMETRY_POINT else point
        self.ensure_panel().show_frames(frames, f"({p.x():.2f}, {p.y():.2f})")
        return frames

    def add_frame(self, frame: dict, layer=None):
        """Build (once) the frame's GeoTIFF on the mosaic's grid and add it to the project."""
        layer = layer or self.layer
        survey = survey_of(layer) if layer is not None else None
        if not survey or not survey.get("navigation"):
            self._fail("this footprints layer does not say which navigation file made it")
            return None
        gpkg = Path(gpkg_of(layer))
        out_dir = gpkg.with_name(gpkg.stem + "_frames")
        # The terrain model the mosaic was projected onto (None: the flat seafloor), so the frame sits on it.
        dem = {key: survey[key] for key in DEM_KEYS}
        QApplication.setOverrideCursor(Qt.CursorShape.WaitCursor)
        try:
            path = settings.backend().frame_geotiff(
                gpkg, frame["index"], out_dir, survey["navigation"], survey["crs"], camera=survey["camera"],
                fov=survey["fov"], degrees=survey["degrees"], pixel_size=survey["pixel_size"], **dem)
        except LsgisRunError as exc:
            self._fail(str(exc))
            return None
        finally:
            QApplication.restoreOverrideCursor()
        raster = QgsRasterLayer(path, f"frame {frame['index']} ({Path(frame['image']).name})", "gdal")
        if not raster.isValid():
            self._fail(f"QGIS cannot open {path}")
            return None
        project = QgsProject.instance()
        root = project.layerTreeRoot()
        group = root.findGroup(FRAMES_GROUP) or root.insertGroup(0, FRAMES_GROUP)
        project.addMapLayer(raster, False)
        group.insertLayer(0, raster)
        return raster

    def _fail(self, message):
        self.iface.messageBar().pushCritical("lsgis", message)
        QgsMessageLog.logMessage(message, "lsgis", Qgis.MessageLevel.Critical)

    def unload(self):
        if self.panel is not None:
            self.iface.removeDockWidget(self.panel)
            self.panel.deleteLater()
            self.panel = None
