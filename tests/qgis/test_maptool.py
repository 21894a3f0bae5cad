""""Identify source frames": a click on the canvas, the panel, and a frame added by double-click."""

from pathlib import Path

import pytest
import shapely
from qgis.core import Qgis, QgsCoordinateReferenceSystem, QgsPointXY, QgsProject
from qgis.gui import QgsMapMouseEvent
from qgis.PyQt.QtCore import QEvent, QPoint, Qt

from lsgis.products.query import find_frames
from qgis_plugin.backend import Backend
from qgis_plugin.styles import add_results


@pytest.fixture
def mosaic(survey, tmp_path_factory):
    """A mosaic and GeoPackage built once per test module's worth of use (library backend)."""
    out = tmp_path_factory.mktemp("mosaic")
    result = Backend("library").build_mosaic(survey["navigation"], out / "dive.tif", out / "dive.gpkg",
                                             "EPSG:32625", camera=survey["camera"])
    return result


@pytest.fixture
def loaded(plugin, survey, mosaic, qgis_canvas):
    survey_props = dict(navigation=str(survey["navigation"]), camera=str(survey["camera"]), fov=None,
                        crs="EPSG:32625", degrees=False, pixel_size=mosaic["pixel_size"])
    layers = add_results(mosaic["gpkg"], mosaic["mosaic"], survey_props)
    qgis_canvas.setDestinationCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    qgis_canvas.setExtent(layers[0].extent())
    qgis_canvas.setMapTool(plugin.tool)
    yield layers
    qgis_canvas.unsetMapTool(plugin.tool)


def click(canvas, tool, x, y):
    """A left click at map point (x, y), delivered to the tool as Qt would."""
    pixel = canvas.getCoordinateTransform().transform(QgsPointXY(x, y))
    pos = QPoint(round(pixel.x()), round(pixel.y()))
    for kind, handler in ((QEvent.Type.MouseButtonPress, tool.canvasPressEvent),
                          (QEvent.Type.MouseButtonRelease, tool.canvasReleaseEvent)):
        handler(QgsMapMouseEvent(canvas, kind, pos, Qt.MouseButton.LeftButton, Qt.MouseButton.LeftButton))
    return tool.toMapCoordinates(pos)


@pytest.mark.parametrize("frame", [5, 17])
def test_click_lists_frames_nearest_nadir_first_with_thumbnails(mode, plugin, loaded, survey, mosaic, qgis_canvas,
                                                                frame):
    x, y = float(survey["pose"]["x"][frame]), float(survey["pose"]["y"][frame])
    at = click(qgis_canvas, plugin.tool, x + 0.2, y + 0.1)
    expected = find_frames(mosaic["gpkg"], shapely.Point(at.x(), at.y()), base_dir=survey["dir"])
    panel = plugin.tool.panel
    items = [panel.list.item(i) for i in range(panel.list.count())]
    assert [it.data(Qt.ItemDataRole.UserRole)["index"] for it in items] == [f["index"] for f in expected]
    assert items[0].data(Qt.ItemDataRole.UserRole)["index"] == frame
    assert len(items) >= 2  # overlapping neighbours
    assert all(not it.icon().isNull() for it in items)  # thumbnails of the PNG frames
    sizes = items[0].icon().availableSizes()
    assert sizes and max(s.width() for s in sizes) <= 112
    assert panel.header.text().startswith(f"{len(items)} frame(s) see")


def test_click_names_the_frame_the_mosaic_pixel_came_from(mode, plugin, loaded, survey, mosaic, qgis_canvas):
    x, y = float(survey["pose"]["x"][11]), float(survey["pose"]["y"][11])
    at = click(qgis_canvas, plugin.tool, x + 0.05, y - 0.05)
    expected = [f["index"] for f in find_frames(mosaic["gpkg"], shapely.Point(at.x(), at.y())) if f["taken_from"]]
    # Near frame 11's nadir the nadir blend took the pixel from frame 11.
    assert expected == [11] and plugin.tool.source["index"] == 11
    panel = plugin.tool.panel
    items = [panel.list.item(i) for i in range(panel.list.count())]
    marked = [it for it in items if "mosaic pixel" in it.text()]
    assert len(marked) == 1 and marked[0].data(Qt.ItemDataRole.UserRole)["index"] == 11 and marked[0].font().bold()
    assert "the mosaic pixel came from frame 11" in panel.header.text()


