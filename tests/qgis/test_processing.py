"""The lsgis Processing provider in a real QGIS: processing.run on a synthetic survey, both backends."""

import json
import os
import stat
import sys
import time

import numpy as np
import processing
import pytest
from qgis.core import (
    QgsApplication,
    QgsFeature,
    QgsGeometry,
    QgsPointXY,
    QgsProcessingException,
    QgsProcessingFeedback,
    QgsProject,
    QgsRasterLayer,
    QgsVectorLayer,
)
from qgis.PyQt.QtCore import Qt

from qgis_plugin import compat
from qgis_plugin.backend import Backend, LsgisRunError, child_environment, make_backend

from ._fixtures import EXECUTABLE


def mosaic_params(survey, out, **extra):
    params = {"NAV": str(survey["navigation"]), "CAMERA": str(survey["camera"]), "CRS": "EPSG:32625",
              "BLEND": 0, "OUTPUT_MOSAIC": str(out / "mosaic.tif"), "OUTPUT_GPKG": str(out / "mosaic.gpkg")}
    params.update(extra)
    return params


def footprint_bounds(survey):
    """Bounds of all footprints, from lsgis itself (the reference the layers must match)."""
    from lsgis.workflows import survey_from_files

    _, s = survey_from_files(survey["navigation"], "EPSG:32625", survey["camera"])
    fp = s.footprints
    return fp[..., 0].min(), fp[..., 1].min(), fp[..., 0].max(), fp[..., 1].max()


class CancelAtFirstProgress(QgsProcessingFeedback):
    """Presses Cancel when lsgis first reports progress (from whichever thread reports it)."""

    def __init__(self):
        super().__init__()
        self.progressChanged.connect(lambda value: value > 0 and self.cancel(), Qt.ConnectionType.DirectConnection)


def test_plugin_registers_provider_and_algorithms(plugin):
    registry = QgsApplication.processingRegistry()
    assert registry.providerById("lsgis") is plugin.provider
    for name in ("buildmosaic", "footprints", "findframes"):
        assert registry.algorithmById(f"lsgis:{name}") is not None, name
    params = [p.name() for p in registry.algorithmById("lsgis:buildmosaic").parameterDefinitions()]
    for name in ("NAV", "CAMERA", "HFOV", "VFOV", "CRS", "PIXEL_SIZE", "BLEND", "NO_CORRECTION", "OUTPUT_MOSAIC",
                 "OUTPUT_GPKG"):
        assert name in params


def test_algorithms_are_grouped_in_the_toolbox(plugin):
    """Mosaic (build, footprints), Navigation (join, select, optimize, heading, bathymetry) and Toolkit (the rest)."""
    registry = QgsApplication.processingRegistry()
    groups = {a.name(): (a.groupId(), a.group()) for a in registry.providerById("lsgis").algorithms()}
    assert groups["buildmosaic"] == groups["footprints"] == ("mosaic", "Mosaic")
    assert {groups[n] for n in ("joinnavigation", "selectframes", "optimize", "heading", "bathymetry")} == {
        ("navigation", "Navigation")}
    assert {groups[n] for n in ("findframes", "exportarea", "comparemosaics", "writegmml")} == {("toolkit", "Toolkit")}
    assert len(groups) == 11


def test_a_bad_option_reads_as_the_commands_flag_in_both_modes(mode, survey, tmp_path):
    """The library names a parameter (`` `crs` ``); in-process and executable modes both say it as the command's
    flag, ``--crs``, with no backticks."""
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:footprints", {"NAV": str(survey["navigation"]), "CAMERA": str(survey["camera"]),
                                            "CRS": "EPSG:4326", "OUTPUT_GPKG": str(tmp_path / "f.gpkg")})
    message = str(err.value)
    assert "--crs: " in message and "is not projected" in message and "`" not in message, message


