"""The "Build mosaic" dialog: the common case of ``lsgis cog`` as a form, run as a QgsTask."""

from __future__ import annotations

from pathlib import Path

from qgis.core import Qgis, QgsApplication, QgsMessageLog, QgsProject, QgsTask
from qgis.gui import QgsFileWidget, QgsMapLayerComboBox, QgsProjectionSelectionWidget
from qgis.PyQt.QtCore import pyqtSignal
from qgis.PyQt.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QRadioButton,
    QVBoxLayout,
    QWidget,
)

from .. import compat, settings
from ..backend import DEM_KEYS, LsgisRunError, RunCancelled
from ..processing.algorithms import BLEND_MODES, DEM_VALUES, NAV_FILTER, crs_string, raster_layer_file
from ..styles import add_results


class MosaicTask(QgsTask):
    """Runs ``build_mosaic`` in QGIS's task manager; the result is read in :meth:`finished`."""

    def __init__(self, params: dict, backend, done):
        super().__init__("lsgis: building the mosaic", QgsTask.Flag.CanCancel)
        self.params, self.backend, self.done = params, backend, done
        self.result, self.error, self.cancelled = None, None, False
        self.message = ""

    def run(self):
        def progress(fraction, message):
            self.message = message
            self.setProgress(100.0 * fraction)
        try:
            self.result = self.backend.build_mosaic(progress=progress, cancelled=self.isCanceled, **self.params)
            return True
        except RunCancelled:
            self.cancelled = True
        except LsgisRunError as exc:
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001  a bug: one line to the user, the traceback to the log
            import traceback

            QgsMessageLog.logMessage(traceback.format_exc(), "lsgis", Qgis.MessageLevel.Critical)
            self.error = f"internal error: {type(exc).__name__}: {exc}"
        return False

    def finished(self, ok):
        # A task cancelled before it started never ran: that is a cancel too.
        if not ok and self.error is None:
            self.cancelled = True
        self.done(self)


