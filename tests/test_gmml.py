"""GMML (seed Appendix A2): schema, round trip to a pixel-identical mosaic, edited homographies, safety."""

import re
import warnings

import numpy as np
import pytest
import rasterio
import shapely
from click.testing import CliRunner
from lxml import etree

import lsgis.io.gmml as gmml_module
from lsgis.cli.main import cli
from lsgis.core.camera import Camera
from lsgis.core.coverage import survey_grid
from lsgis.io.camera import read_camera
from lsgis.io.crs import resolve_crs
from lsgis.io.gmml import GmmlError, GmmlWarning, gmml_schema, read_gmml, survey_from_gmml, write_gmml
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import gmml_from_files, mosaic_from_files, mosaic_from_gmml, survey_from_files

from .test_select import memory_survey

# `make test-fast` skips these: mosaics are built from GMML files and compared pixel for pixel.
pytestmark = pytest.mark.slow

OPTS = SynthOptions(frames=20, width=96, height=64, altitude=3.0, spacing=0.8, line_spacing=1.2, attitude_deg=3,
                    lever_arm=(0.2, 0, 0.1), truth=False)


@pytest.fixture(scope="module")
def survey_files(tmp_path_factory):
    """Rendered once for the module; tests must not modify its files."""
    return make_survey(tmp_path_factory.mktemp("gmml_survey"), OPTS)


@pytest.fixture(scope="module")
def gmml_file(survey_files, tmp_path_factory):
    # In another folder than the navigation, so image paths must be resolved through IMAGES/@base.
    path = tmp_path_factory.mktemp("gmml_out") / "sub" / "survey.gmml"
    gmml_from_files(survey_files["navigation"], path, "EPSG:32625", camera_path=survey_files["camera"])
    return path


def nav_survey(survey_files):
    return survey_from_files(survey_files["navigation"], "EPSG:32625", survey_files["camera"])


def test_written_file_is_valid_and_holds_the_survey(survey_files, gmml_file):
    tree = etree.parse(str(gmml_file))
    gmml_schema().assertValid(tree)
    crs, survey = nav_survey(survey_files)
    grid = survey_grid(survey)
    root = tree.getroot()
    assert root.findtext("INIT/CRS") == "EPSG:32625"
    origin = root.find("INIT/ORIGIN")
    assert (float(origin.get("x")), float(origin.get("y"))) == (grid.x0, grid.y0)
    size = root.find("INIT/SIZE")
    assert (int(size.get("width")), int(size.get("height"))) == (grid.width, grid.height)
    assert float(root.findtext("INIT/RESOLUTION")) == grid.pixel_size
    cam = root.find("INIT/CAMERA")
    assert float(cam.get("fx")) == survey.camera.fx and float(cam.get("cy")) == survey.camera.cy
    assert float(cam.find("LEVER_ARM").get("forward")) == 0.2
    nodes = root.findall("NODES/NODE")
    assert len(nodes) == 20
    for i, node in enumerate(nodes):
        assert node.findtext("IMAGE") == survey.nav.images[i]
        H = np.array(node.findtext("HOMOGRAPHY").split(), float).reshape(3, 3)
        assert np.array_equal(H, survey.H[i])  # exact: repr round-trips doubles
        pose = node.find("POSE")
        assert float(pose.get("pitch")) == survey.nav.pitch[i]
        c = node.find("CAMERA_POSITION")
        assert [float(c.get(k)) for k in ("x", "y", "altitude")] == survey.centres[i].tolist()
    # The lever arm moved the camera 0.2 m forward of the navigation point.
    assert abs(np.hypot(*(survey.centres[0, :2] - [survey.nav.x[0], survey.nav.y[0]])) - 0.2) < 0.01


