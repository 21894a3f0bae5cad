"""Terrain models in QGIS: Build mosaic and Footprints over a DEM, and the bathymetry algorithm, both backends.

The truth is the synthetic survey's own: footprints are where the renderer's
camera rays meet its terrain (``lsgis.testing.synth.frame_rays`` and the scene's
ray casting, not lsgis's geometry), and the seafloor's elevation is the scene's
height field in the sea-surface datum.
"""

import json
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import processing
import pytest
import rasterio
import rasterio.features
import shapely
import shapely.geometry
from qgis.core import (
    QgsApplication,
    QgsCoordinateReferenceSystem,
    QgsHillshadeRenderer,
    QgsPointXY,
    QgsProcessingException,
    QgsProcessingParameterRasterLayer,
    QgsProject,
    QgsRasterLayer,
    QgsVectorLayer,
)
from qgis.PyQt.QtGui import QColor

from lsgis.io.dem import DemSource
from lsgis.testing.synth import SynthOptions, frame_rays
from lsgis.workflows import frame_geotiffs
from qgis_plugin import compat
from qgis_plugin.backend import DEM_KEYS, Backend, child_environment
from qgis_plugin.styles import DEM_DEFAULTS, survey_of, tag_footprints

from ._fixtures import EXECUTABLE, RELIEF

OPTIONS = SynthOptions(**RELIEF)
#: The nadir ground sampling distance at the survey's 3 m, m (about 2.6 cm).
GSD = RELIEF["altitude"] / OPTIONS.camera().fx


@pytest.fixture(scope="module")
def truth(relief_survey):
    """Each frame's true footprint: 100 rays a side of the image border cast onto the renderer's terrain."""
    camera, pose, scene = OPTIONS.camera(), relief_survey["pose"], relief_survey["scene"]
    n, w, h = 100, camera.width, camera.height
    s = np.arange(n) / n
    u = np.concatenate([s * w, np.full(n, w), w - s * w, np.zeros(n)])
    v = np.concatenate([np.zeros(n), s * h, np.full(n, h), h - s * h])
    xn, yn = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
    polygons = []
    for k in range(len(pose["x"])):
        centre, rays, _, _ = frame_rays(OPTIONS, camera, pose, k, xn, yn)
        polygons.append(shapely.Polygon(centre[:2] + scene.intersect(centre, rays)[:, None] * rays[:, :2]))
    return polygons


@pytest.fixture(scope="module")
def no_depth(relief_survey, tmp_path_factory):
    """The relief survey's navigation without its Depth column: the altitude alone places the camera."""
    folder = relief_survey["navigation"].parent
    header, *rows = relief_survey["navigation"].read_text().splitlines()
    assert header.split()[-1] == "Depth"
    nav = tmp_path_factory.mktemp("no_depth") / "navigation.txt"
    nav.write_text("\n".join([" ".join(header.split()[:-1])] +
                             [" ".join([str(folder / r.split()[0]), *r.split()[1:-1]]) for r in rows]) + "\n")
    return nav


def survey_params(relief_survey, **extra):
    return {"NAV": str(relief_survey["navigation"]), "CAMERA": str(relief_survey["camera"]), "CRS": "EPSG:32625",
            **extra}


def footprint_errors(uri, truth):
    """Hausdorff distance of each frame's footprint (the layer at ``uri``) from its truth, m; the vertex counts."""
    layer = QgsVectorLayer(uri, "fp", "ogr")
    assert layer.isValid() and layer.featureCount() == len(truth)
    errors, vertices = np.full(len(truth), np.nan), set()
    for f in layer.getFeatures():
        polygon = shapely.from_wkt(f.geometry().asWkt(17))
        errors[f["index"]] = shapely.hausdorff_distance(polygon, truth[f["index"]])
        vertices.add(shapely.get_num_coordinates(polygon))
    assert np.isfinite(errors).all()
    return errors, vertices


def assert_one_line(message):
    assert "\n" not in message and "Traceback" not in message and "`" not in message, message


# -- the parameters --------------------------------------------------------------


