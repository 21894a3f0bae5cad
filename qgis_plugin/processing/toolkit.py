"""The lsgis toolkit algorithms: export an area, select frames, compare mosaics, write GMML, join navigation,
grid the seafloor from the navigation (bathymetry).

Same glue as :mod:`.algorithms`: parameters to one backend operation (the
library in process, or the ``lsgis`` executable), lsgis's one-line errors as
:class:`QgsProcessingException`, Cancel leaving no output behind.
"""

from __future__ import annotations

import math
from pathlib import Path

from qgis.core import (
    QgsFeature,
    QgsFields,
    QgsPalettedRasterRenderer,
    QgsProcessingAlgorithm,
    QgsProcessingContext,
    QgsProcessingException,
    QgsProcessingLayerPostProcessorInterface,
    QgsProcessingOutputNumber,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterCrs,
    QgsProcessingParameterEnum,
    QgsProcessingParameterExtent,
    QgsProcessingParameterFeatureSource,
    QgsProcessingParameterFile,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterNumber,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProcessingParameterString,
    QgsProcessingUtils,
    QgsVectorFileWriter,
    QgsWkbTypes,
)
from qgis.PyQt.QtGui import QColor

from .. import compat
from .algorithms import NAV_FILTER, LsgisAlgorithm, crs_string, feedback_progress, raster_layer_file

EXPORT_FILTER = "GeoTIFF (*.tif *.tiff);;PNG (*.png);;JPEG (*.jpg *.jpeg)"
EXPORT_EXTENSIONS = (".tif", ".tiff", ".png", ".jpg", ".jpeg")

# As in .algorithms: a post-processor only C++ refers to is collected before it runs.
_POST_PROCESSORS = []


def style_changes(layer):
    """The change mask: changed pixels red, the rest (0, and 255 = no data) transparent."""
    classes = [QgsPalettedRasterRenderer.Class(0, QColor(0, 0, 0, 0), "unchanged"),
               QgsPalettedRasterRenderer.Class(1, QColor(230, 30, 30, 255), "changed")]
    layer.setRenderer(QgsPalettedRasterRenderer(layer.dataProvider(), 1, classes))
    layer.triggerRepaint()


class StyleWith(QgsProcessingLayerPostProcessorInterface):
    """Applies ``style(layer)`` to a result layer as it is loaded."""

    def __init__(self, style):
        super().__init__()
        self.style = style

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS API)
        self.style(layer)
        if self in _POST_PROCESSORS:
            _POST_PROCESSORS.remove(self)


def raster_file(algorithm, parameters, name, context) -> str:
    """The file of a raster-layer parameter: lsgis reads raster files, not QGIS layers."""
    layer = algorithm.parameterAsRasterLayer(parameters, name, context)
    if layer is None:
        raise QgsProcessingException(algorithm.invalidRasterError(parameters, name))
    path = raster_layer_file(layer)
    if path is None:
        raise QgsProcessingException(algorithm.tr("{}: lsgis reads raster files; {} is not one (save it as a "
                                                  "GeoTIFF first)").format(name, layer.source()))
    return path


def load_on_completion(context, path, name, output, post_processor=None, vector=False):
    """Have QGIS open ``path`` when the algorithm ends (toolbox, runAndLoadResults)."""
    details = QgsProcessingContext.LayerDetails(name, context.project(), output)
    details.layerTypeHint = (QgsProcessingUtils.LayerHint.Vector if vector else QgsProcessingUtils.LayerHint.Raster)
    if post_processor is not None:
        _POST_PROCESSORS.append(post_processor)
        details.setPostProcessor(post_processor)
    context.addLayerToLoadOnCompletion(path, details)


