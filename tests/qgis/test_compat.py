"""``qgis_plugin.compat`` in the running QGIS: it picks the current spelling where this QGIS has it.

On QGIS 3.22 every name is the old spelling; on 3.40 (``make test-qgis-matrix``)
most are the ``Qgis`` ones. Both ways the value must be what QGIS's API takes.
"""

import ast
import re

from qgis import core
from qgis.core import (
    Qgis,
    QgsCoordinateReferenceSystem,
    QgsField,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterNumber,
)
from qgis.PyQt import QtCore

from qgis_plugin import compat

from ._fixtures import ROOT

PLUGIN = ROOT / "qgis_plugin"


def _has(spelling):
    value = getattr(core, spelling.split(".")[0], None) or getattr(QtCore, spelling.split(".")[0], None)
    for name in spelling.split(".")[1:]:
        value = getattr(value, name, None)
    return value is not None


def test_each_name_is_the_first_spelling_this_qgis_takes():
    version = Qgis.QGIS_VERSION_INT
    for name, spellings in compat.SPELLINGS.items():
        usable = [s for s in spellings if _has(s) and not any(s.startswith(p) and version < v
                                                                 for p, v in compat.SINCE.items())]
        assert usable, name
        assert compat.CHOSEN[name] == usable[0], name
        if version < 32300:  # QGIS 3.22: none of the current spellings (else compat is not needed there)
            assert compat.CHOSEN[name] == spellings[-1], name


def test_the_spellings_agree_where_a_qgis_has_several():
    """A QGIS with both (3.36+: the old ones are deprecated aliases) gives them one value."""
    for name, spellings in compat.SPELLINGS.items():
        if name.startswith("FIELD_"):
            continue  # QMetaType.Type and QVariant.Type are distinct enums with the same numbers
        found = [compat.resolve((s,), lambda head: getattr(core, head, None), Qgis.QGIS_VERSION_INT)[0]
                 for s in spellings if _has(s)]
        values = {v.value if hasattr(v, "value") else int(v) for v in found}
        assert len(values) == 1, (name, values)


def test_the_chosen_values_are_what_the_api_takes():
    param = QgsProcessingParameterNumber("N", "n", compat.NUMBER_DOUBLE, optional=True)
    assert param.dataType() == compat.NUMBER_DOUBLE
    param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
    assert param.flags() & compat.PARAMETER_ADVANCED
    assert isinstance(param, QgsProcessingParameterDefinition)
    numeric = {name: QgsField(name, getattr(compat, name)).isNumeric()
               for name in ("FIELD_INT", "FIELD_LONGLONG", "FIELD_DOUBLE", "FIELD_STRING", "FIELD_BOOL")}
    assert numeric == {"FIELD_INT": True, "FIELD_LONGLONG": True, "FIELD_DOUBLE": True, "FIELD_STRING": False,
                       "FIELD_BOOL": False}
    wkt = QgsCoordinateReferenceSystem("EPSG:32625").toWkt(compat.CRS_WKT2_2019)
    assert wkt.startswith("PROJCRS[") and "UTM zone 25N" in wkt
    assert compat.QAction.__name__ == "QAction"


def test_no_qgis_enum_the_plugin_names_was_moved_into_qgis_without_compat():
    """Every ``QgsX.Enum.Member`` in the plugin and its tests: if this QGIS has moved ``QgsX.Enum`` into
    ``Qgis`` (the old one is then an alias), they must go through compat (which names both)."""
    chains = set()
    for path in [*PLUGIN.rglob("*.py"), *(ROOT / "tests" / "qgis").rglob("*.py")]:
        if path.name == "compat.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute) \
                    and isinstance(node.value.value, ast.Name) and re.match(r"Qgs[A-Z]", node.value.value.id):
                chains.add((node.value.value.id, node.value.attr))
    assert ("QgsTask", "Flag") in chains  # the scan sees the plugin's enums
    moved = []
    for cls, enum in sorted(chains):
        value = getattr(getattr(core, cls, None), enum, None)
        if value is not None and any(getattr(Qgis, n, None) is value for n in dir(Qgis)):
            moved.append(f"{cls}.{enum}")
    assert not moved, moved