def test_the_terrain_model_parameters(plugin):
    registry = QgsApplication.processingRegistry()
    for name in ("buildmosaic", "footprints"):
        alg = registry.algorithmById(f"lsgis:{name}")
        dem = alg.parameterDefinition("DEM")
        assert isinstance(dem, QgsProcessingParameterRasterLayer)
        assert dem.flags() & compat.PARAMETER_OPTIONAL and not dem.flags() & compat.PARAMETER_ADVANCED
        assert alg.parameterDefinition("DEM_BAND").defaultValue() == 1
        values = alg.parameterDefinition("DEM_VALUES")
        assert values.options() == ["from the file's tag", "elevations, positive up", "depths, positive down"]
        assert values.defaultValue() == 0
        altimeter = alg.parameterDefinition("ALTIMETER")
        assert altimeter.options() == ["dvl", "vertical"] and altimeter.defaultValue() == 0
        assert alg.parameterDefinition("ALTITUDE_SMOOTHING").defaultValue() == 0
        for advanced in ("DEM_BAND", "DEM_VALUES", "ALTIMETER", "ALTITUDE_SMOOTHING"):
            assert alg.parameterDefinition(advanced).flags() & compat.PARAMETER_ADVANCED, (name, advanced)


def test_the_bathymetry_algorithm_parameters(plugin):
    alg = QgsApplication.processingRegistry().algorithmById("lsgis:bathymetry")
    assert alg.displayName() == "Seafloor from the navigation (bathymetry)"
    assert (alg.groupId(), alg.group()) == ("navigation", "Navigation") and alg.shortHelpString()
    assert [p.name() for p in alg.parameterDefinitions()] == ["NAV", "CRS", "CAMERA", "DEPTH_COLUMN", "CELL",
                                                              "MAX_DISTANCE", "SMOOTH", "METHOD", "DEGREES",
                                                              "OUTPUT"]
    for name in ("CAMERA", "DEPTH_COLUMN", "MAX_DISTANCE"):
        assert alg.parameterDefinition(name).flags() & compat.PARAMETER_OPTIONAL, name
    assert alg.parameterDefinition("CELL").defaultValue() == 0.5
    assert alg.parameterDefinition("SMOOTH").defaultValue() == 0
    method = alg.parameterDefinition("METHOD")
    assert method.options() == ["linear", "cubic", "nearest"] and method.defaultValue() == 0
    assert {"OUTPUT", "SOUNDINGS", "ELEVATION_MIN", "ELEVATION_MAX", "NODATA_FRACTION"} <= \
        {o.name() for o in alg.outputDefinitions()}


# -- Build mosaic and Footprints over a DEM --------------------------------------


def test_buildmosaic_over_a_dem_end_to_end(mode, relief_survey, truth, tmp_path):
    """The DEM as a project layer: the footprints are the rays' hits on the terrain, to within a pixel; the
    flat seafloor's are off by ten times more."""
    dem = QgsRasterLayer(str(relief_survey["dem"]), "dem", "gdal")
    QgsProject.instance().addMapLayer(dem)
    result = processing.run("lsgis:buildmosaic", survey_params(
        relief_survey, DEM=dem.id(), OUTPUT_MOSAIC=str(tmp_path / "mosaic.tif"),
        OUTPUT_GPKG=str(tmp_path / "mosaic.gpkg")))
    mosaic = QgsRasterLayer(result["OUTPUT_MOSAIC"], "mosaic", "gdal")
    assert mosaic.isValid() and mosaic.crs().authid() == "EPSG:32625"
    assert QgsVectorLayer(result["SEAMLINES"], "seamlines", "ogr").featureCount() == 12
    errors, vertices = footprint_errors(result["FOOTPRINTS"], truth)
    assert vertices == {33}  # 32 border rays' hits, closed: projected onto the terrain
    assert errors.max() < GSD, errors
    # The footprints fit in the mosaic.
    e, fp = mosaic.extent(), QgsVectorLayer(result["FOOTPRINTS"], "fp", "ogr").extent()
    assert e.contains(fp)

    flat = processing.run("lsgis:footprints", survey_params(relief_survey, OUTPUT_GPKG=str(tmp_path / "flat.gpkg")))
    flat_errors, flat_vertices = footprint_errors(flat["FOOTPRINTS"], truth)
    assert flat_vertices == {5}
    assert flat_errors.max() > 10 * errors.max(), (flat_errors.max(), errors.max())


