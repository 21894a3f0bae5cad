"""The toolkit algorithms (export, select, compare, gmml, navjoin; bathymetry's cancel) in a real QGIS: processing.run,
both backends (bathymetry's own tests: test_relief.py)."""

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

from qgis_plugin.backend import Backend

from .test_processing import CancelAtFirstProgress

TOOLKIT = ("exportarea", "selectframes", "comparemosaics", "writegmml", "joinnavigation", "bathymetry")
#: What the lsgis CLI and library say for a bad navigation row (see test_processing).
BAD_NAV = "images/frame_00000.png 564300 4127100 4.0 0 0 0\nimages/frame_00001.png 564300 north 4 0 0 0\n"


@pytest.fixture(scope="module")
def mosaic(survey, tmp_path_factory):
    """The survey's mosaic, built once for the module (library backend); tests must not modify it."""
    out = tmp_path_factory.mktemp("toolkit_mosaic")
    result = Backend("library").build_mosaic(survey["navigation"], out / "dive.tif", out / "dive.gpkg",
                                             "EPSG:32625", camera=survey["camera"])
    layer = QgsRasterLayer(result["mosaic"], "mosaic", "gdal")
    assert layer.isValid()
    e = layer.extent()
    result.update(extent=(e.xMinimum(), e.yMinimum(), e.xMaximum(), e.yMaximum()),
                  px=layer.rasterUnitsPerPixelX(), bands=layer.bandCount())
    del layer
    return result


def inner_box(mosaic, fraction=0.25):
    """A box in the middle of the mosaic, ``fraction`` of its size each way, off the pixel grid."""
    xmin, ymin, xmax, ymax = mosaic["extent"]
    cx, cy, w, h = (xmin + xmax) / 2, (ymin + ymax) / 2, (xmax - xmin) * fraction, (ymax - ymin) * fraction
    off = mosaic["px"] * 0.3
    return cx - w / 2 + off, cy - h / 2 + off, cx + w / 2 + off, cy + h / 2 + off


def extent_string(box, crs="EPSG:32625"):
    xmin, ymin, xmax, ymax = box
    return f"{xmin!r},{xmax!r},{ymin!r},{ymax!r} [{crs}]"


def polygon_layer(rings, crs="EPSG:32625"):
    layer = QgsVectorLayer(f"Polygon?crs={crs}", "area", "memory")
    features = []
    for ring in rings:
        f = QgsFeature()
        f.setGeometry(QgsGeometry.fromPolygonXY([[QgsPointXY(x, y) for x, y in ring]]))
        features.append(f)
    layer.dataProvider().addFeatures(features)
    return layer


def survey_params(survey, **extra):
    params = {"NAV": str(survey["navigation"]), "CAMERA": str(survey["camera"]), "CRS": "EPSG:32625"}
    params.update(extra)
    return params


def assert_one_line(message):
    assert "\n" not in message and "Traceback" not in message, message


def test_toolkit_algorithms_registered(plugin):
    registry = QgsApplication.processingRegistry()
    for name in TOOLKIT:
        algorithm = registry.algorithmById(f"lsgis:{name}")
        assert algorithm is not None, name
        assert algorithm.shortHelpString() and algorithm.provider().id() == "lsgis"
    params = {name: [p.name() for p in registry.algorithmById(f"lsgis:{name}").parameterDefinitions()]
              for name in TOOLKIT}
    assert params["exportarea"][:3] == ["INPUT", "EXTENT", "POLYGON"] and "OUTPUT" in params["exportarea"]
    assert {"NAV", "CAMERA", "HFOV", "VFOV", "CRS", "MAX_OVERLAP", "OUTPUT"} <= set(params["selectframes"])
    assert {"A", "B", "K_SIGMA", "OUTPUT_DIFF", "OUTPUT_CHANGES"} <= set(params["comparemosaics"])
    assert {"NAV", "CAMERA", "HFOV", "VFOV", "CRS", "PIXEL_SIZE", "OUTPUT"} <= set(params["writegmml"])
    assert "COVERAGE_CELL" not in params["selectframes"] + params["writegmml"]
    outputs = [o.name() for o in registry.algorithmById("lsgis:comparemosaics").outputDefinitions()]
    assert {"SHIFT", "SHIFT_X", "SHIFT_Y", "OUTPUT_DIFF", "OUTPUT_CHANGES"} <= set(outputs)