def test_buildmosaic_outputs_are_valid_layers(mode, survey, tmp_path):
    result = processing.run("lsgis:buildmosaic", mosaic_params(survey, tmp_path))
    xmin, ymin, xmax, ymax = footprint_bounds(survey)

    mosaic = QgsRasterLayer(result["OUTPUT_MOSAIC"], "mosaic", "gdal")
    assert mosaic.isValid()
    assert mosaic.crs().authid() == "EPSG:32625"
    # One grey band, and QGIS's GDAL provider exposes the COG's validity mask as a second, alpha band.
    assert mosaic.bandCount() == 2
    assert mosaic.dataProvider().colorInterpretation(1) == compat.RASTER_GRAY
    assert mosaic.dataProvider().colorInterpretation(2) == compat.RASTER_ALPHA
    e = mosaic.extent()
    # The grid covers every footprint and overhangs by less than one pixel (-tap snapping).
    px = mosaic.rasterUnitsPerPixelX()
    assert e.xMinimum() <= xmin < e.xMinimum() + px and e.xMaximum() - px < xmax <= e.xMaximum()
    assert e.yMinimum() <= ymin < e.yMinimum() + px and e.yMaximum() - px < ymax <= e.yMaximum()

    footprints = QgsVectorLayer(result["FOOTPRINTS"], "fp", "ogr")
    assert footprints.isValid() and footprints.featureCount() == 30
    assert footprints.crs().authid() == "EPSG:32625"
    assert {"image", "index", "x", "y"} <= set(footprints.fields().names())
    fe = footprints.extent()
    assert (fe.xMinimum(), fe.yMinimum(), fe.xMaximum(), fe.yMaximum()) == pytest.approx((xmin, ymin, xmax, ymax))
    track = QgsVectorLayer(result["TRACK"], "track", "ogr")
    assert track.isValid() and track.featureCount() >= 1
    coverage = QgsRasterLayer(result["COVERAGE"], "coverage", "gdal")
    assert coverage.isValid() and coverage.crs().authid() == "EPSG:32625"
    stats = coverage.dataProvider().bandStatistics(1)
    assert stats.maximumValue >= 2  # neighbouring frames overlap
    seamlines = QgsVectorLayer(result["SEAMLINES"], "seamlines", "ogr")
    assert seamlines.isValid() and seamlines.featureCount() == 30
    assert seamlines.crs().authid() == "EPSG:32625"
    assert {"image", "index", "area_m2"} <= set(seamlines.fields().names())
    # findframes says which frame the mosaic took a point from (near frame 11's nadir: frame 11)
    at = point_layer([(float(survey["pose"]["x"][11]) + 0.05, float(survey["pose"]["y"][11]) - 0.05)])
    rows = table_rows(processing.run("lsgis:findframes", {"GPKG": result["OUTPUT_GPKG"], "INPUT": at,
                                                          "OUTPUT": "TEMPORARY_OUTPUT"})["OUTPUT"])
    assert len(rows) >= 2 and [r["frame_index"] for r in rows if r["taken_from"]] == [11]


def test_buildmosaic_field_of_view_pixel_size_blend(mode, survey, tmp_path):
    from qgis_plugin.processing.algorithms import BLEND_MODES

    params = mosaic_params(survey, tmp_path, PIXEL_SIZE=0.05, BLEND=BLEND_MODES.index("mean"), HFOV=45.0,
                           VFOV=31.0, NO_CORRECTION=True)
    del params["CAMERA"]
    del params["OUTPUT_GPKG"]  # beside the mosaic
    result = processing.run("lsgis:buildmosaic", params)
    mosaic = QgsRasterLayer(result["OUTPUT_MOSAIC"], "mosaic", "gdal")
    assert mosaic.isValid()
    assert mosaic.rasterUnitsPerPixelX() == pytest.approx(0.05)
    assert result["OUTPUT_GPKG"] == str(tmp_path / "mosaic.gpkg")
    assert QgsVectorLayer(result["FOOTPRINTS"], "fp", "ogr").featureCount() == 30


