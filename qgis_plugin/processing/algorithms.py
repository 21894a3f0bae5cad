"""The lsgis algorithms of the Processing Toolbox: glue from parameters to :mod:`..backend`.

Each algorithm reads its parameters, calls one backend operation (the
library in process, or the ``lsgis`` executable) and hands QGIS the outputs;
lsgis's one-line errors become :class:`QgsProcessingException` messages.
"""

from __future__ import annotations

import os
from pathlib import Path

from qgis.core import (
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsFeature,
    QgsFeatureSink,
    QgsField,
    QgsFields,
    QgsGeometry,
    QgsProcessingAlgorithm,
    QgsProcessingContext,
    QgsProcessingException,
    QgsProcessingLayerPostProcessorInterface,
    QgsProcessingOutputRasterLayer,
    QgsProcessingOutputVectorLayer,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterCrs,
    QgsProcessingParameterEnum,
    QgsProcessingParameterExtent,
    QgsProcessingParameterFeatureSink,
    QgsProcessingParameterFeatureSource,
    QgsProcessingParameterFile,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterNumber,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProcessingUtils,
    QgsProviderRegistry,
    QgsRasterLayer,
    QgsVectorLayer,
)
from qgis.PyQt.QtCore import QCoreApplication

from .. import compat, settings
from ..backend import LsgisRunError, RunCancelled
from ..styles import STYLES, layer_uris, tag_footprints

#: ``lsgis cog --blend`` choices; the first (multiband, seam-free) is the default.
BLEND_MODES = ["multiband", "nadir", "last", "first", "mean"]
NAV_FILTER = "Navigation (*.txt *.csv *.nav *.tsv);;All files (*.*)"
#: What a terrain model's values are (the DEM values choice): its label, and ``dem_depth_positive``.
DEM_VALUES = [("from the file's tag", None), ("elevations, positive up", False), ("depths, positive down", True)]
#: ``--altimeter`` choices (:data:`lsgis.core.altimeter.ALTIMETERS`); the first is lsgis's default.
ALTIMETERS = ["dvl", "vertical"]

# Post-processors are called after processAlgorithm returns, from C++; a
# Python object only the C++ side refers to is garbage-collected first and
# QGIS crashes. Keep them here until they have run.
_POST_PROCESSORS = []


class StyleLayer(QgsProcessingLayerPostProcessorInterface):
    """Styles a result layer as it is loaded (and tags footprints for the map tool)."""

    def __init__(self, role, survey=None):
        super().__init__()
        self.role, self.survey = role, survey

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS API)
        STYLES[self.role](layer)
        if self.role == "footprints" and self.survey is not None:
            tag_footprints(layer, self.survey)
        if self in _POST_PROCESSORS:
            _POST_PROCESSORS.remove(self)


def feedback_progress(feedback):
    """An lsgis ``progress(fraction, message)`` feeding a QgsProcessingFeedback."""
    last = [None]

    def report(fraction, message):
        feedback.setProgress(100.0 * fraction)
        if message and message != last[0]:
            last[0] = message
            feedback.setProgressText(message)
    return report


def raster_layer_file(layer):
    """The file a raster layer reads (what lsgis is given), or None when it is not one GDAL file alone.

    A WMS, a GeoPackage raster table or a virtual layer has no such file; lsgis reads raster files,
    not QGIS layers.
    """
    parts = QgsProviderRegistry.instance().decodeUri(layer.providerType(), layer.source())
    path = parts.get("path") or layer.source()
    if layer.providerType() != "gdal" or parts.get("layerName") or not os.path.isfile(path):
        return None
    return path


