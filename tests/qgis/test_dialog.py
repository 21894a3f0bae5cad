"""The "Build navigation mosaic" dialog, driven like a user would, with pytest-qgis's stub iface."""

import os
from pathlib import Path

import pytest
from qgis.core import Qgis, QgsCoordinateReferenceSystem, QgsProject, QgsRasterLayer, QgsVectorLayer
from qgis.PyQt.QtCore import QSize, Qt

from qgis_plugin.styles import survey_of

from ._fixtures import wait_for


def fill(dialog, survey, out, camera=True):
    dialog.navigation.setFilePath(str(survey["navigation"]))
    if camera:
        dialog.use_camera.setChecked(True)
        dialog.camera.setFilePath(str(survey["camera"]))
    else:
        dialog.use_fov.setChecked(True)
        dialog.hfov.setValue(45.0)
        dialog.vfov.setValue(31.0)
    dialog.crs.setCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    dialog.mosaic.setFilePath(str(out / "mosaic.tif"))
    dialog.gpkg.setFilePath(str(out / "mosaic.gpkg"))


def run(dialog, cancel_at=None):
    """Click Run (and Cancel once the progress bar passes ``cancel_at`` %); wait for the end."""
    ended = []
    dialog.runFinished.connect(ended.append)
    dialog.run_button.click()
    if cancel_at is not None:
        wait_for(lambda: dialog.progress.value() > cancel_at or ended)
        assert not ended, "the run ended before Cancel could be clicked"
        dialog.cancel_button.click()
    wait_for(lambda: ended)
    return ended[0]


@pytest.fixture
def dialog(plugin, qgis_iface):
    d = plugin.show_dialog()
    yield d
    wait_for(lambda: d.task is None)
    d.close()
    d.deleteLater()
    plugin.dialog = None


def test_defaults_follow_the_project_and_the_navigation(plugin, survey, tmp_path):
    QgsProject.instance().setCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    d = plugin.show_dialog()
    try:
        assert d.crs.crs().authid() == "EPSG:32625"
        d.navigation.setFilePath(str(survey["navigation"]))
        folder = Path(survey["navigation"]).parent
        assert d.mosaic.filePath() == str(folder / "mosaic.tif")
        assert d.camera.filePath() == str(folder / "camera.json")  # found beside the navigation
        assert d.pixel_size.text().startswith("auto")
    finally:
        d.close()
        plugin.dialog = None


def test_run_adds_styled_results(mode, dialog, survey, tmp_path, qgis_iface):
    fill(dialog, survey, tmp_path)
    task = run(dialog)
    assert task.error is None and task.result is not None
    layers = dialog.added_layers
    names = [lyr.name() for lyr in layers]
    assert names == ["mosaic footprints", "mosaic seamlines", "mosaic track", "mosaic coverage", "mosaic mosaic"]
    group = QgsProject.instance().layerTreeRoot().findGroup("lsgis: mosaic")
    assert [n.layer() for n in group.findLayers()] == layers
    footprints, seamlines, track, coverage, mosaic = layers
    assert all(lyr.isValid() for lyr in layers)
    assert mosaic.crs().authid() == "EPSG:32625" and footprints.featureCount() == 30
    # Outlines over a nearly transparent fill, labelled by frame index.
    symbol = footprints.renderer().symbol()
    assert symbol.color().alpha() < 64 and symbol.symbolLayer(0).strokeColor().alpha() > 128
    assert footprints.labelsEnabled() and footprints.labeling().settings().fieldName == "index"
    # Seamlines: outlines only, one (multi)polygon a frame the mosaic used.
    assert seamlines.featureCount() == 30 and seamlines.crs().authid() == "EPSG:32625"
    assert seamlines.renderer().symbol().symbolLayer(0).brushStyle() == Qt.BrushStyle.NoBrush
    # Coverage: a graduated palette with a legend entry per count.
    assert coverage.renderer().type() == "singlebandpseudocolor"
    legend = [label for label, _ in coverage.renderer().legendSymbologyItems()]
    assert legend[:3] == ["0", "1 frame", "2 frames"]
    assert footprints.customProperty("lsgis/navigation") == str(survey["navigation"])
    assert float(footprints.customProperty("lsgis/pixel_size")) == pytest.approx(mosaic.rasterUnitsPerPixelX())
    assert dialog.progress.value() == 100
    assert qgis_iface.messageBar().get_messages(Qgis.MessageLevel.Success)