# -- lsgis:exportarea ------------------------------------------------------------


def test_exportarea_extent_geotiff(mode, mosaic, tmp_path):
    from lsgis.products.export import read_world_file

    box = inner_box(mosaic)
    out = tmp_path / "area.tif"
    result = processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "EXTENT": extent_string(box),
                                                 "OUTPUT": str(out)})
    assert result["OUTPUT"] == str(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["area.prj", "area.tfw", "area.tif"]
    layer = QgsRasterLayer(str(out), "area", "gdal")
    assert layer.isValid() and layer.crs().authid() == "EPSG:32625"
    assert layer.bandCount() == mosaic["bands"]  # grey + the mask QGIS shows as alpha
    px = mosaic["px"]
    assert layer.rasterUnitsPerPixelX() == pytest.approx(px) and layer.rasterUnitsPerPixelY() == pytest.approx(px)
    # Snapped outward to the mosaic's grid: covers the box, by less than a pixel more each side.
    e = layer.extent()
    xmin, ymin, xmax, ymax = box
    assert e.xMinimum() <= xmin < e.xMinimum() + px and e.xMaximum() - px < xmax <= e.xMaximum()
    assert e.yMinimum() <= ymin < e.yMinimum() + px and e.yMaximum() - px < ymax <= e.yMaximum()
    gx0, gy1 = mosaic["extent"][0], mosaic["extent"][3]
    assert (e.xMinimum() - gx0) / px == pytest.approx(round((e.xMinimum() - gx0) / px), abs=1e-6)
    assert (gy1 - e.yMaximum()) / px == pytest.approx(round((gy1 - e.yMaximum()) / px), abs=1e-6)
    a, d, b, ee, c, f = read_world_file(tmp_path / "area.tfw")
    assert (a, d, b, ee) == pytest.approx((px, 0.0, 0.0, -px))
    assert (c, f) == pytest.approx((e.xMinimum() + px / 2, e.yMaximum() - px / 2))


def test_exportarea_polygon_png_masks_outside(mode, mosaic, tmp_path):
    import numpy as np
    import rasterio

    from lsgis.products.export import read_world_file

    xmin, ymin, xmax, ymax = inner_box(mosaic, 0.4)
    # A triangle: the export is its bounding box, the top-right corner outside it masked.
    layer = polygon_layer([[(xmin, ymin), (xmax, ymin), (xmin, ymax), (xmin, ymin)]])
    out = tmp_path / "area.png"
    processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "POLYGON": layer, "OUTPUT": str(out)})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["area.pgw", "area.png", "area.png.aux.xml"]
    exported = QgsRasterLayer(str(out), "area", "gdal")
    assert exported.isValid() and exported.crs().authid() == "EPSG:32625"
    assert exported.bandCount() == 2  # grey + alpha
    assert exported.rasterUnitsPerPixelX() == pytest.approx(mosaic["px"])
    e = exported.extent()
    assert e.xMinimum() <= xmin and e.xMaximum() >= xmax and e.yMinimum() <= ymin and e.yMaximum() >= ymax
    assert read_world_file(tmp_path / "area.pgw")[0] == pytest.approx(mosaic["px"])
    with rasterio.open(out) as src:
        alpha = src.read(2)
    h, w = alpha.shape
    assert alpha[h // 8, w - 1 - w // 8] == 0  # top right: outside the triangle
    assert alpha[h - 1 - h // 8, w // 8] > 0  # bottom left: inside
    assert 0.3 < np.count_nonzero(alpha) / alpha.size < 0.7


def test_exportarea_selected_polygon_only(plugin, mosaic, tmp_path):
    from qgis.core import QgsProcessingFeatureSourceDefinition

    xmin, ymin, xmax, ymax = mosaic["extent"]
    w, h = xmax - xmin, ymax - ymin
    small = [(xmin + 0.4 * w, ymin + 0.4 * h), (xmin + 0.5 * w, ymin + 0.4 * h), (xmin + 0.5 * w, ymin + 0.5 * h),
             (xmin + 0.4 * w, ymin + 0.5 * h), (xmin + 0.4 * w, ymin + 0.4 * h)]
    large = [(xmin + 0.1 * w, ymin + 0.1 * h), (xmin + 0.9 * w, ymin + 0.1 * h), (xmin + 0.9 * w, ymin + 0.9 * h),
             (xmin + 0.1 * w, ymin + 0.1 * h)]
    layer = polygon_layer([small, large])
    QgsProject.instance().addMapLayer(layer)
    [first, _] = sorted(f.id() for f in layer.getFeatures())
    layer.selectByIds([first])
    out = tmp_path / "area.tif"
    processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "OUTPUT": str(out),
                                        "POLYGON": QgsProcessingFeatureSourceDefinition(layer.id(), True)})
    e = QgsRasterLayer(str(out), "area", "gdal").extent()
    assert e.width() == pytest.approx(0.1 * w, abs=2 * mosaic["px"])
    assert e.height() == pytest.approx(0.1 * h, abs=2 * mosaic["px"])
    layer.removeSelection()
    with pytest.raises(QgsProcessingException, match="no polygon"):
        processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "OUTPUT": str(tmp_path / "b.tif"),
                                            "POLYGON": QgsProcessingFeatureSourceDefinition(layer.id(), True)})