def test_the_dem_options_reach_lsgis(mode, relief_survey, no_depth, truth, tmp_path):
    """Without a depth column the altimeter places the camera: the survey's (vertical) fits the truth, the
    DVL's model and a smoothed altitude do not; a missing band and depths read as elevations are lsgis's errors."""
    dem = str(relief_survey["dem"])

    def footprints(name, **extra):
        result = processing.run("lsgis:footprints", survey_params(
            relief_survey, NAV=str(no_depth), DEM=dem, OUTPUT_GPKG=str(tmp_path / f"{name}.gpkg"), **extra))
        return footprint_errors(result["FOOTPRINTS"], truth)[0]

    vertical = footprints("vertical", ALTIMETER=1)
    assert vertical.max() < GSD, vertical
    assert footprints("dvl", ALTIMETER=0).max() > 3 * vertical.max()
    assert footprints("smoothed", ALTIMETER=1, ALTITUDE_SMOOTHING=2.0).max() > 3 * vertical.max()
    assert footprints("elevations", ALTIMETER=1, DEM_VALUES=1).max() == pytest.approx(vertical.max(), abs=1e-9)

    with pytest.raises(QgsProcessingException) as err:
        footprints("band", DEM_BAND=2)
    assert str(err.value) == f"--dem-band: 2 is not a band of {dem} (it has 1)"
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:footprints", survey_params(relief_survey, DEM=dem, DEM_VALUES=2,
                                                         OUTPUT_GPKG=str(tmp_path / "depths.gpkg")))
    message = str(err.value)
    assert message.startswith(f"{relief_survey['navigation']}, line 2, field 'depth': ") and \
        "under the seafloor of the terrain model" in message, message
    assert_one_line(message)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".aux.xml")) == [
        "dvl.coverage.tif", "dvl.gpkg", "elevations.coverage.tif", "elevations.gpkg", "smoothed.coverage.tif",
        "smoothed.gpkg", "vertical.coverage.tif", "vertical.gpkg"]


def test_a_bad_dem_is_the_one_line_lsgis_message(mode, relief_survey, tmp_path):
    """A text file as the DEM: lsgis, not QGIS, says what is wrong with it; nothing is written."""
    bad = tmp_path / "dem.tif"
    bad.write_text("not a raster\n")
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:buildmosaic", survey_params(relief_survey, DEM=str(bad),
                                                          OUTPUT_MOSAIC=str(tmp_path / "mosaic.tif")))
    message = str(err.value)
    assert message.startswith(f"{bad}: not a raster GDAL can read"), message
    assert_one_line(message)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dem.tif"]


def test_both_modes_project_alike(relief_survey, no_depth, tmp_path):
    """Every DEM option given, off its default: the executable's flags and the library's DemSource agree."""
    options = dict(dem=relief_survey["dem"], dem_band=1, dem_depth_positive=False, altimeter="vertical",
                   altitude_smoothing=1.5)
    rings = {}
    for mode in ("library", "executable"):
        gpkg = tmp_path / f"{mode}.gpkg"
        assert Backend(mode, EXECUTABLE).footprints(no_depth, gpkg, "EPSG:32625", camera=relief_survey["camera"],
                                                    **options) == {"gpkg": str(gpkg)}
        layer = QgsVectorLayer(f"{gpkg}|layername=footprints", "fp", "ogr")
        rings[mode] = {f["index"]: f.geometry().asWkt(6) for f in layer.getFeatures()}
    assert len(rings["library"]) == 12 and rings["library"] == rings["executable"]
    default = tmp_path / "default.gpkg"
    Backend("library").footprints(no_depth, default, "EPSG:32625", camera=relief_survey["camera"],
                                  dem=relief_survey["dem"])
    layer = QgsVectorLayer(f"{default}|layername=footprints", "fp", "ogr")
    assert {f["index"]: f.geometry().asWkt(6) for f in layer.getFeatures()} != rings["library"]


# -- lsgis:bathymetry ------------------------------------------------------------


def grid_values(layer):
    """The layer's band 1 as an array (NaN: nodata), read through QGIS."""
    provider = layer.dataProvider()
    block = provider.block(1, layer.extent(), layer.width(), layer.height())
    return np.array([[np.nan if block.isNoData(r, c) else block.value(r, c) for c in range(layer.width())]
                     for r in range(layer.height())])