def test_edges_are_the_earlier_overlapping_nodes(survey_files, gmml_file):
    _, survey = nav_survey(survey_files)
    polys = [shapely.Polygon(p) for p in survey.footprints]
    root = etree.parse(str(gmml_file)).getroot()
    total = 0
    for i, node in enumerate(root.findall("NODES/NODE")):
        got = {int(e.get("node")): float(e.get("overlap")) for e in node.iterfind("EDGES/EDGE")}
        want = {j: polys[i].intersection(polys[j]).area / polys[i].area for j in range(i)
                if polys[i].intersection(polys[j]).area > 0}
        assert sorted(got) == sorted(want), i
        for j in got:
            assert abs(got[j] - want[j]) < 1e-9
        total += len(got)
    assert total > 20  # a real overlap graph, across lines too


def test_read_round_trip_is_exact(survey_files, gmml_file):
    _, survey = nav_survey(survey_files)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an unedited file warns about nothing
        doc = read_gmml(gmml_file)
    assert doc.camera == read_camera(survey_files["camera"])
    assert doc.crs == resolve_crs("EPSG:32625")
    for name in ("x", "y", "altitude", "heading", "pitch", "roll"):
        assert np.array_equal(getattr(doc.nav, name), getattr(survey.nav, name)), name
    assert doc.nav.images == survey.nav.images
    assert [p.resolve() for p in doc.nav.paths] == [p.resolve() for p in survey.nav.paths]
    assert not doc.edited.any()
    assert doc.edges[0].tolist() == [] and len(doc.edges[1]) >= 1


def test_mosaic_from_gmml_is_pixel_identical(survey_files, gmml_file, tmp_path):
    a = mosaic_from_files(survey_files["navigation"], tmp_path / "nav.tif", "EPSG:32625",
                          camera_path=survey_files["camera"], workers=1)
    b = mosaic_from_gmml(gmml_file, tmp_path / "gmml.tif", workers=1)
    assert a.frames_used == b.frames_used == 20
    with rasterio.open(a.mosaic) as x, rasterio.open(b.mosaic) as y:
        assert x.transform == y.transform and x.crs == y.crs and x.shape == y.shape
        assert np.array_equal(x.read(), y.read())
        assert np.array_equal(x.read_masks(1), y.read_masks(1))
        assert x.read_masks(1).mean() > 100  # a real mosaic, not two empty ones


def shift_homographies(src, dst, dx, nodes=None):
    """Copy a GMML file with node homographies moved dx metres east (what an optimiser writes)."""
    tree = etree.parse(str(src))
    images = tree.getroot().find("INIT/IMAGES")  # absolute, as the copy lives in another folder
    images.set("base", str((src.parent / images.get("base")).resolve()))
    T = np.array([[1.0, 0, -dx], [0, 1, 0], [0, 0, 1]])  # (x, y) -> (x - dx, y): the frame lands dx east
    for k, node in enumerate(tree.getroot().findall("NODES/NODE")):
        if nodes is None or k in nodes:
            el = node.find("HOMOGRAPHY")
            H = np.array(el.text.split(), float).reshape(3, 3) @ T
            el.text = " ".join(repr(float(v)) for v in (H / H[2, 2]).ravel())
    tree.write(str(dst), xml_declaration=True, encoding="UTF-8")
    return dst


def test_edited_homography_wins_and_is_reported(survey_files, gmml_file, tmp_path):
    path = shift_homographies(gmml_file, tmp_path / "optimised.gmml", 0.05, nodes={3})
    with pytest.warns(GmmlWarning, match="1 of 20 node homographies differ"):
        crs, survey, doc = survey_from_gmml(path)
    assert doc.edited.tolist() == [k == 3 for k in range(20)]
    _, posed = nav_survey(survey_files)
    moved = survey.footprints - posed.footprints
    np.testing.assert_allclose(moved[3, :, 0], 0.05, atol=1e-6)
    np.testing.assert_allclose(moved[3, :, 1], 0.0, atol=1e-6)
    assert np.abs(np.delete(moved, 3, axis=0)).max() < 1e-9