def test_exportarea_loads_the_result(plugin, mosaic, tmp_path):
    out = tmp_path / "area.jpg"
    processing.runAndLoadResults("lsgis:exportarea", {"INPUT": mosaic["mosaic"],
                                                      "EXTENT": extent_string(inner_box(mosaic)),
                                                      "OUTPUT": str(out)})
    [layer] = QgsProject.instance().mapLayers().values()
    assert layer.isValid() and layer.source() == str(out) and layer.name() == "area"
    assert layer.crs().authid() == "EPSG:32625"  # from the .jpg.aux.xml
    assert (tmp_path / "area.jgw").is_file()


def test_exportarea_outside_the_mosaic_is_the_one_line_lsgis_message(mode, mosaic, tmp_path):
    xmin, ymin, xmax, ymax = mosaic["extent"]
    far = (xmax + 100, ymax + 100, xmax + 110, ymax + 110)
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "EXTENT": extent_string(far),
                                            "OUTPUT": str(tmp_path / "area.tif")})
    message = str(err.value)
    assert message.startswith("--bbox: ") and "is outside the mosaic (its bounds are" in message, message
    assert_one_line(message)
    assert list(tmp_path.iterdir()) == []


def test_exportarea_needs_one_area(plugin, mosaic, tmp_path):
    with pytest.raises(QgsProcessingException, match="an extent or a polygon layer"):
        processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "OUTPUT": str(tmp_path / "a.tif")})
    layer = polygon_layer([[(0, 0), (1, 0), (0, 1), (0, 0)]])
    with pytest.raises(QgsProcessingException, match="not both"):
        processing.run("lsgis:exportarea", {"INPUT": mosaic["mosaic"], "POLYGON": layer,
                                            "EXTENT": extent_string(inner_box(mosaic)),
                                            "OUTPUT": str(tmp_path / "a.tif")})


# -- lsgis:selectframes ----------------------------------------------------------