class MosaicDialog(QDialog):
    """Navigation, camera (file or field of view), CRS, terrain model, pixel size, blend, outputs; Run / Cancel."""

    #: Emitted with the task when a run ends (done, failed or cancelled).
    runFinished = pyqtSignal(object)  # noqa: N815 (Qt naming)

    def __init__(self, iface, parent=None):
        super().__init__(parent or iface.mainWindow())
        self.iface = iface
        self.task = None
        self.added_layers = []
        self.setWindowTitle("lsgis: build navigation mosaic")
        self.setMinimumWidth(560)

        self.navigation = QgsFileWidget()
        self.navigation.setFilter(NAV_FILTER)
        self.navigation.setDialogTitle("Navigation file")
        self.navigation.fileChanged.connect(self._navigation_changed)

        self.use_camera = QRadioButton("Camera file")
        self.use_fov = QRadioButton("Field of view")
        self.use_camera.setChecked(True)
        sources = QButtonGroup(self)
        sources.addButton(self.use_camera)
        sources.addButton(self.use_fov)
        self.camera = QgsFileWidget()
        self.camera.setFilter("Camera (*.json)")
        self.hfov, self.vfov = QDoubleSpinBox(), QDoubleSpinBox()
        for box, value in ((self.hfov, 45.0), (self.vfov, 31.0)):
            box.setRange(0.1, 179.0)
            box.setDecimals(2)
            box.setSuffix(" °")
            box.setValue(value)
        fov_row = QWidget()
        row = QHBoxLayout(fov_row)
        row.setContentsMargins(0, 0, 0, 0)
        row.addWidget(QLabel("H"))
        row.addWidget(self.hfov)
        row.addWidget(QLabel("V"))
        row.addWidget(self.vfov)
        self.use_camera.toggled.connect(self._camera_source_changed)

        self.crs = QgsProjectionSelectionWidget()
        if QgsProject.instance().crs().isValid():
            self.crs.setCrs(QgsProject.instance().crs())
        self.degrees = QCheckBox("Navigation angles are degrees (default radians)")

        self.dem = QgsMapLayerComboBox()
        self.dem.setFilters(compat.LAYER_FILTER_RASTER)
        self.dem.setAllowEmptyLayer(True)
        self.dem.setLayer(None)  # a flat seafloor unless a terrain model is chosen
        self.dem.setToolTip("A terrain model (any raster file GDAL reads, in any CRS, e.g. from Seafloor from the "
                            "navigation): the frames are projected onto it instead of a flat seafloor")
        self.dem_values = QComboBox()
        self.dem_values.addItems([label for label, _ in DEM_VALUES])  # the first: the file's tag says
        self.dem_values.setToolTip("What the terrain model holds; lsgis bathymetry's grids say so in their "
                                   "LSGIS_DEM_CONVENTION tag")
        self.dem.layerChanged.connect(self._dem_changed)

        self.pixel_size = QDoubleSpinBox()
        self.pixel_size.setRange(0.0, 100.0)
        self.pixel_size.setDecimals(4)
        self.pixel_size.setSingleStep(0.005)
        self.pixel_size.setSuffix(" m")
        self.pixel_size.setSpecialValueText("auto (median ground sampling distance)")
        self.blend = QComboBox()
        self.blend.addItems(BLEND_MODES)  # the first, multiband, is the default
        self.blend.setToolTip("multiband: no visible seams (fine detail from the nearest-nadir frame, coarser "
                              "bands blended over wider seams); nadir: the earlier default")
        self.raw = QCheckBox("Raw pixels (no lamp correction)")
        self.raw.setToolTip("By default each frame is corrected for the lamps' fall-off at its altitude and "
                            "given one gain per colour channel so overlapping frames agree")

        self.mosaic = QgsFileWidget()
        self.mosaic.setStorageMode(QgsFileWidget.StorageMode.SaveFile)
        self.mosaic.setFilter("GeoTIFF (*.tif)")
        self.gpkg = QgsFileWidget()
        self.gpkg.setStorageMode(QgsFileWidget.StorageMode.SaveFile)
        self.gpkg.setFilter("GeoPackage (*.gpkg)")

        survey = QGroupBox("Survey")
        form = QFormLayout(survey)
        form.addRow("Navigation", self.navigation)
        form.addRow(self.use_camera, self.camera)
        form.addRow(self.use_fov, fov_row)
        form.addRow("CRS", self.crs)
        form.addRow("", self.degrees)
        form.addRow("Terrain model (DEM)", self.dem)
        form.addRow("DEM values", self.dem_values)
        mosaic = QGroupBox("Mosaic")
        form2 = QFormLayout(mosaic)
        form2.addRow("Pixel size", self.pixel_size)
        form2.addRow("Blend", self.blend)
        form2.addRow("", self.raw)
        form2.addRow("Mosaic (COG)", self.mosaic)
        form2.addRow("GeoPackage", self.gpkg)

        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        self.buttons = QDialogButtonBox()
        self.run_button = QPushButton("Run")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.buttons.addButton(self.run_button, QDialogButtonBox.ButtonRole.ActionRole)
        self.buttons.addButton(self.cancel_button, QDialogButtonBox.ButtonRole.ActionRole)
        self.buttons.addButton(QDialogButtonBox.StandardButton.Close)
        self.run_button.clicked.connect(self.run)
        self.cancel_button.clicked.connect(self.cancel)
        self.buttons.rejected.connect(self.reject)

        layout = QVBoxLayout(self)
        layout.addWidget(survey)
        layout.addWidget(mosaic)
        layout.addWidget(self.progress)
        layout.addWidget(self.status)
        layout.addWidget(self.buttons)
        self._camera_source_changed(True)
        self._dem_changed(self.dem.currentLayer())

    # -- form --------------------------------------------------------------

    def _dem_changed(self, layer):
        self.dem_values.setEnabled(layer is not None)

    def _camera_source_changed(self, use_file):
        self.camera.setEnabled(use_file)
        self.hfov.setEnabled(not use_file)
        self.vfov.setEnabled(not use_file)

    def _navigation_changed(self, path):
        """Propose outputs beside the navigation, and its camera.json, when those are still empty."""
        if not path:
            return
        folder = Path(path).parent
        if not self.mosaic.filePath():
            self.mosaic.setFilePath(str(folder / "mosaic.tif"))
        if not self.gpkg.filePath():
            self.gpkg.setFilePath(str(folder / "mosaic.gpkg"))
        if not self.camera.filePath() and (folder / "camera.json").is_file():
            self.camera.setFilePath(str(folder / "camera.json"))

    def parameters(self) -> dict:
        """The form as ``Backend.build_mosaic`` keywords. Raises ValueError naming what is missing."""
        navigation = self.navigation.filePath().strip()
        if not navigation:
            raise ValueError("choose the navigation file")
        camera = fov = None
        if self.use_camera.isChecked():
            camera = self.camera.filePath().strip()
            if not camera:
                raise ValueError("choose the camera file, or give the field of view")
        else:
            fov = (self.hfov.value(), self.vfov.value())
        crs = self.crs.crs()
        if not crs.isValid():
            raise ValueError("choose the CRS of the navigation")
        mosaic = self.mosaic.filePath().strip()
        if not mosaic:
            raise ValueError("choose where to write the mosaic")
        if Path(mosaic).suffix.lower() not in (".tif", ".tiff"):
            mosaic += ".tif"
        gpkg = self.gpkg.filePath().strip() or str(Path(mosaic).with_suffix(".gpkg"))
        dem, layer = None, self.dem.currentLayer()
        if layer is not None:
            dem = raster_layer_file(layer)
            if dem is None:
                raise ValueError(f"the terrain model {layer.name()} is not a raster file lsgis can read "
                                 "(save it as a GeoTIFF first)")
        return {"navigation": navigation, "camera": camera, "fov": fov, "crs": crs_string(crs),
                "degrees": self.degrees.isChecked(), "pixel_size": self.pixel_size.value() or None,
                "blend": self.blend.currentText(), "correction": "none" if self.raw.isChecked() else "lamp",
                "mosaic": mosaic, "gpkg": gpkg, "dem": dem,
                "dem_depth_positive": DEM_VALUES[self.dem_values.currentIndex()][1]}

    # -- running -----------------------------------------------------------

    def run(self):
        if self.task is not None:
            return
        try:
            params = self.parameters()
            backend = settings.backend()
        except (ValueError, LsgisRunError) as exc:
            self._fail(str(exc))
            return
        self.progress.setValue(0)
        self.status.setText("starting…")
        self.run_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.task = MosaicTask(params, backend, self._finished)
        self.task.progressChanged.connect(self._progress)
        QgsApplication.taskManager().addTask(self.task)

    def cancel(self):
        if self.task is not None:
            self.status.setText("cancelling…")
            self.task.cancel()

    def _progress(self, value):
        self.progress.setValue(int(value))
        if self.task is not None and self.task.message:
            self.status.setText(self.task.message)

    def _finished(self, task):
        self.task = None
        self.run_button.setEnabled(True)
        self.cancel_button.setEnabled(False)
        if task.result is not None:
            p = task.params
            # With the terrain model it was built on (the map tool projects frames onto it too).
            survey = dict(navigation=p["navigation"], camera=p["camera"], fov=p["fov"], crs=p["crs"],
                          degrees=p["degrees"], pixel_size=task.result["pixel_size"],
                          **{key: p[key] for key in DEM_KEYS if key in p})
            try:
                self.added_layers = add_results(task.result["gpkg"], task.result["mosaic"], survey)
            except ValueError as exc:
                self._fail(str(exc))
            else:
                self.progress.setValue(100)
                self.status.setText(f"done: {task.result['mosaic']}")
                self.iface.messageBar().pushSuccess("lsgis", f"mosaic {task.result['mosaic']} added")
        elif task.cancelled:
            self.progress.setValue(0)
            self.status.setText("cancelled: nothing was written")
            self.iface.messageBar().pushInfo("lsgis", "cancelled: nothing was written")
        else:
            self._fail(task.error)
        self.runFinished.emit(task)

    def _fail(self, message):
        """The one-line message, in the dialog, the message bar and the log; never a traceback."""
        self.status.setText(f"error: {message}")
        self.iface.messageBar().pushCritical("lsgis", message)
        QgsMessageLog.logMessage(message, "lsgis", Qgis.MessageLevel.Critical)

    def reject(self):
        if self.task is not None:
            self.cancel()
        super().reject()