class ExportAreaAlgorithm(LsgisAlgorithm):
    """``lsgis:exportarea``: an area of a mosaic as GeoTIFF, PNG or JPEG with world file (``lsgis export``)."""

    GROUP = "toolkit"

    INPUT, EXTENT, POLYGON, QUALITY, OUTPUT = "INPUT", "EXTENT", "POLYGON", "QUALITY", "OUTPUT"

    def name(self):
        return "exportarea"

    def displayName(self):  # noqa: N802
        return self.tr("Export mosaic area")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Writes an area of a mosaic, for other GIS software: a GeoTIFF (+ .tfw world file and "
                       ".prj), or a PNG or JPEG (+ world file and .aux.xml with the CRS). The area is an extent, "
                       "snapped outward to the mosaic's pixel grid, or the polygons of a layer (selected "
                       "features only if so chosen): their bounding box, with pixels outside every polygon "
                       "masked out. The mosaic's pixel size is kept.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterRasterLayer(self.INPUT, self.tr("Mosaic")))
        self.addParameter(QgsProcessingParameterExtent(self.EXTENT, self.tr("Extent"), optional=True))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.POLYGON, self.tr("Or polygons (pixels outside them are masked)"),
            [compat.SOURCE_POLYGON], optional=True))
        param = QgsProcessingParameterNumber(self.QUALITY, self.tr("JPEG quality"),
                                             compat.NUMBER_INTEGER, defaultValue=90,
                                             minValue=1, maxValue=100)
        param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
        self.addParameter(param)
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("Exported area"),
                                                                EXPORT_FILTER))

    def checkParameterValues(self, parameters, context):  # noqa: N802
        ok, message = QgsProcessingAlgorithm.checkParameterValues(self, parameters, context)
        if not ok:
            return ok, message
        given = [name for name in (self.EXTENT, self.POLYGON) if parameters.get(name) not in (None, "")]
        if not given:
            return False, self.tr("Give an extent or a polygon layer")
        if len(given) == 2:
            return False, self.tr("Give an extent or a polygon layer, not both")
        return True, ""

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        mosaic_layer = self.parameterAsRasterLayer(parameters, self.INPUT, context)
        mosaic = raster_file(self, parameters, self.INPUT, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        if Path(output).suffix.lower() not in EXPORT_EXTENSIONS:
            raise QgsProcessingException(self.tr("Export to a .tif, .png or .jpg file"))
        bbox = polygon = None
        if parameters.get(self.POLYGON) not in (None, ""):
            polygon = self.polygon_file(parameters, context, feedback)
        else:
            e = self.parameterAsExtent(parameters, self.EXTENT, context, mosaic_layer.crs())
            bbox = (e.xMinimum(), e.yMinimum(), e.xMaximum(), e.yMaximum())
        quality = self.parameterAsInt(parameters, self.QUALITY, context)
        result = self.run_backend("export_area", feedback, mosaic=mosaic, output=output, bbox=bbox, polygon=polygon,
                                  quality=quality, progress=feedback_progress(feedback),
                                  cancelled=feedback.isCanceled)
        if result["window"] is not None:
            col, row, w, h = result["window"]
            feedback.pushInfo(self.tr("exported {} x {} px from column {}, row {} ({} valid) + {}").format(
                w, h, col, row, result["valid_pixels"], ", ".join(Path(p).name for p in result["files"][1:])))
        load_on_completion(context, output, Path(output).stem, self.OUTPUT)
        return {self.OUTPUT: output}

    def polygon_file(self, parameters, context, feedback) -> str:
        """The polygon layer's features (selected only, if so asked) in a temporary GeoPackage lsgis reads."""
        source = self.parameterAsSource(parameters, self.POLYGON, context)
        if source is None:
            raise QgsProcessingException(self.invalidSourceError(parameters, self.POLYGON))
        path = QgsProcessingUtils.generateTempFilename("lsgis_polygons.gpkg")
        options = QgsVectorFileWriter.SaveVectorOptions()
        options.driverName = "GPKG"
        options.layerName = "polygons"
        writer = QgsVectorFileWriter.create(path, QgsFields(), QgsWkbTypes.multiType(source.wkbType()),
                                            source.sourceCrs(), context.transformContext(), options)
        if writer.hasError() != QgsVectorFileWriter.WriterError.NoError:
            raise QgsProcessingException(self.tr("cannot write {}: {}").format(path, writer.errorMessage()))
        count = 0
        for feature in source.getFeatures():
            if feedback.isCanceled():
                break
            geometry = feature.geometry()
            if geometry.isEmpty():
                continue
            geometry.convertToMultiType()
            out = QgsFeature()
            out.setGeometry(geometry)
            writer.addFeature(out)
            count += 1
        del writer  # closes the file
        if not count:
            raise QgsProcessingException(self.tr("{}: no polygon (nothing selected?)").format(self.POLYGON))
        return path


class SelectFramesAlgorithm(LsgisAlgorithm):
    """``lsgis:selectframes``: a navigation subset with at most F overlap between kept frames (``lsgis select``)."""

    GROUP = "navigation"

    MAX_OVERLAP, OUTPUT, SELECTED, FRAMES = "MAX_OVERLAP", "OUTPUT", "SELECTED", "FRAMES"

    def name(self):
        return "selectframes"

    def displayName(self):  # noqa: N802
        return self.tr("Select frames by overlap")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Writes the navigation rows of the frames to keep, in navigation order: frame i is kept "
                       "when the kept earlier frames cover at most this fraction of its footprint (0.05 in the "
                       "seed). The output has the input's layout and angle unit, and finds the same images; "
                       "build a mosaic from it with Build navigation mosaic.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters(coverage=False)
        self.addParameter(QgsProcessingParameterNumber(
            self.MAX_OVERLAP, self.tr("Largest fraction of a frame the kept earlier frames may cover"),
            compat.NUMBER_DOUBLE, defaultValue=0.05, minValue=0.0, maxValue=1.0))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("Selected navigation"),
                                                                "Navigation (*.txt)"))
        self.addOutput(QgsProcessingOutputNumber(self.SELECTED, self.tr("Frames kept")))
        self.addOutput(QgsProcessingOutputNumber(self.FRAMES, self.tr("Frames in the survey")))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        max_overlap = self.parameterAsDouble(parameters, self.MAX_OVERLAP, context)
        result = self.run_backend("select_frames", feedback, navigation=survey["navigation"], output=output,
                                  max_overlap=max_overlap, crs=survey["crs"], camera=survey["camera"],
                                  fov=survey["fov"], degrees=survey["degrees"],
                                  skip_bad_frames=survey["skip_bad_frames"], progress=feedback_progress(feedback),
                                  cancelled=feedback.isCanceled)
        feedback.pushInfo(self.tr("selected {} of {} frames (max overlap {:g})").format(
            result["selected"], result["frames"], max_overlap))
        return {self.OUTPUT: output, self.SELECTED: result["selected"], self.FRAMES: result["frames"]}


