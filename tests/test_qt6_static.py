"""A static check of the QGIS plugin for PyQt5-only idioms: what breaks on QGIS 4 (Qt 6, PyQt6).

QGIS 4 runs plugins under PyQt6, where enum members are reachable only
through their enum (``Qt.AlignmentFlag.AlignLeft``, not ``Qt.AlignLeft``),
``exec_`` is gone, ``QVariant`` has no type enum, ``QRegExp`` and
``QDesktopWidget`` are removed and ``QAction`` lives in QtGui. The plugin must
also still run on QGIS 3.22 (PyQt5), so spellings that differ between the two
go through ``qgis_plugin/compat.py``. This runs in the library suite (no QGIS
needed): the AST of every file of ``qgis_plugin/``, ``tests/qgis/`` and
``tests/qt6/`` is checked, and chains on Qt classes are resolved against the
real PyQt6 (the ``test`` extra installs it).
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("qgis_plugin", "tests/qgis", "tests/qt6")
COMPAT = ROOT / "qgis_plugin" / "compat.py"
#: Files allowed to import PyQt6 itself: the test shim standing in for ``qgis.PyQt``.
SHIMS = ("tests/qt6/conftest.py",)

QGIS_MODULES = ("qgis.core", "qgis.gui", "qgis.analysis", "qgis._3d")
#: Gone in Qt 6: what to use instead.
REMOVED = {"QRegExp": "QRegularExpression", "QRegExpValidator": "QRegularExpressionValidator",
           "QDesktopWidget": "QApplication.primaryScreen() / QWidget.screen()", "qApp": "QApplication.instance()",
           "QMatrix": "QTransform", "QGLWidget": "QOpenGLWidget", "QTextCodec": "str.encode / bytes.decode",
           "QStringRef": "str"}
#: Moved from QtWidgets to QtGui in Qt 6 (QGIS 3's PyQt5 has them in QtWidgets only).
MOVED_TO_QTGUI = ("QAction", "QActionGroup", "QShortcut", "QUndoCommand", "QUndoGroup", "QUndoStack",
                  "QFileSystemModel")
PYQT_ONLY_FROM_QTCORE = ("pyqtSignal", "pyqtSlot", "pyqtProperty", "QT_VERSION_STR", "PYQT_VERSION_STR")
#: Signals whose ``[str]`` / ``[int]`` overloads Qt 6 removed.
OVERLOADED_SIGNALS = ("activated", "currentIndexChanged", "highlighted", "buttonClicked", "triggered")
#: Strings naming one QGIS major's profile or install paths (the API gives them: qgisSettingsDirPath, pkgDataPath).
VERSION_PATH = re.compile(r"QGIS[34](?![\w.])|/usr/share/qgis\b")
CONSTANT = re.compile(r"^[A-Z][A-Z0-9_]*$")


def compat_spellings(path=COMPAT) -> dict:
    """``{dotted spelling: compat name}`` from compat.py's SPELLINGS, read from its source (no QGIS needed)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "SPELLINGS" for t in targets):
                table = ast.literal_eval(node.value)
                return {spelling: name for name, spellings in table.items() for spelling in spellings}
    raise AssertionError(f"{path}: no SPELLINGS table")


def _chain(node):
    """``(root name, [attributes])`` of ``a.b.c``, or None when the chain does not start at a name."""
    attrs = []
    while isinstance(node, ast.Attribute):
        attrs.append(node.attr)
        node = node.value
    return (node.id, attrs[::-1]) if isinstance(node, ast.Name) else None


def _pyqt6_missing(module, root, attrs):
    """The first part of ``root.attrs`` that PyQt6's ``module`` lacks (None when it has all, or is no Qt module)."""
    try:
        value = importlib.import_module(f"PyQt6.{module}")
    except ImportError:
        return f"PyQt6.{module}"
    for i, name in enumerate([root, *attrs]):
        if not hasattr(value, name):
            return ".".join([root, *attrs][:i + 1]) if i else f"PyQt6.{module}.{root}"
        value = getattr(value, name)
    return None