def test_run_and_load_results_adds_styled_layers(plugin, survey, tmp_path):
    processing.runAndLoadResults("lsgis:buildmosaic", mosaic_params(survey, tmp_path))
    layers = {lyr.name(): lyr for lyr in QgsProject.instance().mapLayers().values()}
    assert len(layers) == 5, list(layers)
    seamlines = next(lyr for lyr in layers.values() if lyr.source().endswith("layername=seamlines"))
    assert seamlines.renderer().symbol().symbolLayer(0).brushStyle() == Qt.BrushStyle.NoBrush
    footprints = next(lyr for lyr in layers.values() if lyr.customProperty("lsgis/role") == "footprints")
    assert footprints.labelsEnabled() and footprints.labeling().settings().fieldName == "index"
    assert footprints.customProperty("lsgis/navigation") == str(survey["navigation"])
    coverage = next(lyr for lyr in layers.values() if lyr.source().endswith(":coverage"))
    assert coverage.renderer().type() == "singlebandpseudocolor"


def test_footprints_writes_no_mosaic(mode, survey, tmp_path):
    result = processing.run("lsgis:footprints", {"NAV": str(survey["navigation"]), "CAMERA": str(survey["camera"]),
                                                 "CRS": "EPSG:32625", "OUTPUT_GPKG": str(tmp_path / "fp.gpkg")})
    # The GeoPackage and its coverage as a COG beside it (for ArcGIS), no mosaic; QGIS 3.40's GDAL may
    # add its statistics (fp.gpkg.aux.xml).
    names = sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".aux.xml"))
    assert names == ["fp.coverage.tif", "fp.gpkg"]
    layer = QgsVectorLayer(result["FOOTPRINTS"], "fp", "ogr")
    assert layer.isValid() and layer.featureCount() == 30
    assert QgsRasterLayer(result["COVERAGE"], "c", "gdal").isValid()
    assert "SEAMLINES" not in result  # no mosaic, no seamlines


def qgis_statistics_maximum(path):
    """STATISTICS_MAXIMUM of band 1 in the ``.aux.xml`` QGIS's GDAL left beside ``path``, or None."""
    from lxml import etree

    aux = path.with_name(path.name + ".aux.xml")
    if not aux.exists():
        return None
    found = etree.parse(str(aux)).xpath('//PAMRasterBand[@band="1"]/Metadata/MDI[@key="STATISTICS_MAXIMUM"]/text()')
    return float(found[0]) if found else None


def test_coverage_legend_and_statistics_follow_a_rerun(mode, survey, tmp_path):
    """A re-run with other data: QGIS's legend and statistics show the new counts, not the old run's.

    QGIS 3.40's GDAL saves the statistics it computes when it opens the
    coverage to ``fp.gpkg.aux.xml`` (3.22's does not); replacing the output
    must remove that file, or QGIS shows the old maximum.
    """
    import rasterio

    from qgis_plugin.styles import coverage_maximum, style_coverage

    gpkg = tmp_path / "fp.gpkg"
    lines = survey["navigation"].read_text().splitlines()
    few = tmp_path / "few.txt"  # three frames of the first line: at most 3 see a cell
    folder = survey["navigation"].parent
    few.write_text("\n".join([lines[0]] + [f"{folder / r.split()[0]} {' '.join(r.split()[1:])}" for r in lines[1:4]])
                   + "\n")
    seen = []
    for nav in (survey["navigation"], few):
        processing.run("lsgis:footprints", {"NAV": str(nav), "CAMERA": str(survey["camera"]),
                                            "CRS": "EPSG:32625", "OUTPUT_GPKG": str(gpkg)})
        with rasterio.open(f"GPKG:{gpkg}:coverage") as src:
            truth = int(src.read(1).max())
        layer = QgsRasterLayer(f"GPKG:{gpkg}:coverage", "c", "gdal")
        assert coverage_maximum(layer) == truth
        style_coverage(layer)
        classes = len(layer.renderer().shader().rasterShaderFunction().colorRampItemList()) - 1  # minus "0"
        assert classes == min(truth, 10)
        del layer
        statistics = qgis_statistics_maximum(gpkg)
        assert statistics in (None, truth)  # None: QGIS 3.22 keeps none
        seen.append(truth)
    assert seen[1] < seen[0]  # the re-run really changed the data


