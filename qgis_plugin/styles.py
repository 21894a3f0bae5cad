"""The result layers as a QGIS user wants them: opened, styled, and tagged for the map tool.

Only ``qgis.core``: used by the Processing algorithms (headless too) and the dialog.
"""

from __future__ import annotations

import contextlib
import sqlite3
from pathlib import Path

from qgis.core import (
    QgsColorRampShader,
    QgsFillSymbol,
    QgsLineSymbol,
    QgsMarkerSymbol,
    QgsPalLayerSettings,
    QgsProject,
    QgsRasterLayer,
    QgsRasterShader,
    QgsSingleBandPseudoColorRenderer,
    QgsSingleSymbolRenderer,
    QgsStyle,
    QgsTextFormat,
    QgsVectorLayer,
    QgsVectorLayerSimpleLabeling,
)
from qgis.PyQt.QtGui import QColor

from . import compat

#: Custom-property prefix on layers the plugin made. The map tool reads the
#: survey inputs back from the footprints layer (saved with the project).
PROP = "lsgis/"

#: Most coverage classes shown; counts above the last share its colour.
MAX_COVERAGE_CLASSES = 10


def has_seamlines(gpkg) -> bool:
    """Whether the GeoPackage holds a mosaic's ``seamlines`` layer (``lsgis footprints`` writes none)."""
    layer = QgsVectorLayer(f"{gpkg}|layername=seamlines", "seamlines", "ogr")
    return layer.isValid() and layer.fields().indexOf("index") >= 0


def gpkg_layers(gpkg, stem=None) -> dict:
    """``{"footprints", "seamlines", "track", "coverage"}`` layers of a survey GeoPackage (not added anywhere).

    ``seamlines`` only when the GeoPackage has them (a mosaic's).
    """
    gpkg = str(gpkg)
    stem = stem or Path(gpkg).stem
    layers = {"footprints": QgsVectorLayer(f"{gpkg}|layername=footprints", f"{stem} footprints", "ogr")}
    if has_seamlines(gpkg):
        layers["seamlines"] = QgsVectorLayer(f"{gpkg}|layername=seamlines", f"{stem} seamlines", "ogr")
    layers["track"] = QgsVectorLayer(f"{gpkg}|layername=track", f"{stem} track", "ogr")
    layers["coverage"] = QgsRasterLayer(f"GPKG:{gpkg}:coverage", f"{stem} coverage", "gdal")
    return layers


def layer_uris(gpkg, seamlines=False) -> dict:
    """Data source strings of the GeoPackage layers (Processing outputs); ``seamlines`` for a mosaic's."""
    uris = {"footprints": f"{gpkg}|layername=footprints", "track": f"{gpkg}|layername=track",
            "coverage": f"GPKG:{gpkg}:coverage"}
    if seamlines:
        uris["seamlines"] = f"{gpkg}|layername=seamlines"
    return uris


def style_footprints(layer: QgsVectorLayer):
    """Semi-transparent outlines (the mosaic shows through), labelled by frame index."""
    layer.setRenderer(QgsSingleSymbolRenderer(QgsFillSymbol.createSimple({
        "color": "255,140,0,25", "outline_color": "255,140,0,200", "outline_width": "0.3",
        "outline_width_unit": "MM"})))
    label = QgsPalLayerSettings()
    label.fieldName = "index"
    label.placement = compat.LABEL_OVER_POINT
    text = QgsTextFormat()
    text.setSize(7)
    text.setColor(QColor(120, 60, 0))
    label.setFormat(text)
    layer.setLabeling(QgsVectorLayerSimpleLabeling(label))
    layer.setLabelsEnabled(True)
    layer.triggerRepaint()


def style_seamlines(layer: QgsVectorLayer):
    """Outlines only, thin and dark: where the mosaic switches from one frame to the next."""
    layer.setRenderer(QgsSingleSymbolRenderer(QgsFillSymbol.createSimple({
        "style": "no", "outline_color": "200,0,120,220", "outline_width": "0.35", "outline_width_unit": "MM"})))
    layer.triggerRepaint()


def style_track(layer: QgsVectorLayer):
    layer.setRenderer(QgsSingleSymbolRenderer(QgsLineSymbol.createSimple({
        "line_color": "30,30,30,255", "line_width": "0.5", "line_width_unit": "MM"})))
    layer.triggerRepaint()