def check_source(source: str, filename: str = "<snippet>", spellings=None, compat_module=False,
                 shim=False) -> list:
    """``"file:line: message"`` for each PyQt5-only idiom in ``source``.

    ``spellings``: :func:`compat_spellings` (their uses are flagged outside compat.py);
    ``compat_module``: this is compat.py; ``shim``: a test shim allowed to import PyQt6.
    """
    tree = ast.parse(source, filename)
    spellings = compat_spellings() if spellings is None else spellings
    found = []

    def flag(node, message):
        found.append(f"{filename}:{node.lineno}: {message}")

    qt_names, qgis_names = {}, set()  # name -> its qgis.PyQt module; names from qgis.core & co.
    parents = {}
    for parent in ast.walk(tree):
        for child in ast.iter_child_nodes(parent):
            parents[child] = parent

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                top = alias.name.split(".")[0]
                if top in ("PyQt5", "PyQt6", "sip") and not (shim and top == "PyQt6"):
                    flag(node, f"import {alias.name}: import Qt through qgis.PyQt")
        elif isinstance(node, ast.ImportFrom) and node.module:
            module, top = node.module, node.module.split(".")[0]
            if top in ("PyQt5", "PyQt6", "sip") and not (shim and top == "PyQt6"):
                flag(node, f"from {module}: import Qt through qgis.PyQt")
            if module == "qgis.PyQt.Qt":
                flag(node, "qgis.PyQt.Qt is gone in Qt 6: import from qgis.PyQt.QtCore / QtGui / QtWidgets")
            for alias in node.names:
                name = alias.asname or alias.name
                if alias.name in REMOVED:
                    flag(node, f"{alias.name} is removed in Qt 6: use {REMOVED[alias.name]}")
                if alias.name == "resources_rc":
                    flag(node, "compiled Qt resources are gone in Qt 6: load files by path")
                if alias.name in MOVED_TO_QTGUI and module in ("qgis.PyQt.QtWidgets", "qgis.PyQt.QtGui") \
                        and not compat_module:
                    flag(node, f"{alias.name} is in QtWidgets in Qt 5, QtGui in Qt 6: "
                               f"from qgis_plugin.compat import {alias.name}")
                if alias.name in PYQT_ONLY_FROM_QTCORE and module != "qgis.PyQt.QtCore":
                    flag(node, f"{alias.name} from {module}: import it from qgis.PyQt.QtCore")
                if module.startswith("qgis.PyQt."):
                    qt_names[name] = module.rsplit(".", 1)[1]
                elif module in QGIS_MODULES:
                    qgis_names.add(name)
        elif isinstance(node, ast.FunctionDef) and node.name == "exec_":
            flag(node, "exec_ is exec in PyQt6 (and PyQt5 5.15)")
        elif isinstance(node, ast.Name) and node.id in REMOVED and isinstance(node.ctx, ast.Load):
            flag(node, f"{node.id} is removed in Qt 6: use {REMOVED[node.id]}")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and VERSION_PATH.search(node.value):
            flag(node, f"{VERSION_PATH.search(node.value).group(0)!r} names one QGIS version's paths: "
                       "ask the API (QgsApplication.qgisSettingsDirPath(), pkgDataPath(), QGIS_APPLICATION_NAME)")
        elif isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute) \
                and node.value.attr in OVERLOADED_SIGNALS and isinstance(node.slice, ast.Name) \
                and node.slice.id in ("str", "int"):
            flag(node, f"{node.value.attr}[{node.slice.id}]: Qt 6 has no overloaded signal (textActivated, ...)")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            if node.func.attr == "desktop" and not node.args:
                flag(node, "desktop(): QDesktopWidget is removed in Qt 6: use QApplication.primaryScreen()")
            if node.func.attr == "width" and isinstance(node.func.value, ast.Call) and \
                    getattr(node.func.value.func, "attr", getattr(node.func.value.func, "id", "")) in (
                        "fontMetrics", "QFontMetrics", "QFontMetricsF"):
                flag(node, "QFontMetrics.width() is gone in Qt 6: horizontalAdvance()")

        if not isinstance(node, ast.Attribute):
            continue
        if node.attr == "exec_":
            flag(node, "exec_() is exec() in PyQt6 (and PyQt5 5.15)")
        parent = parents.get(node)
        if isinstance(parent, ast.Attribute):
            continue  # not the whole chain: its outermost attribute is checked
        chain = _chain(node)
        if chain is None:
            continue
        root, attrs = chain
        dotted = ".".join([root, *attrs])
        if not compat_module:
            hit = next((s for s in spellings if dotted == s or dotted.startswith(s + ".")
                        or s.startswith(dotted + ".")), None)
            if hit is not None:
                flag(node, f"{dotted}: differs between QGIS 3.22 and QGIS 4: use compat.{spellings[hit]}")
                continue
            if root == "QVariant":
                flag(node, f"{dotted}: QVariant has no types in PyQt6: compat.FIELD_* (QMetaType.Type), "
                           "qgis.core.NULL for a null value")
                continue
        if root not in qt_names and root not in qgis_names:
            continue
        called = isinstance(parent, ast.Call) and parent.func is node
        if len(attrs) == 1 and attrs[0][:1].isupper() and not CONSTANT.match(attrs[0]) and not called:
            flag(node, f"{dotted}: an unscoped enum member (PyQt6 needs {root}.<Enum>.{attrs[0]})")
            continue
        if root in qt_names:
            missing = _pyqt6_missing(qt_names[root], root, attrs)
            if missing:
                flag(node, f"{dotted}: PyQt6 has no {missing}")
    # An imported Qt name PyQt6's module lacks (QRegExp is flagged above already).
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("qgis.PyQt.") \
                and node.module != "qgis.PyQt.Qt":
            for alias in node.names:
                if alias.name in REMOVED or alias.name in MOVED_TO_QTGUI:
                    continue
                missing = _pyqt6_missing(node.module.rsplit(".", 1)[1], alias.name, [])
                if missing:
                    flag(node, f"{alias.name} from {node.module}: PyQt6 has no {missing}")
    return sorted(set(found), key=lambda s: (s.split(":")[0], int(s.split(":")[1]), s))


