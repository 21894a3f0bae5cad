"""The alignment algorithms: optimise the navigation from frame registration, recover the heading.

Same glue as :mod:`.algorithms`: parameters to one backend operation (the
library in process, or the ``lsgis`` executable), lsgis's one-line errors as
:class:`QgsProcessingException`, Cancel leaving no output behind. Both write a
navigation file in the input's layout, which Build navigation mosaic reads.
"""

from __future__ import annotations

import os
from pathlib import Path

from qgis.core import (
    QgsProcessingOutputNumber,
    QgsProcessingOutputVectorLayer,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterEnum,
    QgsProcessingParameterFile,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterNumber,
)

from .. import compat
from ..styles import REPORT_STYLES, tag_footprints
from .algorithms import LsgisAlgorithm, feedback_progress
from .toolkit import StyleWith, load_on_completion

#: ``--detector`` choices (:data:`lsgis.align.registration.DETECTORS`).
DETECTORS = ["sift", "orb", "akaze"]
#: ``lsgis heading --fit`` choices (:data:`lsgis.align.heading.FITS`).
FITS = ["track", "seed"]
TEXT_FILTER = "Text (*.txt *.csv);;All files (*.*)"


def advanced(param):
    """``param`` flagged advanced (folded away in the dialog)."""
    param.setFlags(param.flags() | compat.PARAMETER_ADVANCED)
    return param


def tagging(style, survey):
    """``style``, then :func:`~..styles.tag_footprints` with ``survey``."""
    def apply(layer):
        style(layer)
        tag_footprints(layer, survey)
    return apply


class AlignmentAlgorithm(LsgisAlgorithm):
    """What the two share: the detector, the registration threads, the navigation output."""

    DETECTOR, WORKERS, OUTPUT = "DETECTOR", "WORKERS", "OUTPUT"

    def add_registration_parameters(self):
        self.addParameter(QgsProcessingParameterEnum(self.DETECTOR, self.tr("Features for registration"),
                                                     options=DETECTORS, defaultValue=0))
        self.addParameter(advanced(QgsProcessingParameterNumber(
            self.WORKERS, self.tr("Registration threads (0: all cores)"), compat.NUMBER_INTEGER,
            defaultValue=0, minValue=0)))

    def registration_inputs(self, parameters, context) -> dict:
        return {"detector": DETECTORS[self.parameterAsEnum(parameters, self.DETECTOR, context)],
                "workers": self.parameterAsInt(parameters, self.WORKERS, context) or os.cpu_count() or 1}