def coverage_maximum(layer: QgsRasterLayer) -> float | None:
    """The largest frame count of a GeoPackage coverage, from the file's own per-tile statistics.

    The GeoPackage gridded-coverage extension keeps each tile's min/max in
    ``gpkg_2d_gridded_tile_ancillary``; reading them needs no pass over the
    pixels and, unlike GDAL's statistics (which QGIS's GDAL 3.10 saves to a
    ``.gpkg.aux.xml`` beside the output when the file is opened read-only),
    leaves nothing behind. None when the layer is not such a coverage.
    """
    source = layer.source()
    if not source.upper().startswith("GPKG:"):
        return None
    path, _, table = source[len("GPKG:"):].rpartition(":")
    if not path or not Path(path).is_file():
        return None
    try:
        with contextlib.closing(sqlite3.connect(f"{Path(path).resolve().as_uri()}?mode=ro", uri=True)) as db:
            row = db.execute('SELECT MAX("max") FROM gpkg_2d_gridded_tile_ancillary WHERE tpudt_name = ?',
                             (table,)).fetchone()
    except sqlite3.Error:
        return None
    return None if row is None or row[0] is None else float(row[0])


def style_coverage(layer: QgsRasterLayer):
    """Graduated palette, one class per frame count (0 transparent), with its legend."""
    provider = layer.dataProvider()
    maximum = coverage_maximum(layer)
    if maximum is None:  # not an lsgis GeoPackage coverage: GDAL's statistics
        maximum = provider.bandStatistics(1, compat.STATISTIC_MAX).maximumValue
    top = max(1, min(int(maximum), MAX_COVERAGE_CLASSES))
    ramp = QgsStyle.defaultStyle().colorRamp("Viridis")
    items = []
    for k in range(1, top + 1):
        t = (k - 1) / max(top - 1, 1)
        colour = ramp.color(t) if ramp is not None else QColor.fromHsvF(0.66 * (1 - t), 0.8, 0.9)
        label = f"{k} frame" + ("s" if k > 1 else "") + ("+" if k == top and top == MAX_COVERAGE_CLASSES else "")
        items.append(QgsColorRampShader.ColorRampItem(k + 0.5 if k < top else float("inf"), colour, label))
    shader = QgsColorRampShader(1, top)
    shader.setColorRampType(compat.SHADER_DISCRETE)
    # Discrete: each item colours the values up to its bound; 0 (no frame) stays transparent below.
    zero = QgsColorRampShader.ColorRampItem(0.5, QColor(0, 0, 0, 0), "0")
    shader.setColorRampItemList([zero] + items)
    raster_shader = QgsRasterShader()
    raster_shader.setRasterShaderFunction(shader)
    renderer = QgsSingleBandPseudoColorRenderer(provider, 1, raster_shader)
    renderer.setClassificationMin(0)
    renderer.setClassificationMax(top)
    layer.setRenderer(renderer)
    layer.setOpacity(0.7)
    layer.triggerRepaint()


STYLES = {"footprints": style_footprints, "seamlines": style_seamlines, "track": style_track,
          "coverage": style_coverage}


def style_links(layer: QgsVectorLayer):
    """The matched pairs of an ``lsgis optimize`` report: thin blue lines between the frames' principal points."""
    layer.setRenderer(QgsSingleSymbolRenderer(QgsLineSymbol.createSimple({
        "line_color": "20,90,220,180", "line_width": "0.25", "line_width_unit": "MM"})))
    layer.triggerRepaint()


def _style_points(layer: QgsVectorLayer, name: str, colour: str):
    layer.setRenderer(QgsSingleSymbolRenderer(QgsMarkerSymbol.createSimple({
        "name": name, "color": colour, "outline_color": "0,0,0,255", "size": "3", "size_unit": "MM"})))
    layer.triggerRepaint()


#: The layers of an ``lsgis optimize --report`` GeoPackage (its footprints are a survey's).
REPORT_STYLES = {"links": style_links, "footprints": style_footprints,
                 "fixes": lambda layer: _style_points(layer, "cross_fill", "230,30,30,255"),
                 "fiducials": lambda layer: _style_points(layer, "star", "30,200,80,255")}


#: The terrain model inputs :func:`tag_footprints` keeps (the backend's ``DEM_KEYS``), with the
#: defaults of a survey dict that leaves one out (the backend's and lsgis's).
DEM_DEFAULTS = {"dem": None, "dem_band": 1, "dem_depth_positive": None, "altimeter": "dvl",
                "altitude_smoothing": 0.0}