class LsgisAlgorithm(QgsProcessingAlgorithm):
    """What the lsgis algorithms share: naming, the survey parameters, running the backend."""

    NAV, CAMERA, HFOV, VFOV, CRS = "NAV", "CAMERA", "HFOV", "VFOV", "CRS"
    DEGREES, SKIP_BAD_FRAMES, COVERAGE_CELL = "DEGREES", "SKIP_BAD_FRAMES", "COVERAGE_CELL"
    DEM, DEM_BAND, DEM_VALUES, ALTIMETER = "DEM", "DEM_BAND", "DEM_VALUES", "ALTIMETER"
    ALTITUDE_SMOOTHING = "ALTITUDE_SMOOTHING"
    OUTPUT_GPKG = "OUTPUT_GPKG"
    FOOTPRINTS, TRACK, COVERAGE, SEAMLINES = "FOOTPRINTS", "TRACK", "COVERAGE", "SEAMLINES"

    def tr(self, text):
        return QCoreApplication.translate("lsgis", text)

    def createInstance(self):  # noqa: N802
        return type(self)()

    #: The toolbox group (docs/qgis.md): "mosaic", "navigation" or "toolkit"; its title is GROUPS[GROUP].
    GROUP = "toolkit"
    GROUPS = {"mosaic": "Mosaic", "navigation": "Navigation", "toolkit": "Toolkit"}

    def group(self):
        return self.tr(self.GROUPS[self.GROUP])

    def groupId(self):  # noqa: N802
        return self.GROUP

    def helpUrl(self):  # noqa: N802
        return "https://github.com/lsgis/lsgis/blob/main/docs/qgis.md"

    # -- survey inputs -----------------------------------------------------

    def add_survey_parameters(self, coverage=True, crs=True):
        """Navigation, camera or field of view, CRS (unless ``crs`` is False: an operation that needs none),
        the advanced angle-unit and bad-frame flags, and the coverage cell (if ``coverage``)."""
        self.addParameter(QgsProcessingParameterFile(
            self.NAV, self.tr("Navigation file (image, x, y, altitude, heading, pitch, roll)"),
            fileFilter=NAV_FILTER))
        self.addParameter(QgsProcessingParameterFile(
            self.CAMERA, self.tr("Camera file (JSON)"), optional=True, fileFilter="Camera (*.json)"))
        for name, label in ((self.HFOV, "Horizontal field of view, degrees (instead of a camera file)"),
                            (self.VFOV, "Vertical field of view, degrees (instead of a camera file)")):
            self.addParameter(QgsProcessingParameterNumber(
                name, self.tr(label), compat.NUMBER_DOUBLE, optional=True,
                minValue=0.1, maxValue=179.0))
        if crs:
            self.addParameter(QgsProcessingParameterCrs(
                self.CRS, self.tr("CRS of the navigation's x, y (projected, metres)"), defaultValue="ProjectCrs"))
        for name, label in ((self.DEGREES, "Navigation angles are degrees (default radians)"),
                            (self.SKIP_BAD_FRAMES, "Skip bad frames instead of failing")):
            param = QgsProcessingParameterBoolean(name, self.tr(label), defaultValue=False)
            param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
            self.addParameter(param)
        if not coverage:
            return
        param = QgsProcessingParameterNumber(self.COVERAGE_CELL, self.tr("Coverage raster cell, m"),
                                             compat.NUMBER_DOUBLE, defaultValue=0.1,
                                             minValue=0.001)
        param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
        self.addParameter(param)

    def add_dem_parameters(self):
        """The optional terrain model the frames are projected onto, and (advanced) how to read it."""
        self.addParameter(QgsProcessingParameterRasterLayer(
            self.DEM, self.tr("Terrain model (DEM; empty: a flat seafloor)"), optional=True))
        advanced = [
            QgsProcessingParameterNumber(self.DEM_BAND, self.tr("DEM band"), compat.NUMBER_INTEGER, defaultValue=1,
                                         minValue=1),
            QgsProcessingParameterEnum(self.DEM_VALUES, self.tr("DEM values"),
                                       options=[label for label, _ in DEM_VALUES], defaultValue=0),
            QgsProcessingParameterEnum(self.ALTIMETER, self.tr("Altimeter (without a depth column: where the "
                                                               "altitude comes from)"),
                                       options=ALTIMETERS, defaultValue=0),
            QgsProcessingParameterNumber(self.ALTITUDE_SMOOTHING, self.tr("Altitude smoothing along the track, "
                                                                          "frames (without a depth column)"),
                                         compat.NUMBER_DOUBLE, defaultValue=0.0, minValue=0.0)]
        for param in advanced:
            param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
            self.addParameter(param)

    def dem_inputs(self, parameters, context) -> dict:
        """The backend's ``dem`` keywords (:data:`..backend.DEM_KEYS`); ``dem`` None: no terrain model."""
        value = parameters.get(self.DEM)
        if value is None or value == "":
            dem = None
        elif self.dem_is_a_file(parameters):
            dem = value
        else:
            layer = self.parameterAsRasterLayer(parameters, self.DEM, context)
            if layer is None:
                raise QgsProcessingException(self.invalidRasterError(parameters, self.DEM))
            dem = raster_layer_file(layer)
            if dem is None:
                raise QgsProcessingException(self.tr("{}: lsgis reads raster files; {} is not one (save it as a "
                                                     "GeoTIFF first)").format(self.DEM, layer.source()))
        return {"dem": dem, "dem_band": self.parameterAsInt(parameters, self.DEM_BAND, context),
                "dem_depth_positive": DEM_VALUES[self.parameterAsEnum(parameters, self.DEM_VALUES, context)][1],
                "altimeter": ALTIMETERS[self.parameterAsEnum(parameters, self.ALTIMETER, context)],
                "altitude_smoothing": self.parameterAsDouble(parameters, self.ALTITUDE_SMOOTHING, context)}

    def dem_is_a_file(self, parameters) -> bool:
        """The DEM is given as a file name: lsgis opens it, and says in one line what is wrong with it.

        QGIS would refuse a file it cannot open as a layer with a message naming no reason.
        """
        value = parameters.get(self.DEM) if self.parameterDefinition(self.DEM) is not None else None
        return isinstance(value, str) and os.path.isfile(value)

    def add_gpkg_outputs(self):
        self.addOutput(QgsProcessingOutputVectorLayer(self.FOOTPRINTS, self.tr("Footprints"),
                                                      compat.SOURCE_POLYGON))
        self.addOutput(QgsProcessingOutputVectorLayer(self.TRACK, self.tr("Track"), compat.SOURCE_LINE))
        self.addOutput(QgsProcessingOutputRasterLayer(self.COVERAGE, self.tr("Coverage")))

    def checkParameterValues(self, parameters, context):  # noqa: N802
        checked = {k: v for k, v in parameters.items() if k != self.DEM} if self.dem_is_a_file(parameters) \
            else parameters
        ok, message = super().checkParameterValues(checked, context)
        if not ok:
            return ok, message
        camera = self.parameterAsFile(parameters, self.CAMERA, context)
        fov = [self.optional_number(parameters, name, context) for name in (self.HFOV, self.VFOV)]
        if camera and any(v is not None for v in fov):
            return False, self.tr("Give a camera file or the field of view, not both")
        if not camera and any(v is None for v in fov):
            return False, self.tr("Give a camera file, or both the horizontal and vertical field of view")
        if self.parameterDefinition(self.CRS) is not None and \
                not self.parameterAsCrs(parameters, self.CRS, context).isValid():
            return False, self.tr("Choose the CRS of the navigation")
        return True, ""

    def optional_number(self, parameters, name, context):
        value = parameters.get(name)
        if value is None or value == "":
            return None
        return self.parameterAsDouble(parameters, name, context)

    def survey_inputs(self, parameters, context) -> dict:
        camera = self.parameterAsFile(parameters, self.CAMERA, context) or None
        fov = tuple(self.optional_number(parameters, n, context) for n in (self.HFOV, self.VFOV))
        return {"navigation": self.parameterAsFile(parameters, self.NAV, context), "camera": camera,
                "fov": None if camera or None in fov else fov,
                "crs": (crs_string(self.parameterAsCrs(parameters, self.CRS, context))
                        if self.parameterDefinition(self.CRS) is not None else None),
                "degrees": self.parameterAsBoolean(parameters, self.DEGREES, context),
                "skip_bad_frames": self.parameterAsBoolean(parameters, self.SKIP_BAD_FRAMES, context),
                "coverage_cell": (self.parameterAsDouble(parameters, self.COVERAGE_CELL, context)
                                  if self.parameterDefinition(self.COVERAGE_CELL) is not None else None)}

    def run_backend(self, operation, feedback, **kwargs):
        """Call one backend operation; lsgis errors and Cancel become QgsProcessingException."""
        try:
            backend = settings.backend(log_to=feedback.pushInfo)
            feedback.pushInfo(self.tr("lsgis runs {}").format(
                "in process" if backend.mode == "library" else f"as {backend.executable}"))
            return getattr(backend, operation)(**kwargs)
        except RunCancelled:
            raise QgsProcessingException(self.tr("Cancelled: no output was written")) from None
        except LsgisRunError as exc:
            raise QgsProcessingException(str(exc)) from None

    def load_gpkg_on_completion(self, gpkg, context, survey, seamlines=False):
        """Have QGIS open the GeoPackage's layers when the algorithm ends (styled); ``seamlines``: a mosaic's."""
        stem = Path(gpkg).stem
        uris = layer_uris(gpkg, seamlines)
        outputs = {"footprints": self.FOOTPRINTS, "seamlines": self.SEAMLINES, "track": self.TRACK,
                   "coverage": self.COVERAGE}
        for role in uris:
            details = QgsProcessingContext.LayerDetails(f"{stem} {role}", context.project(), outputs[role])
            processor = StyleLayer(role, survey)
            _POST_PROCESSORS.append(processor)
            details.setPostProcessor(processor)
            if role == "coverage":
                # Processing loads results from file paths only ("GPKG:file:table" is not one), so
                # the raster goes through the context's layer store, keyed by its layer id.
                layer = QgsRasterLayer(uris[role], details.name, "gdal")
                context.temporaryLayerStore().addMapLayer(layer)
                key = layer.id()
            else:
                details.layerTypeHint = QgsProcessingUtils.LayerHint.Vector
                key = uris[role]
            context.addLayerToLoadOnCompletion(key, details)


