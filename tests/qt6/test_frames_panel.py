"""The "Identify source frames" panel under PyQt6 (QGIS 4's Qt binding), without QGIS.

The same panel is driven through the map tool by the QGIS suite
(tests/qgis/test_maptool.py) under QGIS 3.22's PyQt5.
"""

import cv2
import numpy as np
import pytest


@pytest.fixture(scope="module")
def panel_module(qt):
    return qt["modules"]["qgis_plugin.gui.frames_panel"]


@pytest.fixture
def images(tmp_path):
    """A landscape 640 x 480 and a portrait 300 x 600 PNG, and a file that is no image."""
    rng = np.random.default_rng(3)
    paths = {}
    for name, (w, h) in {"wide": (640, 480), "tall": (300, 600)}.items():
        paths[name] = tmp_path / f"{name}.png"
        assert cv2.imwrite(str(paths[name]), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    paths["broken"] = tmp_path / "broken.png"
    paths["broken"].write_bytes(b"not a png")
    return paths


def frame(index, distance, path, taken_from=False):
    return {"index": index, "distance_m": distance, "image": f"ESC.{index:04d}.png",
            "path": None if path is None else str(path), "taken_from": taken_from}


def test_the_binding_is_pyqt6_where_qgis_is_absent(qt, panel_module):
    if qt["stand_in"]:
        assert qt["binding"] == "PyQt6"
        assert panel_module.QDockWidget.__module__ == "PyQt6.QtWidgets"
    from qgis.PyQt.QtCore import QT_VERSION_STR

    assert int(QT_VERSION_STR.split(".")[0]) >= (6 if qt["stand_in"] else 5)


def test_thumbnails_keep_the_aspect_within_112_px(panel_module, images):
    # 640 x 480 into a 112 px box: 112 x 84; 300 x 600: 56 x 112.
    for name, expected in (("wide", (112, 84)), ("tall", (56, 112))):
        icon = panel_module.thumbnail(images[name])
        assert icon is not None and not icon.isNull()
        assert [(s.width(), s.height()) for s in icon.availableSizes()] == [expected], name
    small = panel_module.thumbnail(images["wide"], size=32)
    assert [(s.width(), s.height()) for s in small.availableSizes()] == [(32, 24)]
    assert panel_module.thumbnail(images["broken"]) is None
    assert panel_module.thumbnail(images["broken"].with_name("missing.png")) is None
    assert panel_module.thumbnail(None) is None and panel_module.thumbnail("") is None


def test_source_frame_is_the_one_the_mosaic_took():
    from qgis_plugin.gui.frames_panel import source_frame

    frames = [frame(4, 0.1, None), frame(5, 0.3, None, taken_from=True), frame(6, 0.9, None, taken_from=True)]
    assert source_frame(frames)["index"] == 5
    assert source_frame(frames[:1]) is None and source_frame([]) is None


def test_the_panel_lists_frames_marks_the_source_and_a_missing_image(qt, panel_module, images):
    from qgis.PyQt.QtCore import Qt

    panel = panel_module.FramesPanel()
    frames = [frame(12, 0.25, images["wide"]), frame(13, 0.8, images["tall"], taken_from=True),
              frame(40, 1.5, None)]
    panel.show_frames(frames, "(10.00, 20.00)")
    assert panel.header.text() == ("3 frame(s) see (10.00, 20.00); the mosaic pixel came from frame 13; "
                                   "double-click one to add it to the map.")
    items = [panel.list.item(i) for i in range(panel.list.count())]
    assert [it.data(Qt.ItemDataRole.UserRole) for it in items] == frames  # the dicts, in the order given
    assert items[0].text() == "frame 12   0.25 m from nadir\nESC.0012.png"
    assert items[1].text() == "frame 13   0.80 m from nadir   ◀ mosaic pixel\nESC.0013.png"
    assert items[2].text().endswith("ESC.0040.png  (image not found)")
    assert [it.font().bold() for it in items] == [False, True, False]
    assert [it.icon().isNull() for it in items] == [False, False, True]
    assert [it.toolTip() for it in items] == [str(images["wide"]), str(images["tall"]), "ESC.0040.png"]
    assert panel.list.iconSize().width() == panel_module.THUMBNAIL

    panel.show_frames([], "(1.00, 2.00)")
    assert panel.list.count() == 0 and panel.header.text() == "No frame sees (1.00, 2.00)."
    panel.deleteLater()


def test_a_double_click_emits_the_frame(qt, panel_module, images):
    from qgis.PyQt.QtCore import Qt
    from qgis.PyQt.QtTest import QTest

    panel = panel_module.FramesPanel()
    panel.resize(400, 600)
    panel.show()
    frames = [frame(7, 0.2, images["wide"]), frame(8, 0.6, images["tall"])]
    panel.show_frames(frames, "(0.00, 0.00)")
    activated = []
    panel.frameActivated.connect(activated.append)
    qt["app"].processEvents()
    second = panel.list.visualItemRect(panel.list.item(1)).center()
    # A double-click is a click, then the double-click event (Qt 6's item views want the first press).
    for send in (QTest.mouseClick, QTest.mouseDClick):
        send(panel.list.viewport(), Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, second)
    assert activated == [frames[1]]
    panel.close()
    panel.deleteLater()