class OptimizeAlgorithm(AlignmentAlgorithm):
    """``lsgis:optimize``: the navigation globally aligned from registered frame pairs (``lsgis optimize``)."""

    GROUP = "navigation"

    FIXES, FIDUCIALS, FORCE, ROUNDS = "FIXES", "FIDUCIALS", "FORCE", "ROUNDS"
    NAV_SIGMA, HEADING_SIGMA = "NAV_SIGMA", "HEADING_SIGMA"
    ATTITUDE_SIGMA, ALTITUDE_SIGMA, MOTION_SIGMA = "ATTITUDE_SIGMA", "ALTITUDE_SIGMA", "MOTION_SIGMA"
    NAV_ONLY, FIX_RATIO_MAX = "NAV_ONLY", "FIX_RATIO_MAX"
    OUTPUT_REPORT = "OUTPUT_REPORT"
    TRIED, ACCEPTED, RMS_BEFORE, RMS_AFTER = "TRIED", "ACCEPTED", "RMS_BEFORE", "RMS_AFTER"
    #: The report's layers: their outputs, labels and geometry.
    REPORT_OUTPUTS = {"links": ("LINKS", "Report: matched pairs", compat.SOURCE_LINE),
                      "footprints": ("OPTIMISED_FOOTPRINTS", "Report: optimised footprints",
                                     compat.SOURCE_POLYGON),
                      "fixes": ("FIX_POINTS", "Report: fixes", compat.SOURCE_POINT),
                      "fiducials": ("FIDUCIAL_POINTS", "Report: fiducials", compat.SOURCE_POINT)}

    def name(self):
        return "optimize"

    def displayName(self):  # noqa: N802
        return self.tr("Optimise navigation (global alignment)")

    def shortHelpString(self):  # noqa: N802
        return self.tr("Registers the frames that overlap (consecutive frames, adjacent lines, crossovers), then "
                       "solves for every frame's pose from all the matches, the navigation and attitude readings "
                       "(weighted by their sigmas), and any position fixes ('image x y sigma_m' rows) or "
                       "fiducials ('landmark NAME x y sigma_m' and 'seen NAME image u v' rows), in rounds until no "
                       "new pair is found. Writes the optimised navigation in the input's layout: build the "
                       "aligned mosaic from it with Build navigation mosaic. The optional report GeoPackage "
                       "(matched pairs with their residuals before and after, the optimised footprints with how "
                       "far each frame moved and how it was linked, the fixes) is added to the project. Heading "
                       "sigma 0: the compass is not trusted at all. Consecutive frames are held to the "
                       "navigation's own step between them (its sigma 0: not at all), so a frame that registers "
                       "with nothing moves with its neighbours. The log ends with the consistency check: fixes "
                       "far from the solution, links it discounts, frames where a flat seafloor does not fit.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters(coverage=False)
        self.addParameter(QgsProcessingParameterFile(
            self.FIXES, self.tr("Position fixes (rows 'image x y sigma_m')"), optional=True, fileFilter=TEXT_FILTER))
        self.addParameter(QgsProcessingParameterFile(
            self.FIDUCIALS, self.tr("Fiducials (rows 'landmark NAME x y sigma_m', 'seen NAME image u v')"),
            optional=True, fileFilter=TEXT_FILTER))
        self.add_registration_parameters()
        double = compat.NUMBER_DOUBLE
        for name, label, default, minimum in (
                (self.NAV_SIGMA, "Navigation x/y sigma, m", 2.0, 0.001),
                (self.HEADING_SIGMA, "Heading sigma, degrees (0: do not trust the compass)", 5.0, 0.0),
                (self.ATTITUDE_SIGMA, "Pitch/roll sigma, degrees", 0.5, 0.001),
                (self.ALTITUDE_SIGMA, "Altitude sigma, m", 0.05, 0.001),
                (self.MOTION_SIGMA, "Navigation step sigma between consecutive frames, m (0: no relative-motion "
                                    "constraints)", 0.1, 0.0)):
            self.addParameter(advanced(QgsProcessingParameterNumber(name, self.tr(label), double,
                                                                    defaultValue=default, minValue=minimum)))
        self.addParameter(advanced(QgsProcessingParameterNumber(
            self.ROUNDS, self.tr("Rounds of overlap prediction, registration and solving, at most"),
            compat.NUMBER_INTEGER, defaultValue=4, minValue=1)))
        self.addParameter(advanced(QgsProcessingParameterBoolean(
            self.FORCE, self.tr("Write the result even if it fits worse than the navigation"), defaultValue=False)))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("Optimised navigation"),
                                                                "Navigation (*.txt)"))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_REPORT, self.tr("Report GeoPackage (links, footprints, fixes)"), "GeoPackage (*.gpkg)",
            optional=True, createByDefault=False))
        for name, label in ((self.TRIED, "Frame pairs registered"), (self.ACCEPTED, "Frame pairs accepted"),
                            (self.RMS_BEFORE, "Pair residual RMS before, m"),
                            (self.RMS_AFTER, "Pair residual RMS after, m"),
                            (self.NAV_ONLY, "Frames no registration reaches (navigation only)"),
                            (self.FIX_RATIO_MAX, "Worst fix after, in sigmas")):
            self.addOutput(QgsProcessingOutputNumber(name, self.tr(label)))
        for name, label, kind in self.REPORT_OUTPUTS.values():
            self.addOutput(QgsProcessingOutputVectorLayer(name, self.tr(label), kind))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        report = self.parameterAsFileOutput(parameters, self.OUTPUT_REPORT, context) or None
        heading_sigma = self.parameterAsDouble(parameters, self.HEADING_SIGMA, context)
        result = self.run_backend(
            "optimize", feedback, navigation=survey["navigation"], output=output, crs=survey["crs"],
            camera=survey["camera"], fov=survey["fov"], degrees=survey["degrees"],
            skip_bad_frames=survey["skip_bad_frames"],
            fixes=self.parameterAsFile(parameters, self.FIXES, context) or None,
            fiducials=self.parameterAsFile(parameters, self.FIDUCIALS, context) or None, report=report,
            nav_sigma=self.parameterAsDouble(parameters, self.NAV_SIGMA, context),
            heading_sigma=heading_sigma or None,
            attitude_sigma=self.parameterAsDouble(parameters, self.ATTITUDE_SIGMA, context),
            altitude_sigma=self.parameterAsDouble(parameters, self.ALTITUDE_SIGMA, context),
            motion_sigma=self.parameterAsDouble(parameters, self.MOTION_SIGMA, context) or None,
            rounds=self.parameterAsInt(parameters, self.ROUNDS, context),
            force=self.parameterAsBoolean(parameters, self.FORCE, context),
            **self.registration_inputs(parameters, context), progress=feedback_progress(feedback),
            cancelled=feedback.isCanceled)
        for line in result["summary"]:
            feedback.pushInfo(line)
        feedback.pushInfo(self.tr("navigation: {}").format(output))
        outputs = {self.OUTPUT: output, self.OUTPUT_REPORT: report, self.TRIED: result["tried"],
                   self.ACCEPTED: result["accepted"], self.RMS_BEFORE: result["rms_before"],
                   self.RMS_AFTER: result["rms_after"], self.NAV_ONLY: result.get("nav_only"),
                   self.FIX_RATIO_MAX: result.get("fix_ratio_max"),
                   **{o[0]: None for o in self.REPORT_OUTPUTS.values()}}
        # The optimised footprints know their survey (the optimised navigation): the map tool finds frames in them.
        tagged = dict(survey, navigation=output, pixel_size=None)
        for layer in result["report_layers"]:
            uri, name = f"{report}|layername={layer}", self.REPORT_OUTPUTS[layer][0]
            style = tagging(REPORT_STYLES[layer], tagged) if layer == "footprints" else REPORT_STYLES[layer]
            load_on_completion(context, uri, f"{Path(report).stem} {layer}", name, StyleWith(style), vector=True)
            outputs[name] = uri
        return outputs