def test_without_seamlines_no_frame_is_named(mode, plugin, survey, qgis_canvas, tmp_path):
    gpkg = tmp_path / "fp.gpkg"
    Backend("library").footprints(survey["navigation"], gpkg, "EPSG:32625", camera=survey["camera"])
    props = dict(navigation=str(survey["navigation"]), camera=str(survey["camera"]), fov=None, crs="EPSG:32625",
                 degrees=False, pixel_size=None)
    layers = add_results(gpkg, None, props)
    assert [lyr.name() for lyr in layers] == ["fp footprints", "fp track", "fp coverage"]
    qgis_canvas.setDestinationCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    qgis_canvas.setExtent(layers[0].extent())
    qgis_canvas.setMapTool(plugin.tool)
    try:
        click(qgis_canvas, plugin.tool, float(survey["pose"]["x"][11]), float(survey["pose"]["y"][11]))
    finally:
        qgis_canvas.unsetMapTool(plugin.tool)
    assert plugin.tool.frames and plugin.tool.source is None
    assert "mosaic pixel" not in plugin.tool.panel.header.text()


def test_click_where_no_frame_looked(plugin, loaded, qgis_canvas):
    e = loaded[0].extent()
    click(qgis_canvas, plugin.tool, e.xMinimum() + 0.01, e.yMinimum() + 0.01)  # a corner outside every footprint
    assert plugin.tool.panel.list.count() == 0
    assert plugin.tool.panel.header.text().startswith("No frame sees")


def test_double_click_adds_the_frame_georeferenced(mode, plugin, loaded, survey, mosaic, qgis_canvas):
    x, y = float(survey["pose"]["x"][8]), float(survey["pose"]["y"][8])
    click(qgis_canvas, plugin.tool, x, y)
    item = plugin.tool.panel.list.item(0)
    before = set(QgsProject.instance().mapLayers())
    plugin.tool.panel.list.itemDoubleClicked.emit(item)
    added = [QgsProject.instance().mapLayer(i) for i in set(QgsProject.instance().mapLayers()) - before]
    assert len(added) == 1
    frame = added[0]
    assert frame.isValid() and frame.name().startswith("frame 8 ")
    assert frame.crs().authid() == "EPSG:32625"
    assert Path(frame.source()) == Path(mosaic["gpkg"]).with_name("dive_frames") / "frame_00008.tif"
    # On the mosaic's grid, and inside that frame's footprint's bounding box (give or take the
    # pixels whose centres may fall inside it: lsgis.core.grid.pixel_window reaches 1.5 px out).
    assert frame.rasterUnitsPerPixelX() == pytest.approx(mosaic["pixel_size"])
    footprints = loaded[0]
    [feature] = [f for f in footprints.getFeatures() if f["index"] == 8]
    box = feature.geometry().boundingBox()
    box.grow(2 * mosaic["pixel_size"])
    assert box.contains(frame.extent())
    group = QgsProject.instance().layerTreeRoot().findGroup("lsgis frames")
    assert group is not None and group.findLayer(frame.id()) is not None


def test_no_footprints_layer_is_a_warning(plugin, qgis_iface, qgis_canvas):
    qgis_canvas.setDestinationCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    assert plugin.tool.identify(QgsPointXY(564300, 4127100)) == []
    [warning] = qgis_iface.messageBar().get_messages(Qgis.MessageLevel.Warning)
    assert "no lsgis footprints layer" in warning


def test_click_in_another_canvas_crs(plugin, loaded, survey, qgis_canvas):
    """A canvas in WGS 84: the click is transformed to the footprints' CRS."""
    from qgis.core import QgsCoordinateTransform

    wgs84 = QgsCoordinateReferenceSystem("EPSG:4326")
    to_wgs = QgsCoordinateTransform(QgsCoordinateReferenceSystem("EPSG:32625"), wgs84, QgsProject.instance())
    x, y = float(survey["pose"]["x"][3]), float(survey["pose"]["y"][3])
    p = to_wgs.transform(QgsPointXY(x, y))
    qgis_canvas.setDestinationCrs(wgs84)
    frames = plugin.tool.identify(p)
    assert frames and frames[0]["index"] == 3 and frames[0]["distance_m"] < 0.01