class CompareMosaicsAlgorithm(LsgisAlgorithm):
    """``lsgis:comparemosaics``: co-register two mosaics, their difference and a change mask (``lsgis compare``)."""

    GROUP = "toolkit"

    A, B, K_SIGMA, THRESHOLD, CLEAN = "A", "B", "K_SIGMA", "THRESHOLD", "CLEAN"
    OUTPUT_DIFF, OUTPUT_CHANGES = "OUTPUT_DIFF", "OUTPUT_CHANGES"
    SHIFT, SHIFT_X, SHIFT_Y, CHANGED_FRACTION = "SHIFT", "SHIFT_X", "SHIFT_Y", "CHANGED_FRACTION"

    def name(self):
        return "comparemosaics"

    def displayName(self):  # noqa: N802
        return self.tr("Compare mosaics")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Co-registers mosaic B (a later survey) onto mosaic A (the reference) of the same area, "
                       "then writes their difference (float32, B - A on A's grid) and a change mask (1 changed, "
                       "0 not, 255 no data) where |B - A| exceeds K robust standard deviations. The shift found "
                       "(where a feature sits in B minus where it sits in A, metres, x east, y north) is in the "
                       "log and in the SHIFT_X, SHIFT_Y and SHIFT outputs.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterRasterLayer(self.A, self.tr("Mosaic A (reference)")))
        self.addParameter(QgsProcessingParameterRasterLayer(self.B, self.tr("Mosaic B (later survey)")))
        self.addParameter(QgsProcessingParameterNumber(
            self.K_SIGMA, self.tr("Changed where |B - A| exceeds this many robust standard deviations"),
            compat.NUMBER_DOUBLE, defaultValue=4.0, minValue=0.0))
        param = QgsProcessingParameterNumber(
            self.THRESHOLD, self.tr("Or an absolute |B - A| threshold (instead of K sigma)"),
            compat.NUMBER_DOUBLE, optional=True, minValue=0.0)
        param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
        self.addParameter(param)
        param = QgsProcessingParameterNumber(
            self.CLEAN, self.tr("Drop isolated changed pixels: opening radius, px (0 keeps all)"),
            compat.NUMBER_INTEGER, defaultValue=1, minValue=0)
        param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
        self.addParameter(param)
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT_DIFF, self.tr("Difference")))
        self.addParameter(QgsProcessingParameterRasterDestination(
            self.OUTPUT_CHANGES, self.tr("Change mask (empty: beside the difference)"), optional=True,
            createByDefault=True))
        for name, label in ((self.SHIFT_X, "Shift of B against A, x (east), m"),
                            (self.SHIFT_Y, "Shift of B against A, y (north), m"),
                            (self.SHIFT, "Shift of B against A, length, m"),
                            (self.CHANGED_FRACTION, "Fraction of the common area changed")):
            self.addOutput(QgsProcessingOutputNumber(name, self.tr(label)))

    def checkParameterValues(self, parameters, context):  # noqa: N802  (no survey parameters here)
        return QgsProcessingAlgorithm.checkParameterValues(self, parameters, context)

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        a = raster_file(self, parameters, self.A, context)
        b = raster_file(self, parameters, self.B, context)
        diff = self.parameterAsOutputLayer(parameters, self.OUTPUT_DIFF, context)
        changes = self.parameterAsOutputLayer(parameters, self.OUTPUT_CHANGES, context)
        for path in (diff, changes):
            if path and Path(path).suffix.lower() not in (".tif", ".tiff"):
                raise QgsProcessingException(self.tr("The outputs are GeoTIFFs: give .tif file names"))
        given_changes = bool(changes)
        if not changes:
            changes = str(Path(diff).with_name(Path(diff).stem + ".changes.tif"))
        threshold = self.optional_number(parameters, self.THRESHOLD, context)
        result = self.run_backend("compare_mosaics", feedback, a=a, b=b, output=diff, changes=changes,
                                  k_sigma=self.parameterAsDouble(parameters, self.K_SIGMA, context),
                                  threshold=threshold, clean_px=self.parameterAsInt(parameters, self.CLEAN, context),
                                  progress=feedback_progress(feedback), cancelled=feedback.isCanceled)
        dx, dy = result["shift"] if result["shift"] is not None else (math.nan, math.nan)
        px = result["shift_px"] or (math.nan, math.nan)
        feedback.pushInfo(self.tr("shift of B against A: dx {:+.4f} m, dy {:+.4f} m ({:+.2f}, {:+.2f} px)").format(
            dx, dy, px[0], px[1]))
        if result["changed_fraction"] is not None:
            feedback.pushInfo(self.tr("changed: {:.2f}% of the area in common (robust sigma {:.3g}, "
                                      "threshold {:.3g})").format(100 * result["changed_fraction"],
                                                                 result["sigma"], result["threshold"]))
        style = StyleWith(style_changes)
        if given_changes and context.willLoadLayerOnCompletion(changes):
            _POST_PROCESSORS.append(style)
            context.layerToLoadOnCompletionDetails(changes).setPostProcessor(style)
        elif not given_changes and context.willLoadLayerOnCompletion(diff):
            load_on_completion(context, changes, Path(changes).stem, self.OUTPUT_CHANGES, style)
        return {self.OUTPUT_DIFF: diff, self.OUTPUT_CHANGES: changes, self.SHIFT_X: dx, self.SHIFT_Y: dy,
                self.SHIFT: math.hypot(dx, dy), self.CHANGED_FRACTION: result["changed_fraction"]}