def checked_files():
    return sorted(p for folder in CHECKED for p in (ROOT / folder).rglob("*.py"))


# -- the plugin and its tests ---------------------------------------------------


def test_the_plugin_and_its_tests_have_no_pyqt5_only_idioms():
    importlib.import_module("PyQt6.QtCore")  # the chains are resolved against it; missing is a failure
    spellings = compat_spellings()
    files = checked_files()
    assert any(p.name == "maptool.py" for p in files) and any(p.parent.name == "qgis" for p in files)
    problems = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        problems += check_source(path.read_text(encoding="utf-8"), rel, spellings,
                                 compat_module=path == COMPAT, shim=rel in SHIMS)
    assert not problems, "\n".join(problems)


def test_compat_spellings_cover_qgis_3_22_and_the_current_api():
    spellings = compat_spellings()
    assert spellings["QgsProcessingParameterNumber.Type.Double"] == "NUMBER_DOUBLE"
    assert spellings["Qgis.ProcessingNumberParameterType.Double"] == "NUMBER_DOUBLE"
    assert spellings["QVariant.String"] == "FIELD_STRING"
    # The Qt halves of the field types exist in PyQt6 as spelled.
    from PyQt6.QtCore import QMetaType

    for spelling in spellings:
        if spelling.startswith("QMetaType.Type."):
            assert hasattr(QMetaType.Type, spelling.rsplit(".", 1)[1]), spelling


# -- the checker itself: it must flag a bad snippet and pass a good one ---------------


def _messages(source, **kw):
    return check_source(source, spellings={"QgsProcessingParameterNumber.Type.Double": "NUMBER_DOUBLE",
                                           "Qgis.ProcessingNumberParameterType.Double": "NUMBER_DOUBLE"}, **kw)