def crs_string(crs: QgsCoordinateReferenceSystem) -> str:
    """What lsgis's ``--crs`` takes: the authority id when there is one, else WKT."""
    return crs.authid() if crs.authid() else crs.toWkt(compat.CRS_WKT2_2019)


class BuildMosaicAlgorithm(LsgisAlgorithm):
    """``lsgis:buildmosaic``: the navigation-based mosaic (COG) and the survey GeoPackage."""

    GROUP = "mosaic"

    PIXEL_SIZE, BLEND, OUTPUT_MOSAIC = "PIXEL_SIZE", "BLEND", "OUTPUT_MOSAIC"
    NO_CORRECTION = "NO_CORRECTION"

    def name(self):
        return "buildmosaic"

    def displayName(self):  # noqa: N802
        return self.tr("Build navigation mosaic")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Projects every frame of a survey onto the seafloor plane from its navigation and "
                       "camera, and writes a Cloud-Optimized GeoTIFF mosaic plus a GeoPackage of frame "
                       "footprints, their seamlines (the pixels the mosaic took from each frame), the "
                       "camera track and a coverage count. Pixel size 0 or empty: the "
                       "median ground sampling distance. Blend multiband (default) hides seams: fine detail "
                       "from the nearest-nadir frame, coarser bands blended over wider seams; nadir is the "
                       "earlier default. Frames are corrected for the lamps' fall-off at their altitude and "
                       "given one gain per colour channel, unless raw pixels are asked for. With a terrain "
                       "model (DEM: any raster GDAL reads, in any CRS, e.g. from Seafloor from the navigation) "
                       "the frames are projected onto it instead of a flat seafloor: its values are "
                       "elevations or depths as its LSGIS_DEM_CONVENTION tag says, else as DEM values says; "
                       "the camera's height comes from the navigation's depth column, or without one from "
                       "the altitude (Altimeter: dvl, the mean of four beams at 30 degrees, or vertical).")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters()
        self.add_dem_parameters()
        self.addParameter(QgsProcessingParameterNumber(
            self.PIXEL_SIZE, self.tr("Pixel size, m (empty: median ground sampling distance)"),
            compat.NUMBER_DOUBLE, optional=True, minValue=0.0))
        self.addParameter(QgsProcessingParameterEnum(self.BLEND, self.tr("Blend"), options=BLEND_MODES,
                                                     defaultValue=0))
        self.addParameter(QgsProcessingParameterBoolean(
            self.NO_CORRECTION, self.tr("Raw pixels (no lamp correction)"), defaultValue=False))
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT_MOSAIC, self.tr("Mosaic")))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_GPKG, self.tr("Survey GeoPackage (empty: beside the mosaic)"), "GeoPackage (*.gpkg)",
            optional=True, createByDefault=True))
        self.add_gpkg_outputs()
        self.addOutput(QgsProcessingOutputVectorLayer(self.SEAMLINES, self.tr("Seamlines"),
                                                      compat.SOURCE_POLYGON))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        mosaic = self.parameterAsOutputLayer(parameters, self.OUTPUT_MOSAIC, context)
        if Path(mosaic).suffix.lower() not in (".tif", ".tiff"):
            raise QgsProcessingException(self.tr("The mosaic is a GeoTIFF: give a .tif file name"))
        gpkg = self.parameterAsFileOutput(parameters, self.OUTPUT_GPKG, context) or \
            str(Path(mosaic).with_suffix(".gpkg"))
        pixel_size = self.optional_number(parameters, self.PIXEL_SIZE, context) or None
        blend = BLEND_MODES[self.parameterAsEnum(parameters, self.BLEND, context)]
        raw = self.parameterAsBoolean(parameters, self.NO_CORRECTION, context)
        dem = self.dem_inputs(parameters, context)
        result = self.run_backend(
            "build_mosaic", feedback, navigation=survey["navigation"], mosaic=mosaic, gpkg=gpkg,
            crs=survey["crs"], camera=survey["camera"], fov=survey["fov"], pixel_size=pixel_size, blend=blend,
            correction="none" if raw else "lamp",
            degrees=survey["degrees"], skip_bad_frames=survey["skip_bad_frames"],
            coverage_cell=survey["coverage_cell"], progress=feedback_progress(feedback),
            cancelled=feedback.isCanceled, **dem)
        # The map tool builds frame GeoTIFFs on the same terrain model.
        survey.update(dem, pixel_size=result["pixel_size"])
        self.load_gpkg_on_completion(gpkg, context, survey, seamlines=True)
        uris = layer_uris(gpkg, seamlines=True)
        return {self.OUTPUT_MOSAIC: mosaic, self.OUTPUT_GPKG: gpkg, self.FOOTPRINTS: uris["footprints"],
                self.SEAMLINES: uris["seamlines"], self.TRACK: uris["track"], self.COVERAGE: uris["coverage"]}