class WriteGmmlAlgorithm(LsgisAlgorithm):
    """``lsgis:writegmml``: the survey's GMML file, the mosaic's blueprint (``lsgis gmml``)."""

    GROUP = "toolkit"

    PIXEL_SIZE, OUTPUT, FRAMES = "PIXEL_SIZE", "OUTPUT", "FRAMES"

    def name(self):
        return "writegmml"

    def displayName(self):  # noqa: N802
        return self.tr("Write GMML")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Writes the survey's GMML file: the mosaic grid, the camera, and for each frame its pose, "
                       "its homography onto the mosaic and its overlapping frames (seed Appendix A2). "
                       "`lsgis cog --gmml FILE` builds the same mosaic from it. Pixel size 0 or empty: the "
                       "median ground sampling distance.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters(coverage=False)
        self.addParameter(QgsProcessingParameterNumber(
            self.PIXEL_SIZE, self.tr("Pixel size, m (empty: median ground sampling distance)"),
            compat.NUMBER_DOUBLE, optional=True, minValue=0.0))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("GMML file"),
                                                                "GMML (*.gmml);;XML (*.xml)"))
        self.addOutput(QgsProcessingOutputNumber(self.FRAMES, self.tr("Frames (nodes)")))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        pixel_size = self.optional_number(parameters, self.PIXEL_SIZE, context) or None
        result = self.run_backend("write_gmml", feedback, navigation=survey["navigation"], output=output,
                                  crs=survey["crs"], camera=survey["camera"], fov=survey["fov"],
                                  degrees=survey["degrees"], skip_bad_frames=survey["skip_bad_frames"],
                                  pixel_size=pixel_size, progress=feedback_progress(feedback),
                                  cancelled=feedback.isCanceled)
        if result["frames"] is not None:
            feedback.pushInfo(self.tr("gmml: {} nodes; mosaic {} x {} px, {:.6g} m").format(
                result["frames"], result["width"], result["height"], result["pixel_size"]))
        return {self.OUTPUT: output, self.FRAMES: result["frames"]}