def test_selectframes_writes_a_smaller_navigation(mode, survey, tmp_path):
    from lsgis.io.navigation import read_navigation

    out = tmp_path / "sub" / "selected.txt"
    out.parent.mkdir()
    result = processing.run("lsgis:selectframes", survey_params(survey, MAX_OVERLAP=0.05, OUTPUT=str(out)))
    assert result["OUTPUT"] == str(out)
    full, sub = read_navigation(survey["navigation"]), read_navigation(out)
    assert 1 <= len(sub) < len(full) == 30
    assert result["SELECTED"] == len(sub) and result["FRAMES"] == 30
    # Image paths rewritten relative to the output's folder: they find the same files.
    assert all((out.parent / p).resolve().is_file() for p in sub.images)
    # A larger allowed overlap keeps more frames.
    more = processing.run("lsgis:selectframes", survey_params(survey, MAX_OVERLAP=0.5,
                                                              OUTPUT=str(tmp_path / "more.txt")))
    assert len(sub) < more["SELECTED"] <= 30


def test_selectframes_field_of_view(mode, survey, tmp_path):
    params = survey_params(survey, HFOV=45.0, VFOV=31.0, OUTPUT=str(tmp_path / "s.txt"))
    del params["CAMERA"]
    result = processing.run("lsgis:selectframes", params)
    assert 1 <= result["SELECTED"] < 30


@pytest.mark.parametrize("algorithm,output", [("lsgis:selectframes", "s.txt"), ("lsgis:writegmml", "s.gmml")])
def test_bad_navigation_is_the_one_line_lsgis_message(mode, survey, tmp_path, algorithm, output):
    bad = tmp_path / "bad.txt"
    bad.write_text(BAD_NAV)
    with pytest.raises(QgsProcessingException) as err:
        processing.run(algorithm, survey_params(survey, NAV=str(bad), OUTPUT=str(tmp_path / output)))
    message = str(err.value)
    assert message.startswith(f"{bad}, line 2, field 'y':"), message
    assert_one_line(message)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.txt"]


# -- lsgis:comparemosaics --------------------------------------------------------


def test_comparemosaics_against_itself(mode, mosaic, tmp_path):
    result = processing.run("lsgis:comparemosaics", {"A": mosaic["mosaic"], "B": mosaic["mosaic"],
                                                     "K_SIGMA": 4.0, "OUTPUT_DIFF": str(tmp_path / "diff.tif"),
                                                     "OUTPUT_CHANGES": str(tmp_path / "changes.tif")})
    assert abs(result["SHIFT_X"]) < 1e-3 and abs(result["SHIFT_Y"]) < 1e-3 and result["SHIFT"] < 1e-3
    assert result["CHANGED_FRACTION"] == pytest.approx(0.0, abs=1e-3)
    diff = QgsRasterLayer(result["OUTPUT_DIFF"], "diff", "gdal")
    assert diff.isValid() and diff.crs().authid() == "EPSG:32625"
    e = diff.extent()
    assert (e.xMinimum(), e.yMinimum(), e.xMaximum(), e.yMaximum()) == pytest.approx(mosaic["extent"])
    assert diff.rasterUnitsPerPixelX() == pytest.approx(mosaic["px"])
    stats = diff.dataProvider().bandStatistics(1)
    assert abs(stats.minimumValue) < 1e-3 and abs(stats.maximumValue) < 1e-3
    changes = QgsRasterLayer(result["OUTPUT_CHANGES"], "changes", "gdal")
    assert changes.isValid() and changes.crs().authid() == "EPSG:32625"
    assert changes.width() == diff.width() and changes.height() == diff.height()


def test_comparemosaics_logs_the_shift_and_loads_both(plugin, mosaic, tmp_path):
    log = []

    class Feedback(QgsProcessingFeedback):
        def pushInfo(self, info):  # noqa: N802
            log.append(info)

    result = processing.runAndLoadResults("lsgis:comparemosaics", {
        "A": mosaic["mosaic"], "B": mosaic["mosaic"], "OUTPUT_DIFF": str(tmp_path / "diff.tif"),
        "OUTPUT_CHANGES": None}, feedback=Feedback())
    assert result["OUTPUT_CHANGES"] == str(tmp_path / "diff.changes.tif")
    assert any(line.startswith("shift of B against A: dx +0.0000 m, dy ") or
               line.startswith("shift of B against A: dx -0.0000 m, dy ") for line in log), log
    layers = {lyr.source(): lyr for lyr in QgsProject.instance().mapLayers().values()}
    assert set(layers) == {str(tmp_path / "diff.tif"), str(tmp_path / "diff.changes.tif")}
    assert all(lyr.isValid() for lyr in layers.values())
    assert layers[str(tmp_path / "diff.changes.tif")].renderer().type() == "paletted"