#: ``dem_depth_positive`` as stored: a custom property keeps a string, and None (the file's tag) is not False.
DEPTH_POSITIVE = {None: "", True: "depths", False: "elevations"}


def tag_footprints(layer, survey: dict):
    """Remember the survey inputs on the footprints layer, for "Identify source frames".

    ``survey``: navigation, camera, fov ((h, v) or None), crs, degrees, pixel_size, and the
    terrain model the frames were projected onto: dem (a file, or None for the flat seafloor),
    dem_band, dem_depth_positive (None, True or False), altimeter, altitude_smoothing
    (:data:`DEM_DEFAULTS` for those left out).
    """
    layer.setCustomProperty(PROP + "role", "footprints")
    for key in ("navigation", "camera", "crs"):
        layer.setCustomProperty(PROP + key, str(survey.get(key) or ""))
    fov = survey.get("fov")
    layer.setCustomProperty(PROP + "fov", " ".join(repr(float(v)) for v in fov) if fov else "")
    layer.setCustomProperty(PROP + "degrees", "1" if survey.get("degrees") else "0")
    size = survey.get("pixel_size")
    layer.setCustomProperty(PROP + "pixel_size", repr(float(size)) if size else "")
    dem = {**DEM_DEFAULTS, **{k: survey[k] for k in DEM_DEFAULTS if survey.get(k) is not None}}
    layer.setCustomProperty(PROP + "dem", str(dem["dem"] or ""))
    layer.setCustomProperty(PROP + "dem_band", str(int(dem["dem_band"])))
    layer.setCustomProperty(PROP + "dem_depth_positive", DEPTH_POSITIVE[dem["dem_depth_positive"]])
    layer.setCustomProperty(PROP + "altimeter", str(dem["altimeter"]))
    layer.setCustomProperty(PROP + "altitude_smoothing", repr(float(dem["altitude_smoothing"])))


def survey_of(layer) -> dict | None:
    """The survey inputs :func:`tag_footprints` stored, or None for an untagged layer.

    A layer tagged before the terrain model was kept (an older project) reads as the flat seafloor.
    """
    if layer.customProperty(PROP + "role") != "footprints":
        return None
    get = lambda key: layer.customProperty(PROP + key) or None  # noqa: E731
    fov = get("fov")
    size = get("pixel_size")
    depth_positive = {v: k for k, v in DEPTH_POSITIVE.items()}.get(get("dem_depth_positive") or "")
    return {"navigation": get("navigation"), "camera": get("camera"), "crs": get("crs"),
            "fov": tuple(float(v) for v in fov.split()) if fov else None,
            "degrees": get("degrees") == "1", "pixel_size": float(size) if size else None,
            "dem": get("dem"), "dem_band": int(get("dem_band") or DEM_DEFAULTS["dem_band"]),
            "dem_depth_positive": depth_positive, "altimeter": get("altimeter") or DEM_DEFAULTS["altimeter"],
            "altitude_smoothing": float(get("altitude_smoothing") or DEM_DEFAULTS["altitude_smoothing"])}


def add_results(gpkg, mosaic=None, survey=None, project=None, group_name=None) -> list:
    """Add the mosaic (if any) and the GeoPackage layers to the project, styled, in one group.

    Returns the layers added, top first. Invalid layers are not added
    (the caller reports them).
    """
    project = project or QgsProject.instance()
    stem = Path(mosaic or gpkg).stem
    layers = gpkg_layers(gpkg, stem)
    ordered = list(layers.values())  # footprints, seamlines (a mosaic's), track, coverage
    if mosaic:
        ordered.append(QgsRasterLayer(str(mosaic), f"{stem} mosaic", "gdal"))
    bad = [lyr.name() for lyr in ordered if not lyr.isValid()]
    if bad:
        raise ValueError(f"QGIS cannot open {', '.join(bad)}")
    for role, layer in layers.items():
        STYLES[role](layer)
    if survey is not None:
        tag_footprints(layers["footprints"], survey)
    root = project.layerTreeRoot()
    group = root.insertGroup(0, group_name or f"lsgis: {stem}")
    for layer in ordered:
        project.addMapLayer(layer, False)
        group.addLayer(layer)
    return ordered