class JoinNavigationAlgorithm(LsgisAlgorithm):
    """``lsgis:joinnavigation``: image poses interpolated from a navigation time series (``lsgis navjoin``)."""

    GROUP = "navigation"

    IMAGES, IMAGE_LIST, TIME_PATTERN, TIME_REGEX = "IMAGES", "IMAGE_LIST", "TIME_PATTERN", "TIME_REGEX"
    NAV_TIME_FORMAT, MAX_GAP, COLUMNS, OUTPUT, FRAMES = "NAV_TIME_FORMAT", "MAX_GAP", "COLUMNS", "OUTPUT", "FRAMES"

    def name(self):
        return "joinnavigation"

    def displayName(self):  # noqa: N802
        return self.tr("Join navigation to images")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Gives every image the pose of a navigation time series (CSV: time, x/y or lon/lat, "
                       "altitude, heading, pitch, roll) at the image's time, read from its name (ESC.960723_014628 "
                       "with the default pattern) or from an image list ('path [time]' per line). Writes the "
                       "navigation file the other lsgis algorithms read. A lon/lat series is projected to the CRS "
                       "given, or to the UTM zone of its median position when none is.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            self.NAV, self.tr("Navigation time series (CSV with a header)"), fileFilter=NAV_FILTER))
        self.addParameter(QgsProcessingParameterFile(
            self.IMAGES, self.tr("Folder of images (times from their names)"),
            behavior=compat.FILE_FOLDER, optional=True))
        self.addParameter(QgsProcessingParameterFile(
            self.IMAGE_LIST, self.tr("Or an image list file ('path [time]' per line)"), optional=True,
            fileFilter="Image list (*.txt *.csv *.lst);;All files (*.*)"))
        self.addParameter(QgsProcessingParameterString(
            self.TIME_PATTERN, self.tr("Time stamp in image names (strptime format)"),
            defaultValue="%y%m%d_%H%M%S"))
        self.addParameter(QgsProcessingParameterCrs(
            self.CRS, self.tr("CRS for a lon/lat series (empty: UTM zone of the median position)"), optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            self.MAX_GAP, self.tr("No interpolation across gaps in the series longer than, s"),
            compat.NUMBER_DOUBLE, defaultValue=5.0, minValue=0.001))
        self.addParameter(QgsProcessingParameterBoolean(
            self.DEGREES, self.tr("The series' heading, pitch, roll are degrees (default radians)"),
            defaultValue=False))
        advanced = [
            QgsProcessingParameterString(self.TIME_REGEX, self.tr("Regex finding the stamp in a name (its first "
                                                                  "group; empty: from the pattern)"), optional=True),
            QgsProcessingParameterString(self.NAV_TIME_FORMAT, self.tr("strptime format of the series' time column "
                                                                       "(empty: Unix seconds or ISO 8601)"),
                                         optional=True),
            QgsProcessingParameterString(self.COLUMNS, self.tr("Header names the aliases miss, e.g. "
                                                               "altitude=dvl_range, heading=hdg"), optional=True),
            QgsProcessingParameterBoolean(self.SKIP_BAD_FRAMES, self.tr("Leave out images with no pose instead "
                                                                        "of failing"), defaultValue=False)]
        for param in advanced:
            param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
            self.addParameter(param)
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("Navigation file"),
                                                                "Navigation (*.txt)"))
        self.addOutput(QgsProcessingOutputNumber(self.FRAMES, self.tr("Frames joined")))

    def checkParameterValues(self, parameters, context):  # noqa: N802
        ok, message = QgsProcessingAlgorithm.checkParameterValues(self, parameters, context)
        if not ok:
            return ok, message
        given = [name for name in (self.IMAGES, self.IMAGE_LIST) if parameters.get(name) not in (None, "")]
        if len(given) != 1:
            return False, self.tr("Give a folder of images or an image list file{}").format(
                ", not both" if given else "")
        return True, ""

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        images = (self.parameterAsFile(parameters, self.IMAGES, context) or
                  self.parameterAsFile(parameters, self.IMAGE_LIST, context))
        columns = {}
        for spec in (self.parameterAsString(parameters, self.COLUMNS, context) or "").replace(",", " ").split():
            quantity, sep, header = spec.partition("=")
            if not sep or not quantity.strip() or not header.strip():
                raise QgsProcessingException(self.tr("{}: expected QUANTITY=NAME, got {!r}").format(self.COLUMNS,
                                                                                                 spec))
            columns[quantity.strip().lower()] = header.strip()
        crs = self.parameterAsCrs(parameters, self.CRS, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        result = self.run_backend(
            "join_navigation", feedback, navigation=self.parameterAsFile(parameters, self.NAV, context),
            images=images, output=output, crs=crs_string(crs) if crs.isValid() else "auto",
            max_gap=self.parameterAsDouble(parameters, self.MAX_GAP, context),
            degrees=self.parameterAsBoolean(parameters, self.DEGREES, context),
            time_format=self.parameterAsString(parameters, self.TIME_PATTERN, context) or "%y%m%d_%H%M%S",
            time_regex=self.parameterAsString(parameters, self.TIME_REGEX, context) or None,
            nav_time_format=self.parameterAsString(parameters, self.NAV_TIME_FORMAT, context) or None,
            columns=columns, skip_bad_frames=self.parameterAsBoolean(parameters, self.SKIP_BAD_FRAMES, context),
            progress=feedback_progress(feedback), cancelled=feedback.isCanceled)
        feedback.pushInfo(self.tr("navigation: {} ({} frames, x/y in {})").format(
            output, result["frames"], result["crs"] or self.tr("the series' own x/y CRS")))
        return {self.OUTPUT: output, self.FRAMES: result["frames"]}


#: ``lsgis bathymetry --method`` choices; the first is lsgis's default.
BATHYMETRY_METHODS = ["linear", "cubic", "nearest"]


class BathymetryAlgorithm(LsgisAlgorithm):
    """``lsgis:bathymetry``: the seafloor elevation grid of the navigation's soundings (``lsgis bathymetry``)."""

    GROUP = "navigation"

    DEPTH_COLUMN, CELL, MAX_DISTANCE, SMOOTH, METHOD = "DEPTH_COLUMN", "CELL", "MAX_DISTANCE", "SMOOTH", "METHOD"
    OUTPUT, SOUNDINGS, ELEVATION_MIN, ELEVATION_MAX = "OUTPUT", "SOUNDINGS", "ELEVATION_MIN", "ELEVATION_MAX"
    NODATA_FRACTION = "NODATA_FRACTION"

    def name(self):
        return "bathymetry"

    def displayName(self):  # noqa: N802
        return self.tr("Seafloor from the navigation (bathymetry)")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Grids the seafloor elevation, -(depth + altitude), of every navigation row into a "
                       "Cloud-Optimized GeoTIFF: Float32, metres, positive up, the sea surface at 0, nodata "
                       "where no sounding is within the maximum distance. The navigation needs the vehicle's "
                       "depth (a 'depth' column, or its column number). With a camera file each sounding lies "
                       "where the camera's optical axis meets the seafloor; without one, under the "
                       "navigation's x, y. The grid is tagged as elevations, so Build navigation mosaic takes "
                       "it as a terrain model (DEM) as it is; QGIS can hillshade it.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            self.NAV, self.tr("Navigation file (image, x, y, altitude, heading, pitch, roll, depth)"),
            fileFilter=NAV_FILTER))
        self.addParameter(QgsProcessingParameterCrs(
            self.CRS, self.tr("CRS of the navigation's x, y (projected, metres)"), defaultValue="ProjectCrs"))
        self.addParameter(QgsProcessingParameterFile(
            self.CAMERA, self.tr("Camera file (JSON; empty: soundings under the navigation's x, y)"), optional=True,
            fileFilter="Camera (*.json)"))
        self.addParameter(QgsProcessingParameterNumber(
            self.DEPTH_COLUMN, self.tr("Depth column number, from 1 (empty: the header's 'depth')"),
            compat.NUMBER_INTEGER, optional=True, minValue=1))
        self.addParameter(QgsProcessingParameterNumber(self.CELL, self.tr("Grid cell, m"), compat.NUMBER_DOUBLE,
                                                       defaultValue=0.5, minValue=0.0))
        self.addParameter(QgsProcessingParameterNumber(
            self.MAX_DISTANCE, self.tr("Nodata farther than this from every sounding, m (empty: from the track's "
                                       "spacing)"), compat.NUMBER_DOUBLE, optional=True, minValue=0.0))
        self.addParameter(QgsProcessingParameterNumber(
            self.SMOOTH, self.tr("Gaussian smoothing, sigma in m (0: none)"), compat.NUMBER_DOUBLE,
            defaultValue=0.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterEnum(self.METHOD, self.tr("Interpolation between soundings"),
                                                     options=BATHYMETRY_METHODS, defaultValue=0))
        param = QgsProcessingParameterBoolean(self.DEGREES, self.tr("Navigation angles are degrees (default "
                                                                    "radians)"), defaultValue=False)
        param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
        self.addParameter(param)
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT, self.tr("Seafloor elevation")))
        for name, label in ((self.SOUNDINGS, "Soundings gridded"), (self.ELEVATION_MIN, "Lowest elevation, m"),
                            (self.ELEVATION_MAX, "Highest elevation, m"),
                            (self.NODATA_FRACTION, "Fraction of the grid that is nodata")):
            self.addOutput(QgsProcessingOutputNumber(name, self.tr(label)))

    def checkParameterValues(self, parameters, context):  # noqa: N802  (a camera is optional here, no fov)
        ok, message = QgsProcessingAlgorithm.checkParameterValues(self, parameters, context)
        if ok and not self.parameterAsCrs(parameters, self.CRS, context).isValid():
            return False, self.tr("Choose the CRS of the navigation")
        return ok, message

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        output = self.parameterAsOutputLayer(parameters, self.OUTPUT, context)
        if Path(output).suffix.lower() not in (".tif", ".tiff"):
            raise QgsProcessingException(self.tr("The elevation grid is a GeoTIFF: give a .tif file name"))
        depth_column = self.optional_number(parameters, self.DEPTH_COLUMN, context)
        result = self.run_backend(
            "bathymetry", feedback, navigation=self.parameterAsFile(parameters, self.NAV, context), output=output,
            crs=crs_string(self.parameterAsCrs(parameters, self.CRS, context)),
            cell=self.parameterAsDouble(parameters, self.CELL, context),
            camera=self.parameterAsFile(parameters, self.CAMERA, context) or None,
            degrees=self.parameterAsBoolean(parameters, self.DEGREES, context),
            depth_column=None if depth_column is None else int(depth_column),
            max_distance=self.optional_number(parameters, self.MAX_DISTANCE, context),
            smooth=self.parameterAsDouble(parameters, self.SMOOTH, context),
            method=BATHYMETRY_METHODS[self.parameterAsEnum(parameters, self.METHOD, context)],
            progress=feedback_progress(feedback), cancelled=feedback.isCanceled)
        feedback.pushInfo(self.tr("elevation: {} ({} soundings, {} x {} cells of {:g} m, {:.2f} to {:.2f} m, "
                                  "{:.1f}% nodata)").format(output, result["soundings"], result["width"],
                                                           result["height"], result["cell"], result["elevation_min"],
                                                           result["elevation_max"],
                                                           100 * result["nodata_fraction"]))
        return {self.OUTPUT: output, self.SOUNDINGS: result["soundings"], self.ELEVATION_MIN: result["elevation_min"],
                self.ELEVATION_MAX: result["elevation_max"], self.NODATA_FRACTION: result["nodata_fraction"]}


TOOLKIT_ALGORITHMS = (ExportAreaAlgorithm, SelectFramesAlgorithm, CompareMosaicsAlgorithm, WriteGmmlAlgorithm,
                      JoinNavigationAlgorithm, BathymetryAlgorithm)