def test_comparemosaics_bad_input_is_the_one_line_lsgis_message(mode, mosaic, tmp_path):
    import numpy as np
    import rasterio
    from rasterio import Affine

    far = tmp_path / "far.tif"  # a mosaic of somewhere else
    with rasterio.open(far, "w", driver="GTiff", width=64, height=64, count=1, dtype="uint8", crs="EPSG:32625",
                       transform=Affine(0.02, 0.0, 100000.0, 0.0, -0.02, 200000.0)) as dst:
        dst.write(np.full((1, 64, 64), 128, np.uint8))
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:comparemosaics", {"A": mosaic["mosaic"], "B": str(far),
                                                "OUTPUT_DIFF": str(tmp_path / "diff.tif")})
    message = str(err.value)
    assert message == f"{far}, field 'b': does not overlap {mosaic['mosaic']}", message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["far.tif"]


# -- lsgis:writegmml -------------------------------------------------------------


def test_writegmml_validates(mode, survey, tmp_path):
    from lsgis.io.gmml import read_gmml

    out = tmp_path / "survey.gmml"
    result = processing.run("lsgis:writegmml", survey_params(survey, PIXEL_SIZE=0.02, OUTPUT=str(out)))
    assert result["OUTPUT"] == str(out) and result["FRAMES"] == 30
    doc = read_gmml(out)  # schema and content checked
    assert len(doc.nav) == 30 and doc.pixel_size == pytest.approx(0.02)
    assert doc.crs.to_epsg() == 32625
    assert any(len(e) for e in doc.edges)  # neighbouring frames overlap


def test_writegmml_default_pixel_size(mode, survey, mosaic, tmp_path):
    from lsgis.io.gmml import read_gmml

    result = processing.run("lsgis:writegmml", survey_params(survey, OUTPUT=str(tmp_path / "s.gmml")))
    assert read_gmml(result["OUTPUT"]).pixel_size == pytest.approx(mosaic["pixel_size"])




# -- lsgis:joinnavigation --------------------------------------------------------

T0 = 837824400.0  # 1996-07-23 01:00:00 UTC


def nav_series(folder, shots=(5, 18, 31, 44, 57), name_of=None):
    """A 1 Hz x/y series (degrees) along a straight line, and empty images named ESC.<time> at ``shots`` s."""
    from datetime import datetime, timezone

    folder.mkdir(parents=True, exist_ok=True)
    rows = ["time,x,y,altitude,heading,pitch,roll"]
    for t in range(0, 70):
        rows.append(f"{T0 + t:.3f},{564300 + 0.2 * t:.4f},{4127100 + 0.1 * t:.4f},{8 + 0.01 * t:.4f},45,1,-1")
    series = folder / "series.csv"
    series.write_text("\n".join(rows) + "\n")
    images = folder / "images"
    images.mkdir(exist_ok=True)
    for s in shots:
        stamp = datetime.fromtimestamp(T0 + s, timezone.utc).strftime("%y%m%d_%H%M%S")
        (images / (name_of(s) if name_of else f"ESC.{stamp}.png")).write_bytes(b"")
    return series, images


def test_joinnavigation_writes_a_navigation(mode, tmp_path):
    import numpy as np

    from lsgis.io.navigation import read_navigation

    series, images = nav_series(tmp_path / "in")
    out = tmp_path / "out" / "nav.txt"
    out.parent.mkdir()
    result = processing.run("lsgis:joinnavigation", {"NAV": str(series), "IMAGES": str(images), "DEGREES": True,
                                                     "OUTPUT": str(out)})
    assert result["OUTPUT"] == str(out) and result["FRAMES"] == 5
    nav = read_navigation(out)
    shots = np.array([5, 18, 31, 44, 57])
    assert np.allclose(nav.x, 564300 + 0.2 * shots) and np.allclose(nav.y, 4127100 + 0.1 * shots)
    assert np.allclose(nav.heading, np.radians(45))  # written in radians
    assert all((out.parent / p).resolve().is_file() for p in nav.images)