def test_footprints_previews_20k_frames_quickly(plugin, tmp_path):
    """20 000 frames (empty image files: footprints never decode a frame) in well under a minute."""
    n, per_line = 20000, 200
    k = np.arange(n)
    line, pos = k // per_line, k % per_line
    x = 564300.0 + line * 1.6
    y = 4127100.0 + np.where(line % 2 == 0, pos, per_line - 1 - pos) * 1.0
    heading = np.where(line % 2 == 0, 0.0, np.pi)
    (tmp_path / "img").mkdir()
    rows = []
    for i in range(n):
        name = f"img/f{i:05d}.png"
        (tmp_path / name).touch()
        rows.append(f"{name} {x[i]:.3f} {y[i]:.3f} 4.0 {heading[i]:.6f} 0 0")
    (tmp_path / "nav.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "camera.json").write_text(json.dumps({"width": 192, "height": 128, "hfov_deg": 45, "vfov_deg": 31}))
    start = time.monotonic()
    result = processing.run("lsgis:footprints", {"NAV": str(tmp_path / "nav.txt"),
                                                 "CAMERA": str(tmp_path / "camera.json"), "CRS": "EPSG:32625",
                                                 "COVERAGE_CELL": 0.25, "OUTPUT_GPKG": str(tmp_path / "fp.gpkg")})
    elapsed = time.monotonic() - start
    assert QgsVectorLayer(result["FOOTPRINTS"], "fp", "ogr").featureCount() == n
    assert elapsed < 60, f"{elapsed:.1f} s"


def point_layer(points, crs="EPSG:32625"):
    layer = QgsVectorLayer(f"Point?crs={crs}", "points", "memory")
    features = []
    for x, y in points:
        f = QgsFeature()
        f.setGeometry(QgsGeometry.fromPointXY(QgsPointXY(x, y)))
        features.append(f)
    layer.dataProvider().addFeatures(features)
    return layer


def table_rows(output):
    """Rows of a Processing table output (a layer, or a layer id in the project)."""
    layer = output if isinstance(output, QgsVectorLayer) else QgsProject.instance().mapLayer(output)
    assert layer is not None and layer.isValid(), output
    return [dict(zip(layer.fields().names(), f.attributes())) for f in layer.getFeatures()]


@pytest.fixture
def survey_gpkg(survey, tmp_path, plugin):
    processing.run("lsgis:footprints", {"NAV": str(survey["navigation"]), "CAMERA": str(survey["camera"]),
                                        "CRS": "EPSG:32625", "OUTPUT_GPKG": str(tmp_path / "s.gpkg")})
    return tmp_path / "s.gpkg"


def test_findframes_points(mode, survey, survey_gpkg):
    import shapely

    from lsgis.products.query import find_frames

    cx, cy = float(survey["pose"]["x"][4]), float(survey["pose"]["y"][4])
    # The second point is in WGS 84, far away: transformed, and seen by no frame.
    layer = point_layer([(cx + 0.3, cy - 0.2)])
    far = point_layer([(0.0, 0.0)], "EPSG:4326")
    result = processing.run("lsgis:findframes", {"GPKG": str(survey_gpkg), "INPUT": layer,
                                                 "NAV": str(survey["navigation"]), "OUTPUT": "TEMPORARY_OUTPUT"})
    rows = table_rows(result["OUTPUT"])
    expected = find_frames(survey_gpkg, shapely.Point(cx + 0.3, cy - 0.2), base_dir=survey["dir"])
    assert [r["frame_index"] for r in rows] == [f["index"] for f in expected]
    assert rows[0]["frame_index"] == 4 and rows[0]["rank"] == 1
    assert [r["distance_m"] for r in rows] == sorted(r["distance_m"] for r in rows)
    assert all(os.path.isfile(r["path"]) for r in rows)
    assert not any(r["taken_from"] for r in rows)  # footprints alone: no seamlines, no answer
    result = processing.run("lsgis:findframes", {"GPKG": str(survey_gpkg), "INPUT": far, "OUTPUT": "TEMPORARY_OUTPUT"})
    assert table_rows(result["OUTPUT"]) == []


def test_findframes_extent(mode, survey, survey_gpkg):
    x, y = survey["pose"]["x"], survey["pose"]["y"]
    extent = f"{x.min() - 0.1},{x.min() + 0.1},{y.min() - 0.1},{y.min() + 0.1} [EPSG:32625]"
    result = processing.run("lsgis:findframes", {"GPKG": str(survey_gpkg), "EXTENT": extent, "LIMIT": 3,
                                                 "OUTPUT": "TEMPORARY_OUTPUT"})
    rows = table_rows(result["OUTPUT"])
    assert len(rows) == 3 and rows[0]["query_id"] == -1
    assert rows[0]["frame_index"] == 0


def test_findframes_needs_a_query(plugin, survey_gpkg):
    with pytest.raises(QgsProcessingException, match="point or polygon layer, or an extent"):
        processing.run("lsgis:findframes", {"GPKG": str(survey_gpkg), "OUTPUT": "TEMPORARY_OUTPUT"})


def test_bad_navigation_is_the_one_line_lsgis_message(mode, survey, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("images/frame_00000.png 564300 4127100 4.0 0 0 0\nimages/frame_00001.png 564300 north 4 0 0 0\n")
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:buildmosaic", mosaic_params(survey, tmp_path, NAV=str(bad)))
    message = str(err.value)
    assert message.startswith(f"{bad}, line 2, field 'y':"), message
    assert "\n" not in message and "Traceback" not in message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.txt"]


def test_camera_and_fov_together_is_refused(plugin, survey, tmp_path):
    with pytest.raises(QgsProcessingException, match="not both"):
        processing.run("lsgis:buildmosaic", mosaic_params(survey, tmp_path, HFOV=40, VFOV=30))


def test_cancel_leaves_no_file(mode, survey, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    params = mosaic_params(survey, out, PIXEL_SIZE=0.006)
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        processing.run("lsgis:buildmosaic", params, feedback=CancelAtFirstProgress())
    assert list(out.iterdir()) == []


# -- the executable backend itself -------------------------------------------------

#: What QGIS puts on its Python's PYTHONPATH (its own python folder).
QGIS_PYTHON = QgsApplication.pkgDataPath() + "/python"


def test_child_environment_drops_qgis_python_gdal_proj():
    env = child_environment({"PATH": "/bin", "PYTHONPATH": QGIS_PYTHON, "PYTHONHOME": "/x",
                             "GDAL_DATA": "/usr/share/gdal", "PROJ_DATA": "/usr/share/proj",
                             "PROJ_LIB": "/usr/share/proj", "HOME": "/root"})
    assert env == {"PATH": "/bin", "HOME": "/root"}


@pytest.fixture
def fake_lsgis(tmp_path):
    """An "lsgis" that records its environment and argv, reports progress, then fails like lsgis."""
    script = tmp_path / "fake-lsgis"
    script.write_text(f"""#!{sys.executable}
import json, os, sys
json.dump({{"env": dict(os.environ), "argv": sys.argv}}, open({str(tmp_path / 'seen.json')!r}, "w"))
sys.stderr.write(json.dumps({{"progress": 0.5, "message": "half"}}) + "\\n")
sys.stderr.write("lsgis: warning: something odd\\n")
sys.stderr.write("lsgis: error: nav.txt, line 3, field 'x': not a number\\n")
sys.exit(1)
""")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def test_executable_gets_clean_env_progress_and_one_line_error(fake_lsgis, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", QGIS_PYTHON)
    monkeypatch.setenv("PROJ_DATA", "/usr/share/proj")
    monkeypatch.setenv("GDAL_DATA", "/usr/share/gdal")
    logged, seen = [], []
    backend = Backend("executable", str(fake_lsgis), log=logged.append)
    with pytest.raises(LsgisRunError) as err:
        backend.footprints("nav.txt", tmp_path / "o.gpkg", "EPSG:32625", camera="c.json",
                           progress=lambda f, m: seen.append((f, m)))
    assert str(err.value) == "nav.txt, line 3, field 'x': not a number"
    assert seen == [(0.5, "half")]
    assert "lsgis: warning: something odd" in logged
    record = json.loads((tmp_path / "seen.json").read_text())
    assert not {"PYTHONPATH", "PROJ_DATA", "GDAL_DATA"} & set(record["env"])
    assert record["argv"][1:] == ["footprints", "nav.txt", "--crs", "EPSG:32625", "--camera", "c.json", "-o",
                                  str(tmp_path / "o.gpkg"), "--coverage-cell", "0.1", "--overwrite", "--json",
                                  "--progress", "json"]


def _script(path, body):
    path.write_text(f"#!{sys.executable}\nimport json, sys\n{body}")
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


def test_executable_error_comes_from_its_json_and_an_old_lsgis_is_named(tmp_path):
    json_error = _script(tmp_path / "new-lsgis", """
print(json.dumps({"error": {"message": "from the JSON", "type": "OptionError", "exit_code": 1,
                            "file": None, "line": None, "field": None}}))
sys.stderr.write("lsgis: error: from stderr\\n")
sys.exit(1)
""")
    with pytest.raises(LsgisRunError, match="^from the JSON$"):
        Backend("executable", str(json_error)).select_frames("nav.txt", tmp_path / "o.txt", 0.05)
    old = _script(tmp_path / "old-lsgis", """
sys.stderr.write("Usage: lsgis select [OPTIONS] NAVIGATION\\nError: No such option: --json\\n")
sys.exit(2)
""")
    with pytest.raises(LsgisRunError, match="older than this plugin"):
        Backend("executable", str(old)).select_frames("nav.txt", tmp_path / "o.txt", 0.05)


def test_both_modes_return_the_same_dict(survey, tmp_path):
    """Each operation is written once: the executable's --json and the library's to_dict() agree."""
    found = {mode: Backend(mode, EXECUTABLE).select_frames(survey["navigation"], tmp_path / f"{mode}.txt", 0.2,
                                                           camera=survey["camera"])
             for mode in ("library", "executable")}
    assert found["library"].pop("navigation") == str(tmp_path / "library.txt")
    assert found["executable"].pop("navigation") == str(tmp_path / "executable.txt")
    assert found["library"] == found["executable"] and 0 < found["library"]["selected"] < 30


def test_no_lsgis_anywhere_says_how_to_install(monkeypatch):
    monkeypatch.setattr("qgis_plugin.backend.library_available", lambda: False)
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(LsgisRunError, match="install it in QGIS's Python"):
        make_backend("auto", None)
    assert make_backend("auto", EXECUTABLE).mode == "executable"
    with pytest.raises(LsgisRunError, match="cannot be imported"):
        make_backend("library", EXECUTABLE)


def test_toolbox_style_background_runs(plugin, survey, tmp_path):
    """Twice in a row as the toolbox runs algorithms: a QgsProcessingAlgRunnerTask on a pooled QThread.

    The second in-process run on a reused QThread is the one pyproj >= 3.7 crashes on
    unless the backend gives lsgis a fresh Python thread.
    """
    from qgis.core import QgsProcessingAlgRunnerTask, QgsProcessingContext

    from qgis_plugin import settings

    from ._fixtures import wait_for

    settings.set_mode("library")
    try:
        for k in range(2):
            algorithm = QgsApplication.processingRegistry().createAlgorithmById("lsgis:buildmosaic")
            context, feedback = QgsProcessingContext(), QgsProcessingFeedback()
            context.setProject(QgsProject.instance())
            out = tmp_path / f"run{k}"
            task = QgsProcessingAlgRunnerTask(algorithm, mosaic_params(survey, out), context, feedback)
            outcome = []
            task.executed.connect(lambda ok, results: outcome.append((ok, results)))
            QgsApplication.taskManager().addTask(task)
            wait_for(lambda: outcome)
            ok, results = outcome[0]
            assert ok, k
            assert QgsRasterLayer(results["OUTPUT_MOSAIC"], "m", "gdal").isValid()
    finally:
        settings.set_mode("auto")


def test_graphical_modeler_chain(mode, survey):
    """A model as the graphical modeler builds it: footprints -> its GeoPackage -> findframes."""
    from qgis.core import (
        QgsProcessingModelAlgorithm,
        QgsProcessingModelChildAlgorithm,
        QgsProcessingModelOutput,
        QgsProcessingModelParameter,
        QgsProcessingParameterFile,
    )
    from qgis.core import QgsProcessingModelChildParameterSource as Source

    model = QgsProcessingModelAlgorithm("frames near the start", "lsgis tests")
    model.addModelParameter(QgsProcessingParameterFile("nav", "Navigation"), QgsProcessingModelParameter("nav"))
    footprints = QgsProcessingModelChildAlgorithm("lsgis:footprints")
    footprints.setChildId("fp")
    footprints.addParameterSources("NAV", [Source.fromModelParameter("nav")])
    footprints.addParameterSources("CAMERA", [Source.fromStaticValue(str(survey["camera"]))])
    footprints.addParameterSources("CRS", [Source.fromStaticValue("EPSG:32625")])
    # What the modeler's widgets fill in from the parameters' defaults.
    for name, value in (("DEGREES", False), ("SKIP_BAD_FRAMES", False), ("COVERAGE_CELL", 0.1), ("DEM_BAND", 1),
                        ("DEM_VALUES", 0), ("ALTIMETER", 0), ("ALTITUDE_SMOOTHING", 0.0)):
        footprints.addParameterSources(name, [Source.fromStaticValue(value)])
    model.addChildAlgorithm(footprints)
    find = QgsProcessingModelChildAlgorithm("lsgis:findframes")
    find.setChildId("ff")
    find.addParameterSources("GPKG", [Source.fromChildOutput("fp", "OUTPUT_GPKG")])
    x0, y0 = float(survey["pose"]["x"][0]), float(survey["pose"]["y"][0])
    find.addParameterSources("EXTENT", [Source.fromStaticValue(f"{x0 - 0.1},{x0 + 0.1},{y0 - 0.1},{y0 + 0.1} "
                                                               "[EPSG:32625]")])
    find.addParameterSources("NAV", [Source.fromModelParameter("nav")])
    find.addParameterSources("LIMIT", [Source.fromStaticValue(0)])
    output = QgsProcessingModelOutput("frames", "Frames")
    output.setChildOutputName("OUTPUT")
    find.setModelOutputs({"frames": output})
    model.addChildAlgorithm(find)
    model.updateDestinationParameters()
    assert model.validate()[0], model.validate()[1]
    # The names QGIS gives the model's output: "ff:frames" on 3.22, "frames" on 3.40.
    destination = next(d.name() for d in model.destinationParameterDefinitions() if d.name().endswith("frames"))
    output_name = next(o.name() for o in model.outputDefinitions() if o.name().endswith("frames"))
    result = processing.run(model, {"nav": str(survey["navigation"]), destination: "TEMPORARY_OUTPUT"})
    rows = table_rows(result[output_name])
    assert rows and rows[0]["frame_index"] == 0 and os.path.isfile(rows[0]["path"])


def test_buildmosaic_defaults_to_multiband_with_the_lamp_correction(plugin):
    alg = QgsApplication.processingRegistry().algorithmById("lsgis:buildmosaic")
    blend = alg.parameterDefinition("BLEND")
    assert blend.options()[blend.defaultValue()] == "multiband"
    assert set(blend.options()) == {"multiband", "nadir", "last", "first", "mean"}
    assert alg.parameterDefinition("NO_CORRECTION").defaultValue() is False