def test_bathymetry_end_to_end(mode, relief_survey, tmp_path):
    """The grid QGIS opens is the seafloor: within a few cm of the true terrain where the flat plane through the
    soundings is off by about 30 cm; it loads, and hillshades into more than flat shading."""
    out = tmp_path / "seafloor.tif"
    result = processing.runAndLoadResults("lsgis:bathymetry", {"NAV": str(relief_survey["navigation"]),
                                                               "CRS": "EPSG:32625", "OUTPUT": str(out)})
    assert result["OUTPUT"] == str(out) and result["SOUNDINGS"] == 12
    [layer] = QgsProject.instance().mapLayers().values()
    assert layer.isValid() and layer.source() == str(out) and layer.crs().authid() == "EPSG:32625"
    assert layer.rasterUnitsPerPixelX() == pytest.approx(0.5) and layer.rasterUnitsPerPixelY() == pytest.approx(0.5)

    # Each navigation row's sounding, -(depth + altitude), from the file's own columns.
    rows = [r.split() for r in relief_survey["navigation"].read_text().splitlines()[1:]]
    soundings = -np.array([float(r[3]) + float(r[7]) for r in rows])
    z = grid_values(layer)
    assert np.isfinite(z).all()
    # Linear interpolation stays within the soundings' range, and the outputs are the grid's.
    assert soundings.min() - 1e-4 <= np.nanmin(z) and np.nanmax(z) <= soundings.max() + 1e-4
    assert (result["ELEVATION_MIN"], result["ELEVATION_MAX"]) == pytest.approx((z.min(), z.max()), abs=1e-4)
    assert result["NODATA_FRACTION"] == 0
    # Against the renderer's terrain at the cell centres (the mean plane is 1700 m under the sea surface).
    e = layer.extent()
    cx = e.xMinimum() + 0.5 * (np.arange(layer.width()) + 0.5)
    cy = e.yMaximum() - 0.5 * (np.arange(layer.height()) + 0.5)
    gx, gy = np.meshgrid(cx, cy)
    terrain = relief_survey["scene"].height(gx, gy) - OPTIONS.seafloor_depth
    error = np.median(np.abs(z - terrain))
    flat = np.median(np.abs(terrain - soundings.mean()))
    assert error < 0.1 and flat > 3 * error, (error, flat)

    renderer = QgsHillshadeRenderer(layer.dataProvider(), 1, 315.0, 45.0)
    layer.setRenderer(renderer)
    block = renderer.block(1, e, layer.width(), layer.height())
    shades = {QColor.fromRgba(block.color(r, c)).red() for r in range(layer.height()) for c in range(layer.width())}
    assert len(shades) > 10, shades


def test_bathymetry_without_a_depth_names_the_flag(mode, survey, tmp_path):
    """The 30-frame survey has no depth column: lsgis says so, naming --depth-column, and writes nothing."""
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:bathymetry", {"NAV": str(survey["navigation"]), "CRS": "EPSG:32625",
                                            "OUTPUT": str(tmp_path / "seafloor.tif")})
    message = str(err.value)
    assert message.startswith(f"{survey['navigation']}") and "no vehicle depth" in message and \
        "--depth-column" in message, message
    assert_one_line(message)
    assert list(tmp_path.iterdir()) == []


def test_both_modes_give_the_same_bathymetry(relief_survey, tmp_path):
    """Every option given, off its default: the executable's --json and the library's to_dict() agree."""
    found = {}
    for mode in ("library", "executable"):
        out = tmp_path / f"{mode}.tif"
        found[mode] = Backend(mode, EXECUTABLE).bathymetry(
            relief_survey["navigation"], out, "EPSG:32625", cell=0.25, camera=relief_survey["camera"],
            depth_column=8, max_distance=4.0, smooth=0.3, method="cubic")
        assert found[mode].pop("output") == str(out) and out.is_file()
    assert found["library"] == found["executable"]
    assert (found["library"]["cell"], found["library"]["method"], found["library"]["max_distance"],
            found["library"]["smooth"]) == (0.25, "cubic", 4.0, 0.3)
    assert found["library"]["soundings"] == 12 and len(found["library"]["bounds"]) == 4