class HeadingAlgorithm(AlignmentAlgorithm):
    """``lsgis:heading``: each frame's heading rebuilt from consecutive registrations and the track."""

    GROUP = "navigation"

    WINDOW, STEP, FIT, MAX_GAP, KEEP_UNRECOVERED = "WINDOW", "STEP", "FIT", "MAX_GAP", "KEEP_UNRECOVERED"
    FRAMES, RECOVERED, INTERPOLATED, UNRECOVERED = "FRAMES", "RECOVERED", "INTERPOLATED", "UNRECOVERED"

    def name(self):
        return "heading"

    def displayName(self):  # noqa: N802
        return self.tr("Recover heading")

    def shortHelpString(self):  # noqa: N802
        return self.tr("For a survey whose compass is missing or broken: registers consecutive frames, chains "
                       "them over sets of consecutive frames and rotates each set so that its image-derived "
                       "trajectory follows the navigation track; a frame's heading is its set's rotation plus "
                       "its own chained rotation. Positions, altitude, pitch and roll are used as recorded, the "
                       "heading column is ignored. Frames no registration ties to a set are interpolated from "
                       "their neighbours across short straight gaps, else the run fails (or, if so chosen, they "
                       "keep their recorded heading). Writes the navigation in the input's layout with the new "
                       "heading.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.add_survey_parameters(coverage=False, crs=False)
        self.addParameter(QgsProcessingParameterNumber(
            self.WINDOW, self.tr("Consecutive frames per set fitted to the track (empty: lsgis's default)"),
            compat.NUMBER_INTEGER, optional=True, minValue=2))
        self.add_registration_parameters()
        integer = compat.NUMBER_INTEGER
        self.addParameter(advanced(QgsProcessingParameterNumber(
            self.STEP, self.tr("A set starts every this many frames"), integer, defaultValue=1, minValue=1)))
        self.addParameter(advanced(QgsProcessingParameterEnum(
            self.FIT, self.tr("Fit each set over (track: all its frames; seed: its first three)"), options=FITS,
            defaultValue=0)))
        self.addParameter(advanced(QgsProcessingParameterNumber(
            self.MAX_GAP, self.tr("Interpolate frames without a registration across at most this many frames"),
            integer, defaultValue=5, minValue=0)))
        self.addParameter(advanced(QgsProcessingParameterBoolean(
            self.KEEP_UNRECOVERED, self.tr("Frames neither recovered nor interpolated keep their recorded heading "
                                           "(instead of failing)"), defaultValue=False)))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT, self.tr("Navigation with the new heading"),
                                                                "Navigation (*.txt)"))
        for name, label in ((self.FRAMES, "Frames"), (self.RECOVERED, "Frames recovered"),
                            (self.INTERPOLATED, "Frames interpolated"),
                            (self.UNRECOVERED, "Frames that kept their recorded heading")):
            self.addOutput(QgsProcessingOutputNumber(name, self.tr(label)))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        survey = self.survey_inputs(parameters, context)
        output = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        window = self.parameterAsInt(parameters, self.WINDOW, context) \
            if parameters.get(self.WINDOW) not in (None, "") else None
        result = self.run_backend(
            "heading", feedback, navigation=survey["navigation"], output=output, camera=survey["camera"],
            fov=survey["fov"], degrees=survey["degrees"], skip_bad_frames=survey["skip_bad_frames"], window=window,
            step=self.parameterAsInt(parameters, self.STEP, context),
            fit=FITS[self.parameterAsEnum(parameters, self.FIT, context)],
            max_gap=self.parameterAsInt(parameters, self.MAX_GAP, context),
            keep_unrecovered=self.parameterAsBoolean(parameters, self.KEEP_UNRECOVERED, context),
            **self.registration_inputs(parameters, context), progress=feedback_progress(feedback),
            cancelled=feedback.isCanceled)
        if result["registered"] is not None:
            feedback.pushInfo(self.tr("registered {} of {} consecutive pairs").format(result["registered"],
                                                                                     result["pairs"]))
        if result["residual_median"] is not None:
            feedback.pushInfo(self.tr("sets fitted to the track: residual median {:.2f} m, max {:.2f} m").format(
                result["residual_median"], result["residual_max"]))
        feedback.pushInfo(self.tr("heading recovered for {} of {} frames ({} interpolated from neighbours, {} kept "
                                  "as recorded) -> {}").format(result["recovered"], result["frames"],
                                                               result["interpolated"], result["unrecovered"], output))
        return {self.OUTPUT: output, self.FRAMES: result["frames"], self.RECOVERED: result["recovered"],
                self.INTERPOLATED: result["interpolated"], self.UNRECOVERED: result["unrecovered"]}


ALIGNMENT_ALGORITHMS = (OptimizeAlgorithm, HeadingAlgorithm)