@pytest.mark.parametrize("bad, expected", [
    ("from PyQt5.QtCore import Qt", "import Qt through qgis.PyQt"),
    ("import PyQt6.QtWidgets", "import Qt through qgis.PyQt"),
    ("from qgis.PyQt.Qt import Qt", "qgis.PyQt.Qt is gone"),
    ("from qgis.PyQt.QtCore import Qt\nx = Qt.AlignLeft", "Qt.AlignLeft: an unscoped enum member"),
    ("from qgis.PyQt.QtWidgets import QMessageBox\nif r == QMessageBox.Yes: pass", "QMessageBox.Yes: an unscoped"),
    ("from qgis.core import Qgis\nlog(m, Qgis.Critical)", "Qgis.Critical: an unscoped enum member"),
    ("from qgis.PyQt.QtCore import Qt\nx = Qt.AlignmentFlags.AlignLeft", "PyQt6 has no Qt.AlignmentFlags"),
    ("from qgis.PyQt.QtCore import Qt\nb = Qt.MouseButton.MidButton", "PyQt6 has no Qt.MouseButton.MidButton"),
    ("dialog.exec_()", "exec_() is exec()"),
    ("class D:\n    def exec_(self): pass", "exec_ is exec"),
    ("from qgis.PyQt.QtCore import QVariant\nf = QgsField('a', QVariant.Int)", "QVariant has no types"),
    ("from qgis.PyQt.QtCore import QRegExp", "QRegExp is removed in Qt 6"),
    ("from qgis.PyQt.QtWidgets import QDesktopWidget", "QDesktopWidget is removed"),
    ("w = QApplication.desktop()", "desktop(): QDesktopWidget is removed"),
    ("from qgis.PyQt.QtWidgets import QAction", "QAction is in QtWidgets in Qt 5, QtGui in Qt 6"),
    ("from qgis.PyQt.QtWidgets import QWidget, QLabel, QRegExpValidator", "QRegExpValidator is removed"),
    ("from PyQt5.QtCore import pyqtSignal", "import Qt through qgis.PyQt"),
    ("from qgis.core import pyqtSignal", "pyqtSignal from qgis.core: import it from qgis.PyQt.QtCore"),
    ("combo.activated[str].connect(f)", "activated[str]: Qt 6 has no overloaded signal"),
    ("w = self.fontMetrics().width('x')", "horizontalAdvance"),
    ("from qgis.core import QgsProcessingParameterNumber\nt = QgsProcessingParameterNumber.Type.Double",
     "use compat.NUMBER_DOUBLE"),
    ("from qgis.core import Qgis\nt = Qgis.ProcessingNumberParameterType.Double", "use compat.NUMBER_DOUBLE"),
    ("p = home / '.local/share/QGIS/QGIS3/profiles/default'", "'QGIS3' names one QGIS version's paths"),
    ("sys.path.append('/usr/share/qgis/python/plugins')", "'/usr/share/qgis' names one QGIS version's paths"),
    ("from qgis.PyQt.QtWebKit import QWebView", "PyQt6 has no PyQt6.QtWebKit"),
])
def test_the_checker_flags_a_pyqt5_only_idiom(bad, expected):
    messages = _messages(bad)
    assert any(expected in m for m in messages), messages


@pytest.mark.parametrize("good", [
    "from qgis.PyQt.QtCore import Qt\nx = Qt.AlignmentFlag.AlignLeft",
    "from qgis.PyQt.QtWidgets import QMessageBox\nif r == QMessageBox.StandardButton.Yes: pass",
    "from qgis.core import Qgis\nlog(m, Qgis.MessageLevel.Critical)\nv = Qgis.QGIS_VERSION_INT",
    "dialog.exec()",
    "from qgis.PyQt.QtCore import QRegularExpression\nr = QRegularExpression('a+')",
    "from qgis.PyQt.QtCore import pyqtSignal\nfrom qgis_plugin.compat import QAction",
    "from qgis.core import QgsProcessingContext\nd = QgsProcessingContext.LayerDetails('n', p, 'O')",
    "from qgis.PyQt.QtWidgets import QApplication\nQApplication.setOverrideCursor(c)\ns = QApplication.primaryScreen()",
    "from qgis_plugin import compat\nt = compat.NUMBER_DOUBLE",
    "combo.textActivated.connect(f)",
    "p = QgsApplication.qgisSettingsDirPath()  # QGIS 3.22 and 4",
    "from qgis.PyQt.QtCore import QEvent\nk = QEvent.Type.MouseButtonPress",
])
def test_the_checker_passes_the_current_spelling(good):
    assert _messages(good) == []


def test_compat_may_name_every_spelling_and_the_shim_may_import_pyqt6():
    source = ("from qgis.core import QgsProcessingParameterNumber\n"
              "SPELLINGS = {'NUMBER_DOUBLE': ('Qgis.ProcessingNumberParameterType.Double',\n"
              "                               'QgsProcessingParameterNumber.Type.Double')}\n"
              "x = QgsProcessingParameterNumber.Type.Double\n"
              "from qgis.PyQt.QtWidgets import QAction\n")
    assert _messages(source, compat_module=True) == []
    assert _messages(source)  # elsewhere both are flagged
    assert _messages("import PyQt6.QtCore\nfrom PyQt6 import QtWidgets", shim=True) == []
    assert _messages("import PyQt5.QtCore", shim=True)  # a shim stands in for PyQt6 only
