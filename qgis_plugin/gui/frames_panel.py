"""The panel of "Identify source frames": the frames that saw a spot, as thumbnails.

Only Qt (through ``qgis.PyQt``), no ``qgis.core``: the library suite runs it
under PyQt6 from PyPI as QGIS 4 would (tests/qt6), the QGIS suite under
QGIS 3's PyQt5. The map tool (:mod:`.maptool`) fills it with the dicts of
:func:`lsgis.products.query.find_frames`.
"""

from __future__ import annotations

from qgis.PyQt.QtCore import QSize, Qt, pyqtSignal
from qgis.PyQt.QtGui import QIcon, QImageReader, QPixmap
from qgis.PyQt.QtWidgets import QDockWidget, QLabel, QListWidget, QListWidgetItem, QVBoxLayout, QWidget

#: Thumbnail edge, px.
THUMBNAIL = 112


def thumbnail(path, size=THUMBNAIL):
    """A small QIcon of an image file, decoded at thumbnail size (None if Qt cannot read it)."""
    if not path:
        return None
    reader = QImageReader(str(path))
    full = reader.size()
    if full.isValid() and full.width() > 0:
        reader.setScaledSize(full.scaled(QSize(size, size), Qt.AspectRatioMode.KeepAspectRatio))
    image = reader.read()
    return None if image.isNull() else QIcon(QPixmap.fromImage(image))


def source_frame(frames) -> dict | None:
    """The frame the mosaic took the clicked pixel from (``taken_from``), or None.

    None also for a GeoPackage without seamlines (``lsgis footprints``, older runs).
    """
    return next((f for f in frames if f.get("taken_from")), None)


class FramesPanel(QDockWidget):
    """The frames found at the last click: thumbnails, nearest nadir first; double-click adds one."""

    frameActivated = pyqtSignal(dict)  # noqa: N815

    def __init__(self, parent=None):
        super().__init__("lsgis: source frames", parent)
        self.setObjectName("lsgisFramesPanel")
        body = QWidget()
        layout = QVBoxLayout(body)
        self.header = QLabel("Click the map with “Identify source frames”.")
        self.header.setWordWrap(True)
        self.list = QListWidget()
        self.list.setIconSize(QSize(THUMBNAIL, THUMBNAIL))
        self.list.itemDoubleClicked.connect(lambda item: self.frameActivated.emit(item.data(Qt.ItemDataRole.UserRole)))
        layout.addWidget(self.header)
        layout.addWidget(self.list)
        self.setWidget(body)

    def show_frames(self, frames, where: str):
        """List ``frames`` (dicts: index, distance_m, image, path, taken_from) found at ``where``."""
        self.list.clear()
        source = source_frame(frames)
        self.header.setText((f"{len(frames)} frame(s) see {where}"
                             + (f"; the mosaic pixel came from frame {source['index']}" if source else "")
                             + "; double-click one to add it to the map.")
                            if frames else f"No frame sees {where}.")
        for f in frames:
            text = f"frame {f['index']}   {f['distance_m']:.2f} m from nadir"
            if f is source:
                text += "   ◀ mosaic pixel"
            text += f"\n{f['image']}"
            if not f["path"]:
                text += "  (image not found)"
            item = QListWidgetItem(text)
            if f is source:
                font = item.font()
                font.setBold(True)
                item.setFont(font)
            icon = thumbnail(f["path"])
            if icon is not None:
                item.setIcon(icon)
            item.setToolTip(f["path"] or f["image"])
            item.setData(Qt.ItemDataRole.UserRole, f)
            self.list.addItem(item)