class FootprintsAlgorithm(LsgisAlgorithm):
    """``lsgis:footprints``: footprints, track and coverage only; no frame decoded."""

    GROUP = "mosaic"

    def name(self):
        return "footprints"

    def displayName(self):  # noqa: N802
        return self.tr("Survey footprints (no mosaic)")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Writes the survey GeoPackage (frame footprints, camera track, coverage count) from "
                       "the navigation and camera alone, without decoding the frames: a preview of a "
                       "large survey in seconds. With a terrain model (DEM) each footprint is where the "
                       "frame's border rays meet it, as Build navigation mosaic projects the frames.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters()
        self.add_dem_parameters()
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_GPKG, self.tr("Survey GeoPackage"), "GeoPackage (*.gpkg)"))
        self.add_gpkg_outputs()

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        gpkg = self.parameterAsFileOutput(parameters, self.OUTPUT_GPKG, context)
        dem = self.dem_inputs(parameters, context)
        self.run_backend("footprints", feedback, navigation=survey["navigation"], gpkg=gpkg, crs=survey["crs"],
                         camera=survey["camera"], fov=survey["fov"], degrees=survey["degrees"],
                         skip_bad_frames=survey["skip_bad_frames"], coverage_cell=survey["coverage_cell"],
                         progress=feedback_progress(feedback), cancelled=feedback.isCanceled, **dem)
        # The map tool builds frame GeoTIFFs on the same terrain model.
        survey.update(dem, pixel_size=None)
        self.load_gpkg_on_completion(gpkg, context, survey)
        uris = layer_uris(gpkg)
        return {self.OUTPUT_GPKG: gpkg, self.FOOTPRINTS: uris["footprints"], self.TRACK: uris["track"],
                self.COVERAGE: uris["coverage"]}