def test_mosaic_follows_edited_homographies(survey_files, gmml_file, tmp_path):
    # Every frame moved by exactly 4 pixels east: the same mosaic, 4 pixels further east.
    s = read_gmml(gmml_file).pixel_size
    path = shift_homographies(gmml_file, tmp_path / "shifted.gmml", 4 * s)
    a = mosaic_from_gmml(gmml_file, tmp_path / "a.tif", workers=1)
    with pytest.warns(GmmlWarning) as record:
        b = mosaic_from_gmml(path, tmp_path / "b.tif", workers=1)
    messages = " ".join(str(w.message) for w in record)
    assert "20 of 20 node homographies differ" in messages and "INIT says origin" in messages
    with rasterio.open(a.mosaic) as x, rasterio.open(b.mosaic) as y:
        assert abs(y.transform.c - x.transform.c - 4 * s) < 1e-6 and y.transform.f == pytest.approx(x.transform.f)
        da, db = x.read(1).astype(int), y.read(1).astype(int)
        assert da.shape == db.shape
        same = np.abs(da - db) <= 1
        assert same.mean() > 0.999


# ----------------------------------------------------------------------------- safety and errors

XXE = """<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE GMML [<!ENTITY secret SYSTEM "file://{secret}">]>
<GMML version="1.0"><INIT><CRS>&secret;</CRS></INIT></GMML>
"""

LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol9 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
]>
<GMML version="1.0">&lol9;</GMML>
"""


def test_xxe_is_refused_unread(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-CONTENT")
    path = tmp_path / "xxe.gmml"
    path.write_text(XXE.format(secret=secret))
    with pytest.raises(GmmlError) as err:
        read_gmml(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}, line 2") and "DOCTYPE" in msg
    assert "TOP-SECRET" not in msg


def test_billion_laughs_is_refused(tmp_path):
    path = tmp_path / "lol.gmml"
    path.write_text(LAUGHS)
    with pytest.raises(GmmlError, match=r"lol\.gmml, line 2: declares DOCTYPE"):
        read_gmml(path)


def test_entity_without_doctype_and_utf16_are_refused(tmp_path):
    path = tmp_path / "ent.gmml"
    path.write_text('<?xml version="1.0"?>\n<GMML version="1.0">\n<!ENTITY x "y">\n</GMML>\n')
    with pytest.raises(GmmlError, match=r"line 3: declares ENTITY"):
        read_gmml(path)
    path = tmp_path / "utf16.gmml"
    path.write_bytes(LAUGHS.replace('version="1.0"?', 'version="1.0" encoding="UTF-16"?').encode("utf-16"))
    with pytest.raises(GmmlError, match="not UTF-8"):
        read_gmml(path)


def test_size_bound(gmml_file, monkeypatch):
    monkeypatch.setattr(gmml_module, "MAX_GMML_BYTES", 1000)
    with pytest.raises(GmmlError, match="more than the 1000 a GMML file may have"):
        read_gmml(gmml_file)


def damaged(src, dst, pattern, repl, count=1):
    text = src.read_text()
    new = re.sub(pattern, repl, text, count=count)
    assert new != text
    dst.write_text(new)
    return dst, new


def line_of(text, needle):
    return text[: text.index(needle)].count("\n") + 1


def test_syntax_error_names_the_line(gmml_file, tmp_path):
    path, text = damaged(gmml_file, tmp_path / "bad.gmml", r"</IMAGE>", "</IMAG>")
    with pytest.raises(GmmlError, match=rf"bad\.gmml, line {line_of(text, '</IMAG>')}: not well-formed XML"):
        read_gmml(path)


@pytest.mark.parametrize("case", ["eight numbers", "nan pose", "unknown edge", "negative altitude",
                                  "missing camera"])
def test_schema_errors_name_the_line(gmml_file, tmp_path, case):
    pattern, repl, needle = {
        "eight numbers": (r"(<HOMOGRAPHY>)\S+ ", r"\1", "<HOMOGRAPHY>"),
        "nan pose": (r'(<POSE x=")[^"]+"', r'\1NaN"', 'x="NaN"'),
        "unknown edge": (r'<EDGE node="\d+"', '<EDGE node="77"', 'node="77"'),
        "negative altitude": (r'(<CAMERA_POSITION x="[^"]+" y="[^"]+" altitude=")', r"\1-", 'altitude="-'),
        "missing camera": (r"<CAMERA .*?</CAMERA>", "", "<IMAGES"),
    }[case]
    src = gmml_file.read_text()
    text = re.sub(pattern, repl, src, count=1, flags=re.S)
    assert text != src
    path = tmp_path / "bad.gmml"
    path.write_text(text)
    with pytest.raises(GmmlError) as err:
        read_gmml(path)
    assert err.value.line == line_of(text, needle), str(err.value)
    assert "not valid GMML 1.0" in str(err.value)


def test_edge_to_a_later_node(gmml_file, tmp_path):
    text = gmml_file.read_text()
    # Node 1's edge to node 0 retargeted at node 5, which exists but comes later.
    text = text.replace('<EDGE node="0"', '<EDGE node="5"', 1)
    path = tmp_path / "later.gmml"
    path.write_text(text)
    line = line_of(text, '<EDGE node="5"')
    with pytest.raises(GmmlError, match=rf"line {line}, field 'node': edge to node 5"):
        read_gmml(path)


def test_horizon_homography_refused(gmml_file, tmp_path):
    text = gmml_file.read_text()
    start = text.index("<HOMOGRAPHY>")
    H = np.array(text[start + 12: text.index("</HOMOGRAPHY>")].split(), float).reshape(3, 3)
    H[2, :2] *= 1e4  # tilts the plane so far that the horizon crosses the image
    text = text[:start + 12] + " ".join(repr(float(v)) for v in H.ravel()) + text[text.index("</HOMOGRAPHY>"):]
    path = tmp_path / "horizon.gmml"
    path.write_text(text)
    with pytest.raises(GmmlError, match="field 'HOMOGRAPHY': homography sees the horizon"):
        read_gmml(path)


def test_distortion_and_time_round_trip(tmp_path):
    camera = Camera(200, 100, 180.0, 178.5, 101.25, 48.5, lever_arm=(0.17, -0.06, 0.25),
                    distortion=(-0.2, 0.05, 0.001, -0.002, 0.0))
    survey = memory_survey(30, camera=camera, altitude=4.0, attitude_deg=2.0, spacing=1.0, line_spacing=2.0)
    survey.nav.time = np.arange(30) * 13.0 + 0.25
    write_gmml(tmp_path / "d.gmml", survey, resolve_crs("EPSG:32625"), pixel_size=0.02)
    doc = read_gmml(tmp_path / "d.gmml")
    assert doc.camera == camera and doc.pixel_size == 0.02
    assert np.array_equal(doc.nav.time, survey.nav.time)
    assert np.array_equal(doc.H, survey.H)


def test_cli_gmml(survey_files, tmp_path):
    out = tmp_path / "s.gmml"
    result = CliRunner().invoke(cli, ["gmml", str(survey_files["navigation"]), "--camera",
                                      str(survey_files["camera"]), "--crs", "EPSG:32625", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "20 nodes" in result.output
    gmml_schema().assertValid(etree.parse(str(out)))


def test_cli_gmml_error_leaves_nothing(survey_files, tmp_path):
    out_dir = tmp_path / "out"
    result = CliRunner().invoke(cli, ["gmml", str(survey_files["navigation"]), "--camera",
                                      str(survey_files["camera"]), "--crs", "EPSG:4326",
                                      "-o", str(out_dir / "s.gmml")])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lsgis: error: --crs") and "not projected" in lines[0]
    assert not out_dir.exists() or list(out_dir.iterdir()) == []


def test_mosaic_from_gmml_max_overlap(gmml_file, tmp_path):
    from lsgis.core.select import select_frames

    _, survey, _ = survey_from_gmml(gmml_file)
    want = select_frames(survey, 0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a subset's grid is not INIT's, and that is no reason to warn
        result = mosaic_from_gmml(gmml_file, tmp_path / "subset.tif", max_overlap=0.05, workers=1)
    assert 1 < len(want) < 20 and result.frames_used == len(want)
