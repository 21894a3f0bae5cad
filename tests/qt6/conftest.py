"""The Qt-only parts of the QGIS plugin, run under PyQt6 from PyPI as QGIS 4 runs them (no QGIS needed).

The plugin imports Qt as ``qgis.PyQt.<module>``. Where QGIS is installed that
is QGIS's own (PyQt5 on QGIS 3, PyQt6 on QGIS 4); where it is not (the
library suite's venv), :func:`qt` stands ``qgis.PyQt`` in for PyQt6 (QGIS 4's
``qgis.PyQt`` modules re-export PyQt6's), imports the module under test, and
takes the stand-in away again afterwards, so no other test sees a ``qgis``
package. PyQt6 is in the ``test`` extra: without it these tests fail.
"""

import importlib
import importlib.util
import os
import sys
import types

import pytest

#: The Qt modules the stand-in provides.
QT_MODULES = ("QtCore", "QtGui", "QtWidgets", "QtTest")
#: The plugin modules these tests import: Qt only, no qgis.core.
QT_ONLY = ("qgis_plugin.gui.frames_panel",)

_APP = []  # the one QApplication of the process, kept alive to the end (Qt dislikes a second)


def _stand_in() -> dict:
    """``sys.modules`` entries making ``qgis.PyQt.<module>`` PyQt6's ``<module>``."""
    qgis = types.ModuleType("qgis")
    qgis.__path__ = []
    pyqt = types.ModuleType("qgis.PyQt")
    pyqt.__path__ = []
    qgis.PyQt = pyqt
    entries = {"qgis": qgis, "qgis.PyQt": pyqt}
    for name in QT_MODULES:
        try:
            module = importlib.import_module(f"PyQt6.{name}")
        except ImportError as exc:
            raise RuntimeError(f"tests/qt6 need PyQt6 (the test extra: pip install -e '.[test]'): {exc}") from exc
        setattr(pyqt, name, module)
        entries[f"qgis.PyQt.{name}"] = module
    return entries


@pytest.fixture(scope="package")
def qt():
    """``{"binding": "PyQt6" or QGIS's, "modules": {name: plugin module}, "app": QApplication}``."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    real_qgis = importlib.util.find_spec("qgis") is not None
    added = {} if real_qgis else _stand_in()
    before = set(sys.modules)
    sys.modules.update(added)
    try:
        modules = {name: importlib.import_module(name) for name in QT_ONLY}
        from qgis.PyQt.QtWidgets import QApplication

        if not _APP:
            _APP.append(QApplication.instance() or QApplication([]))
        binding = QApplication.__module__.split(".")[0]
        yield {"binding": binding, "modules": modules, "app": _APP[0], "stand_in": not real_qgis}
    finally:
        if added:
            # The plugin modules imported against the stand-in go too: a later import must not find them.
            for name in set(sys.modules) - before:
                if name.startswith("qgis_plugin"):
                    del sys.modules[name]
            for name in added:
                sys.modules.pop(name, None)