def test_field_of_view_and_pixel_size(plugin, dialog, survey, tmp_path):
    fill(dialog, survey, tmp_path, camera=False)
    dialog.pixel_size.setValue(0.04)
    assert dialog.blend.currentText() == "multiband" and not dialog.raw.isChecked()  # the defaults
    dialog.blend.setCurrentText("mean")
    dialog.raw.setChecked(True)
    assert dialog.parameters()["correction"] == "none" and dialog.parameters()["blend"] == "mean"
    task = run(dialog)
    assert task.error is None
    mosaic = QgsRasterLayer(str(tmp_path / "mosaic.tif"), "m", "gdal")
    assert mosaic.rasterUnitsPerPixelX() == pytest.approx(0.04)


def test_terrain_model_combo(plugin, dialog, relief_survey, tmp_path):
    """Only raster layers are offered, none chosen by default; the chosen one's file reaches lsgis."""
    dem = QgsRasterLayer(str(relief_survey["dem"]), "seafloor", "gdal")
    points = QgsVectorLayer("Point?crs=EPSG:32625", "points", "memory")
    QgsProject.instance().addMapLayers([dem, points])
    assert dialog.dem.currentLayer() is None and not dialog.dem_values.isEnabled()
    assert dialog.dem.count() == 2  # the empty entry and the raster: no vector layer
    fill(dialog, relief_survey, tmp_path)
    assert dialog.parameters()["dem"] is None
    dialog.dem.setLayer(dem)
    assert dialog.dem_values.isEnabled()
    params = dialog.parameters()
    assert params["dem"] == str(relief_survey["dem"]) and params["dem_depth_positive"] is None
    dialog.dem_values.setCurrentIndex(1)
    assert dialog.parameters()["dem_depth_positive"] is False
    task = run(dialog)
    assert task.error is None and task.result is not None
    footprints = next(lyr for lyr in dialog.added_layers if lyr.name() == "mosaic footprints")
    # 32 border rays' hits on the terrain, closed: projected onto the DEM, not the flat seafloor (5).
    assert {len(list(f.geometry().vertices())) for f in footprints.getFeatures()} == {33}
    # The map tool is told the terrain model, as the dialog read it (its other options: lsgis's defaults).
    survey = survey_of(footprints)
    assert (survey["dem"], survey["dem_band"], survey["dem_depth_positive"], survey["altimeter"],
            survey["altitude_smoothing"]) == (str(relief_survey["dem"]), 1, False, "dvl", 0.0)


def test_cancel_leaves_no_layer_and_no_file(mode, dialog, survey, tmp_path, qgis_iface):
    out = tmp_path / "out"
    out.mkdir()
    fill(dialog, survey, out)
    dialog.pixel_size.setValue(0.004)  # a mosaic of ~6 Mpx: long enough to cancel midway
    task = run(dialog, cancel_at=0)
    assert task.cancelled and task.result is None
    assert list(out.iterdir()) == []
    assert QgsProject.instance().mapLayers() == {}
    assert dialog.status.text().startswith("cancelled")
    assert dialog.run_button.isEnabled() and not dialog.cancel_button.isEnabled()


