"""QGIS API spellings that differ between the QGIS versions the plugin runs on (3.22 to 4.x).

QGIS 3.30 to 3.38 moved many enums into the ``Qgis`` namespace
(``QgsProcessingParameterNumber.Type.Double`` became
``Qgis.ProcessingNumberParameterType.Double``) and made ``QgsField`` take
``QMetaType.Type`` instead of ``QVariant.Type``; the old spellings live on in
QGIS 3 as deprecated aliases, and ``QVariant.Type`` is gone from PyQt6 (QGIS 4).
QGIS 3.22 has only the old ones. Each name here is the first spelling of
:data:`SPELLINGS` the running QGIS has, so the plugin names the current API
wherever it exists.

Everything else in the plugin uses the current spellings directly (scoped
Qt enums, ``Qgis.MessageLevel``), which QGIS 3.22 already has; the static check
``tests/test_qt6_static.py`` keeps the spellings below out of other modules.
"""

from __future__ import annotations

from qgis import core
from qgis.PyQt import QtCore

#: Name: its spellings, current first, the QGIS 3.22 one last.
SPELLINGS = {
    "NUMBER_DOUBLE": ("Qgis.ProcessingNumberParameterType.Double", "QgsProcessingParameterNumber.Type.Double"),
    "NUMBER_INTEGER": ("Qgis.ProcessingNumberParameterType.Integer", "QgsProcessingParameterNumber.Type.Integer"),
    "PARAMETER_ADVANCED": ("Qgis.ProcessingParameterFlag.Advanced",
                           "QgsProcessingParameterDefinition.Flag.FlagAdvanced"),
    "PARAMETER_OPTIONAL": ("Qgis.ProcessingParameterFlag.Optional",
                           "QgsProcessingParameterDefinition.Flag.FlagOptional"),
    "SOURCE_VECTOR": ("Qgis.ProcessingSourceType.Vector", "QgsProcessing.SourceType.TypeVector"),
    "SOURCE_POINT": ("Qgis.ProcessingSourceType.VectorPoint", "QgsProcessing.SourceType.TypeVectorPoint"),
    "SOURCE_LINE": ("Qgis.ProcessingSourceType.VectorLine", "QgsProcessing.SourceType.TypeVectorLine"),
    "SOURCE_POLYGON": ("Qgis.ProcessingSourceType.VectorPolygon", "QgsProcessing.SourceType.TypeVectorPolygon"),
    "FILE_FOLDER": ("Qgis.ProcessingFileParameterBehavior.Folder", "QgsProcessingParameterFile.Behavior.Folder"),
    "CRS_WKT2_2019": ("Qgis.CrsWktVariant.Wkt2_2019", "QgsCoordinateReferenceSystem.WktVariant.WKT2_2019"),
    "GEOMETRY_POINT": ("Qgis.GeometryType.Point", "QgsWkbTypes.GeometryType.PointGeometry"),
    "WKB_NO_GEOMETRY": ("Qgis.WkbType.NoGeometry", "QgsWkbTypes.Type.NoGeometry"),
    "LAYER_VECTOR": ("Qgis.LayerType.Vector", "QgsMapLayerType.VectorLayer"),
    "LAYER_FILTER_RASTER": ("Qgis.LayerFilter.RasterLayer", "QgsMapLayerProxyModel.Filter.RasterLayer"),
    "LABEL_OVER_POINT": ("Qgis.LabelPlacement.OverPoint", "QgsPalLayerSettings.Placement.OverPoint"),
    "SHADER_DISCRETE": ("Qgis.ShaderInterpolationMethod.Discrete", "QgsColorRampShader.Type.Discrete"),
    "STATISTIC_MAX": ("Qgis.RasterBandStatistic.Max", "QgsRasterBandStats.Stats.Max"),
    "RASTER_GRAY": ("Qgis.RasterColorInterpretation.GrayIndex", "QgsRaster.ColorInterpretation.GrayIndex"),
    "RASTER_ALPHA": ("Qgis.RasterColorInterpretation.AlphaBand", "QgsRaster.ColorInterpretation.AlphaBand"),
    "FIELD_BOOL": ("QMetaType.Type.Bool", "QVariant.Bool"),
    "FIELD_INT": ("QMetaType.Type.Int", "QVariant.Int"),
    "FIELD_LONGLONG": ("QMetaType.Type.LongLong", "QVariant.LongLong"),
    "FIELD_DOUBLE": ("QMetaType.Type.Double", "QVariant.Double"),
    "FIELD_STRING": ("QMetaType.Type.QString", "QVariant.String"),
}

#: Spellings (by prefix) that exist before the QGIS API takes them: the first QGIS version that does.
#: PyQt5 has ``QMetaType.Type``, but ``QgsField`` takes it from QGIS 3.38 only.
SINCE = {"QMetaType.Type": 33800}


def resolve(spellings, namespace, version: int):
    """The value of the first of ``spellings`` that ``namespace`` (a name lookup) has, and that spelling.

    A spelling under a prefix of :data:`SINCE` counts only from that QGIS ``version`` on.
    Raises AttributeError naming them all when none is there (a QGIS older than 3.22).
    """
    for spelling in spellings:
        if any(spelling.startswith(prefix) and version < since for prefix, since in SINCE.items()):
            continue
        head, *rest = spelling.split(".")
        value = namespace(head)
        for name in rest:
            value = getattr(value, name, None)
        if value is not None:
            return value, spelling
    raise AttributeError(f"QGIS {version} has none of {', '.join(spellings)}")


def _lookup(name):
    return getattr(core, name, None) or getattr(QtCore, name, None)


#: Name: the spelling chosen in this QGIS (for the tests and bug reports).
CHOSEN = {}
for _name, _spellings in SPELLINGS.items():
    globals()[_name], CHOSEN[_name] = resolve(_spellings, _lookup, core.Qgis.QGIS_VERSION_INT)
del _name, _spellings

# QAction and friends moved from QtWidgets to QtGui in Qt 6; QGIS 3's PyQt5 has them in QtWidgets only.
try:
    from qgis.PyQt.QtGui import QAction
except ImportError:
    from qgis.PyQt.QtWidgets import QAction

__all__ = ["QAction", "CHOSEN", "SPELLINGS", "resolve", *SPELLINGS]