class FindFramesAlgorithm(LsgisAlgorithm):
    """``lsgis:findframes``: the frames that see each input feature (or an extent)."""

    GROUP = "toolkit"

    GPKG, INPUT, EXTENT, LIMIT, OUTPUT = "GPKG", "INPUT", "EXTENT", "LIMIT", "OUTPUT"

    FIELDS = (("query_id", compat.FIELD_LONGLONG), ("rank", compat.FIELD_INT), ("frame_index", compat.FIELD_INT),
              ("image", compat.FIELD_STRING), ("path", compat.FIELD_STRING), ("distance_m", compat.FIELD_DOUBLE),
              ("x", compat.FIELD_DOUBLE), ("y", compat.FIELD_DOUBLE), ("altitude", compat.FIELD_DOUBLE),
              ("heading", compat.FIELD_DOUBLE), ("taken_from", compat.FIELD_BOOL))

    def name(self):
        return "findframes"

    def displayName(self):  # noqa: N802
        return self.tr("Find source frames")

    def shortHelpString(self):  # noqa: N802
        return self.tr("For each point or polygon of the input layer (or for an extent), lists the frames "
                       "whose footprint sees it, nearest nadir first, with their image paths. query_id is "
                       "the input feature's id (-1 for the extent).")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(self.GPKG, self.tr("Survey GeoPackage"),
                                                     fileFilter="GeoPackage (*.gpkg)"))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.INPUT, self.tr("Points or polygons"),
            [compat.SOURCE_POINT, compat.SOURCE_POLYGON], optional=True))
        self.addParameter(QgsProcessingParameterExtent(self.EXTENT, self.tr("Or an extent"), optional=True))
        self.addParameter(QgsProcessingParameterFile(
            self.NAV, self.tr("Navigation file (to resolve image paths; default: beside the GeoPackage)"),
            optional=True, fileFilter=NAV_FILTER))
        self.addParameter(QgsProcessingParameterNumber(
            self.LIMIT, self.tr("At most this many frames per feature (0: all)"),
            compat.NUMBER_INTEGER, defaultValue=0, minValue=0))
        self.addParameter(QgsProcessingParameterFeatureSink(self.OUTPUT, self.tr("Frames"),
                                                            compat.SOURCE_VECTOR))

    def checkParameterValues(self, parameters, context):  # noqa: N802
        ok, message = QgsProcessingAlgorithm.checkParameterValues(self, parameters, context)
        if ok and parameters.get(self.INPUT) in (None, "") and parameters.get(self.EXTENT) in (None, ""):
            return False, self.tr("Give a point or polygon layer, or an extent")
        return ok, message

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        gpkg = self.parameterAsFile(parameters, self.GPKG, context)
        footprints = QgsVectorLayer(layer_uris(gpkg)["footprints"], "footprints", "ogr")
        if not footprints.isValid():
            raise QgsProcessingException(self.tr("{}: no footprints layer QGIS can open").format(gpkg))
        target = footprints.crs()
        nav = self.parameterAsFile(parameters, self.NAV, context)
        base_dir = str(Path(nav).resolve().parent) if nav else None
        limit = self.parameterAsInt(parameters, self.LIMIT, context) or None

        queries = []  # (query_id, geometry in the GeoPackage's CRS)
        source = self.parameterAsSource(parameters, self.INPUT, context)
        if source is not None:
            transform = QgsCoordinateTransform(source.sourceCrs(), target, context.transformContext())
            for feature in source.getFeatures():
                geometry = QgsGeometry(feature.geometry())
                if geometry.isEmpty():
                    continue
                geometry.transform(transform)
                queries.append((feature.id(), geometry))
        elif parameters.get(self.EXTENT) not in (None, ""):
            queries.append((-1, self.parameterAsExtentGeometry(parameters, self.EXTENT, context, target)))

        fields = QgsFields()
        for name, kind in self.FIELDS:
            fields.append(QgsField(name, kind))
        sink, dest = self.parameterAsSink(parameters, self.OUTPUT, context, fields, compat.WKB_NO_GEOMETRY,
                                          QgsCoordinateReferenceSystem())
        if sink is None:
            raise QgsProcessingException(self.invalidSinkError(parameters, self.OUTPUT))
        for k, (query_id, geometry) in enumerate(queries):
            if feedback.isCanceled():
                break
            # Multi-part points (what many point layers hold) query as their single point.
            if geometry.type() == compat.GEOMETRY_POINT and geometry.isMultipart() and \
                    len(geometry.asMultiPoint()) == 1:
                geometry = QgsGeometry.fromPointXY(geometry.asMultiPoint()[0])
            found = self.run_backend("find_frames", feedback, gpkg=gpkg, wkt=geometry.asWkt(17),
                                     base_dir=base_dir, limit=limit)
            for rank, f in enumerate(found, start=1):
                out = QgsFeature(fields)
                out.setAttributes([int(query_id), rank, f["index"], f["image"], f["path"], f["distance_m"],
                                   f["x"], f["y"], f["altitude"], f["heading"], f.get("taken_from")])
                sink.addFeature(out, QgsFeatureSink.Flag.FastInsert)
            feedback.setProgress(100.0 * (k + 1) / len(queries))
        return {self.OUTPUT: dest}


ALGORITHMS = (BuildMosaicAlgorithm, FootprintsAlgorithm, FindFramesAlgorithm)