def test_joinnavigation_image_list_and_columns(mode, tmp_path):
    series, images = nav_series(tmp_path / "in")
    series.write_text(series.read_text().replace("altitude", "dvl_range", 1))
    listing = tmp_path / "in" / "images.txt"
    listing.write_text("".join(f"images/{p.name}\n" for p in sorted(images.iterdir())[:3]))
    result = processing.run("lsgis:joinnavigation", {"NAV": str(series), "IMAGE_LIST": str(listing),
                                                     "COLUMNS": "altitude=dvl_range", "DEGREES": True,
                                                     "OUTPUT": str(tmp_path / "nav.txt")})
    assert result["FRAMES"] == 3


def test_joinnavigation_bad_image_name_is_the_one_line_lsgis_message(mode, tmp_path):
    series, images = nav_series(tmp_path / "in", shots=(5,), name_of=lambda s: "frame_00001.png")
    with pytest.raises(QgsProcessingException) as err:
        processing.run("lsgis:joinnavigation", {"NAV": str(series), "IMAGES": str(images), "DEGREES": True,
                                                "OUTPUT": str(tmp_path / "nav.txt")})
    message = str(err.value)
    assert message.startswith(f"{images / 'frame_00001.png'}") and "no time stamp" in message, message
    assert_one_line(message)
    assert not (tmp_path / "nav.txt").exists()


def test_joinnavigation_needs_images(plugin, tmp_path):
    series, images = nav_series(tmp_path / "in")
    with pytest.raises(QgsProcessingException, match="folder of images or an image list file"):
        processing.run("lsgis:joinnavigation", {"NAV": str(series), "OUTPUT": str(tmp_path / "nav.txt")})


# -- Cancel ----------------------------------------------------------------------


def cancel_params(name, survey, mosaic, out, relief_survey=None):
    if name == "bathymetry":  # a navigation with the vehicle's depth
        return {"NAV": str(relief_survey["navigation"]), "CRS": "EPSG:32625", "OUTPUT": str(out / "b.tif")}
    if name == "exportarea":
        return {"INPUT": mosaic["mosaic"], "EXTENT": extent_string(mosaic["extent"]), "OUTPUT": str(out / "a.png")}
    if name == "comparemosaics":
        return {"A": mosaic["mosaic"], "B": mosaic["mosaic"], "OUTPUT_DIFF": str(out / "d.tif"),
                "OUTPUT_CHANGES": str(out / "c.tif")}
    if name == "selectframes":
        return survey_params(survey, OUTPUT=str(out / "s.txt"))
    if name == "joinnavigation":
        series, images = nav_series(out.parent / f"{out.name}_inputs")
        return {"NAV": str(series), "IMAGES": str(images), "DEGREES": True, "OUTPUT": str(out / "nav.txt")}
    return survey_params(survey, OUTPUT=str(out / "s.gmml"))


@pytest.mark.parametrize("name", TOOLKIT)
def test_cancel_leaves_no_file(mode, name, survey, mosaic, relief_survey, tmp_path):
    """Cancel pressed before lsgis starts (select and gmml report no progress) leaves nothing."""
    params = cancel_params(name, survey, mosaic, tmp_path, relief_survey)
    feedback = QgsProcessingFeedback()
    feedback.cancel()
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        processing.run(f"lsgis:{name}", params, feedback=feedback)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["exportarea", "comparemosaics"])
def test_cancel_midway_leaves_no_file(mode, name, survey, mosaic, tmp_path):
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        processing.run(f"lsgis:{name}", cancel_params(name, survey, mosaic, tmp_path),
                       feedback=CancelAtFirstProgress())
    assert list(tmp_path.iterdir()) == []