def test_the_executable_gets_the_dem_flags(tmp_path):
    """What the Processing parameters become on the command line (an "lsgis" that records its argv)."""
    script = tmp_path / "fake-lsgis"
    script.write_text(f"#!{sys.executable}\nimport json, sys\njson.dump(sys.argv, open({str(tmp_path / 'argv.json')!r},"
                      " 'w'))\nprint(json.dumps({'mosaic': 'm.tif', 'gpkg': 'm.gpkg', 'pixel_size': 0.01}))\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    backend = Backend("executable", str(script))
    for depth_positive, flag in ((True, ["--dem-depth-positive"]), (False, ["--dem-elevation"]), (None, [])):
        backend.build_mosaic("nav.txt", tmp_path / "m.tif", tmp_path / "m.gpkg", "EPSG:32625", camera="c.json",
                             dem="dem.tif", dem_band=2, dem_depth_positive=depth_positive, altimeter="vertical",
                             altitude_smoothing=1.5)
        argv = json.loads((tmp_path / "argv.json").read_text())
        at = argv.index("--dem")
        assert argv[at:at + 8 + len(flag)] == ["--dem", "dem.tif", "--dem-band", "2", "--altimeter", "vertical",
                                               "--altitude-smoothing", "1.5", *flag], argv
    backend.build_mosaic("nav.txt", tmp_path / "m.tif", tmp_path / "m.gpkg", "EPSG:32625", camera="c.json")
    argv = json.loads((tmp_path / "argv.json").read_text())
    assert not {"--dem", "--dem-band", "--altimeter", "--altitude-smoothing"} & set(argv), argv


# -- Identify source frames over a DEM -------------------------------------------

#: A frame of the relief survey over the steepest terrain: its flat-seafloor GeoTIFF's outline is off the true
#: footprint by about 29 cm, the DEM's by about 2 cm (at a 2.6 cm pixel; some frames lie on flat ground).
FRAME = 9


def read_geotiff(path):
    """``(pixels, mask, transform, crs)`` of a frame GeoTIFF."""
    with rasterio.open(path) as src:
        return src.read(), src.read_masks(1), src.transform, src.crs


def same_geotiff(a, b) -> bool:
    """Whether two frame GeoTIFFs are the same grid, pixels and mask."""
    (pa, ma, ta, ca), (pb, mb, tb, cb) = read_geotiff(a), read_geotiff(b)
    return (ta, ca, pa.shape) == (tb, cb, pb.shape) and np.array_equal(pa, pb) and np.array_equal(ma, mb)


def assert_same_geotiff(a, b):
    assert same_geotiff(a, b), (a, b)
    assert (read_geotiff(a)[1] > 0).sum() > 1000  # a frame, not an empty tile


def mask_error(path, polygon):
    """Hausdorff distance of a frame GeoTIFF's valid pixels (as their squares' union) from ``polygon``, m."""
    _, mask, transform, _ = read_geotiff(path)
    valid = mask > 0
    cells = [shapely.geometry.shape(g) for g, _ in rasterio.features.shapes(valid.astype(np.uint8), mask=valid,
                                                                           transform=transform)]
    return shapely.hausdorff_distance(shapely.union_all(cells), polygon)


def lsgis_frames(gpkg, index, navigation, camera, out_dir, pixel_size, *extra):
    """``lsgis frames GPKG --index I --frames-dir OUT ...`` run as the executable; the GeoTIFF it wrote."""
    done = subprocess.run([EXECUTABLE, "frames", str(gpkg), "--index", str(index), "--frames-dir", str(out_dir),
                           "--navigation", str(navigation), "--camera", str(camera), "--crs", "EPSG:32625",
                           "--pixel-size", repr(float(pixel_size)), *extra, "--json"],
                          capture_output=True, text=True, check=True, env=child_environment())
    [frame] = json.loads(done.stdout)["frames"]
    return frame["geotiff"]


def test_the_terrain_model_is_remembered_on_the_footprints(plugin):
    """What tag_footprints stores, survey_of reads back: the three DEM value choices, and no DEM at all."""
    assert tuple(DEM_DEFAULTS) == DEM_KEYS  # one entry per backend keyword
    layer = QgsVectorLayer("Polygon?crs=EPSG:32625", "fp", "memory")
    base = dict(navigation="/d/nav.txt", camera="/d/cam.json", fov=None, crs="EPSG:32625", degrees=False,
                pixel_size=0.02)
    for depth_positive in (None, True, False):
        dem = dict(dem="/d/dem.tif", dem_band=2, dem_depth_positive=depth_positive, altimeter="vertical",
                   altitude_smoothing=1.5)
        tag_footprints(layer, {**base, **dem})
        assert survey_of(layer) == {**base, **dem}
    tag_footprints(layer, base)  # a flat-seafloor run, or a layer tagged before DEMs were kept
    assert survey_of(layer) == {**base, **DEM_DEFAULTS}
    for key in DEM_KEYS:  # as an older project has it: none of the DEM properties
        layer.removeCustomProperty(f"lsgis/{key}")
    assert survey_of(layer) == {**base, **DEM_DEFAULTS}


def test_identify_adds_the_frame_on_the_dem(mode, plugin, relief_survey, truth, qgis_canvas, tmp_path):
    """A mosaic built on a DEM: the frame the map tool adds is the one ``lsgis frames --dem`` writes, pixel for
    pixel, and its outline is the frame's true footprint to within a pixel or two; the flat seafloor's is not."""
    dem = QgsRasterLayer(str(relief_survey["dem"]), "dem", "gdal")
    QgsProject.instance().addMapLayer(dem)
    processing.runAndLoadResults("lsgis:buildmosaic", survey_params(
        relief_survey, DEM=dem.id(), DEM_VALUES=1, OUTPUT_MOSAIC=str(tmp_path / "mosaic.tif"),
        OUTPUT_GPKG=str(tmp_path / "mosaic.gpkg")))
    footprints = next(lyr for lyr in QgsProject.instance().mapLayers().values()
                      if lyr.customProperty("lsgis/role") == "footprints")
    survey = survey_of(footprints)
    assert (survey["dem"], survey["dem_band"], survey["dem_depth_positive"], survey["altimeter"],
            survey["altitude_smoothing"]) == (str(relief_survey["dem"]), 1, False, "dvl", 0.0)

    qgis_canvas.setDestinationCrs(QgsCoordinateReferenceSystem("EPSG:32625"))
    x, y = float(relief_survey["pose"]["x"][FRAME]), float(relief_survey["pose"]["y"][FRAME])
    frames = plugin.tool.identify(QgsPointXY(x, y))
    assert frames and frames[0]["index"] == FRAME
    raster = plugin.tool.add_frame(frames[0])
    assert raster is not None and raster.isValid()
    added = raster.source()
    assert Path(added) == tmp_path / "mosaic_frames" / (Path(frames[0]["image"]).stem + ".tif")

    given = (tmp_path / "mosaic.gpkg", FRAME, relief_survey["navigation"], relief_survey["camera"])
    on_dem = lsgis_frames(*given, tmp_path / "cli_dem", survey["pixel_size"], "--dem", str(relief_survey["dem"]),
                          "--dem-elevation")
    flat = lsgis_frames(*given, tmp_path / "cli_flat", survey["pixel_size"])
    assert_same_geotiff(added, on_dem)
    error, flat_error = mask_error(added, truth[FRAME]), mask_error(flat, truth[FRAME])
    assert error < 2 * survey["pixel_size"], error
    assert flat_error > 5 * error, (flat_error, error)


def test_both_modes_build_the_same_frame_on_the_dem(relief_survey, no_depth, tmp_path):
    """Every DEM option given, off its default (no depth column: the altimeter and smoothing count): the
    backend's frame GeoTIFF is the library's ``frame_geotiffs(..., dem=...)``'s in both modes, and differs from
    the DEM's with lsgis's default options and from the flat seafloor's."""
    options = dict(dem=str(relief_survey["dem"]), dem_band=1, dem_depth_positive=False, altimeter="vertical",
                   altitude_smoothing=1.5)
    gpkg, camera, pixel_size = tmp_path / "fp.gpkg", relief_survey["camera"], 0.03
    Backend("library").footprints(no_depth, gpkg, "EPSG:32625", camera=camera, **options)
    [expected] = frame_geotiffs(no_depth, [FRAME], tmp_path / "library", "EPSG:32625", camera_path=camera,
                                pixel_size=pixel_size, dem=DemSource(relief_survey["dem"], 1, False, "vertical", 1.5))

    def built(mode, name, **dem):
        path = Backend(mode, EXECUTABLE).frame_geotiff(gpkg, FRAME, tmp_path / name, no_depth, "EPSG:32625",
                                                       camera=camera, pixel_size=pixel_size, **dem)
        assert path == str(tmp_path / name / expected.name)
        return path

    for mode in ("library", "executable"):
        assert_same_geotiff(built(mode, mode + "_dem", **options), expected)
    assert not same_geotiff(built("library", "defaults", dem=options["dem"]), expected)
    assert not same_geotiff(built("library", "flat"), expected)