def test_bad_navigation_shows_the_one_line_error(mode, dialog, survey, tmp_path, qgis_iface):
    bad = tmp_path / "nav.txt"
    bad.write_text("images/a.png 564300 4127100 4.0 0 0 0\nimages/b.png 564300 4127101 -4.0 0 0 0\n")
    fill(dialog, survey, tmp_path)
    dialog.navigation.setFilePath(str(bad))
    task = run(dialog)
    [message] = qgis_iface.messageBar().get_messages(Qgis.MessageLevel.Critical)
    assert task.error and task.error in message
    assert message.count("\n") == 0 and "Traceback" not in message
    assert f"{bad}, line 2, field 'altitude'" in task.error
    assert dialog.status.text() == f"error: {task.error}"
    assert QgsProject.instance().mapLayers() == {}


def test_missing_input_is_said_before_running(dialog, qgis_iface):
    dialog.navigation.setFilePath("")
    dialog.run_button.click()
    assert dialog.task is None
    assert dialog.status.text() == "error: choose the navigation file"
    assert qgis_iface.messageBar().get_messages(Qgis.MessageLevel.Critical)


def test_screenshot(dialog, survey, tmp_path):
    """The dialog rendered offscreen with QWidget.grab(): docs/img/qgis-dialog.png when asked."""
    fill(dialog, survey, Path(survey["dir"]) / "out")
    dialog.navigation.setFilePath("/data/dive42/navigation.txt")
    dialog.camera.setFilePath("/data/dive42/camera.json")
    dialog.mosaic.setFilePath("/data/dive42/mosaic.tif")
    dialog.gpkg.setFilePath("/data/dive42/mosaic.gpkg")
    dialog.progress.setValue(42)
    dialog.status.setText("compositing tile row 3/7")
    dialog.run_button.setEnabled(False)  # as while a run is going
    dialog.cancel_button.setEnabled(True)
    dialog.resize(QSize(640, dialog.sizeHint().height()))
    image = dialog.grab().toImage()
    assert image.width() >= 560 and image.height() > 300
    # Not blank: the form drew text and frames, so many distinct colours.
    colours = {image.pixel(x, y) for x in range(0, image.width(), 7) for y in range(0, image.height(), 7)}
    assert len(colours) > 8
    target = Path(os.environ.get("LSGIS_SCREENSHOT_DIR", tmp_path)) / "qgis-dialog.png"
    target.parent.mkdir(parents=True, exist_ok=True)
    assert image.save(str(target), "PNG")
    assert target.stat().st_size > 5000
    dialog.run_button.setEnabled(True)
    dialog.cancel_button.setEnabled(False)


def test_results_render(plugin, dialog, survey, tmp_path):
    """What the run adds, rendered offscreen: docs/img/qgis-results.png when asked.

    Checks the styling shows: the coverage palette's colours and the orange
    footprint outlines are both in the picture.
    """
    from qgis.core import QgsMapRendererSequentialJob, QgsMapSettings
    from qgis.PyQt.QtGui import QColor

    fill(dialog, survey, tmp_path)
    assert run(dialog).result is not None
    layers = dialog.added_layers
    settings = QgsMapSettings()
    settings.setLayers(layers)
    settings.setDestinationCrs(layers[0].crs())
    extent = layers[0].extent()
    extent.grow(0.5)
    settings.setExtent(extent)
    settings.setOutputSize(QSize(800, int(800 * extent.height() / extent.width())))
    settings.setBackgroundColor(QColor("white"))
    job = QgsMapRendererSequentialJob(settings)
    job.start()
    job.waitForFinished()
    image = job.renderedImage()
    target = Path(os.environ.get("LSGIS_SCREENSHOT_DIR", tmp_path)) / "qgis-results.png"
    assert image.save(str(target), "PNG")
    pixels = [QColor(image.pixel(x, y)) for x in range(0, image.width(), 3) for y in range(0, image.height(), 3)]
    orange = sum(1 for c in pixels if c.red() > 200 and 90 < c.green() < 190 and c.blue() < 90)
    assert orange > 50, "footprint outlines not drawn"
    assert len({c.rgb() for c in pixels}) > 50  # the mosaic's texture under the overlays
