"""lsgis.products.query and ``lsgis frames``: which frames see a place."""

import json

import numpy as np
import pyproj
import pytest
import rasterio
import shapely
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.errors import FrameError, InputError, OptionError
from lsgis.products.gpkg import write_gpkg
from lsgis.products.query import find_frames, footprints_crs, frames_by_index
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import frame_geotiffs

E0, N0 = 500000.0, 6000000.0


def rectangle(cx, cy, w, h, heading_deg=0.0):
    """Corners TL, TR, BR, BL of a w x h rectangle turned clockwise by heading."""
    local = np.array([[-w / 2, h / 2], [w / 2, h / 2], [w / 2, -h / 2], [-w / 2, -h / 2]])
    a = np.radians(heading_deg)
    rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    return local @ rot.T + [cx, cy]


@pytest.fixture
def gpkg(tmp_path):
    """Five 2 x 2 m footprints 1 m apart along x, and one turned 45 degrees far east.

    Centres: frames 0..4 at x = E0 + 0..4, y = N0; frame 5 at E0 + 20.
    Images exist for frames 0..2 only (beside the GeoPackage, in images/).
    """
    centres = np.array([[E0 + k, N0] for k in range(5)] + [[E0 + 20, N0]])
    fp = np.array([rectangle(x, y, 2.0, 2.0) for x, y in centres[:5]] + [rectangle(E0 + 20, N0, 2.0, 2.0, 45)])
    n = len(fp)
    (tmp_path / "images").mkdir()
    for k in range(3):
        (tmp_path / "images" / f"f{k}.png").write_bytes(b"")
    attrs = dict(image=[f"images/f{k}.png" for k in range(n)], index=np.arange(10, 10 + n),
                 x=centres[:, 0], y=centres[:, 1], altitude=np.full(n, 2.0), heading=np.zeros(n),
                 pitch=np.zeros(n), roll=np.zeros(n), area_m2=np.full(n, 4.0))
    path = tmp_path / "s.gpkg"
    write_gpkg(path, pyproj.CRS.from_epsg(32631), fp, attrs, centres, coverage_cell=0.5)
    return path


def test_point_selects_containing_footprints_nearest_nadir_first(gpkg):
    found = find_frames(gpkg, shapely.Point(E0 + 1.8, N0 + 0.5))
    # Footprints span x +- 1 m about their centres: frames 11 and 12 contain x = 1.8, 10 and 13 do not.
    assert [f["index"] for f in found] == [12, 11]
    assert found[0]["distance_m"] == pytest.approx(np.hypot(0.2, 0.5))
    assert found[1]["distance_m"] == pytest.approx(np.hypot(0.8, 0.5))
    assert found[0]["image"] == "images/f2.png"


def test_point_on_an_edge_counts(gpkg):
    # x = E0 + 1 is frame 0's east edge and frame 2's west edge.
    assert sorted(f["index"] for f in find_frames(gpkg, shapely.Point(E0 + 1.0, N0))) == [10, 11, 12]


def test_point_nowhere_finds_nothing(gpkg):
    assert find_frames(gpkg, shapely.Point(E0 + 10, N0)) == []


def test_polygon_uses_true_footprint_not_its_box(gpkg):
    # Frame 15 is a diamond: this box meets its bounding box's corner but not the diamond.
    corner = shapely.box(E0 + 20.9, N0 + 0.9, E0 + 21.3, N0 + 1.3)
    assert find_frames(gpkg, corner) == []
    inside = shapely.box(E0 + 20.0, N0 + 0.0, E0 + 20.2, N0 + 0.2)
    assert [f["index"] for f in find_frames(gpkg, inside)] == [15]


def test_polygon_distance_from_centroid_and_limit(gpkg):
    area = shapely.box(E0 - 0.5, N0 - 0.5, E0 + 3.5, N0 + 0.5)  # centroid E0 + 1.5
    found = find_frames(gpkg, area)
    assert [f["index"] for f in found] == [11, 12, 10, 13, 14]  # ties (1, 2) by index
    assert [f["distance_m"] for f in found] == pytest.approx([0.5, 0.5, 1.5, 1.5, 2.5])
    assert [f["index"] for f in find_frames(gpkg, area, limit=2)] == [11, 12]


def test_paths_resolved_when_the_image_exists(gpkg, tmp_path):
    found = {f["index"]: f for f in find_frames(gpkg, shapely.box(E0 - 1, N0 - 1, E0 + 5, N0 + 1))}
    assert found[10]["path"] == str((tmp_path / "images" / "f0.png").resolve())
    assert found[13]["path"] is None  # no such file
    elsewhere = tmp_path / "nav"
    elsewhere.mkdir()
    assert all(f["path"] is None for f in find_frames(gpkg, shapely.Point(E0, N0), base_dir=elsewhere))


def test_frames_by_index_keeps_order_and_rejects_unknown(gpkg):
    assert [f["index"] for f in frames_by_index(gpkg, [14, 10])] == [14, 10]
    with pytest.raises(InputError, match="no footprint for frame index 99"):
        frames_by_index(gpkg, [10, 99])


def test_bad_inputs_are_one_line_errors(gpkg, tmp_path):
    with pytest.raises(InputError, match="not found"):
        find_frames(tmp_path / "missing.gpkg", shapely.Point(E0, N0))
    with pytest.raises(InputError, match="no layer 'frames'"):
        find_frames(gpkg, shapely.Point(E0, N0), layer="frames")
    with pytest.raises(InputError, match="lacks field"):
        find_frames(gpkg, shapely.Point(E0, N0), layer="track")
    with pytest.raises(OptionError, match="empty"):
        find_frames(gpkg, shapely.Polygon())
    not_gpkg = tmp_path / "x.gpkg"
    not_gpkg.write_text("hello")
    with pytest.raises(InputError) as err:
        find_frames(not_gpkg, shapely.Point(E0, N0))
    assert "\n" not in str(err.value)


def test_footprints_crs(gpkg):
    assert footprints_crs(gpkg) == "EPSG:32631"


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    root = tmp_path_factory.mktemp("q")
    paths = make_survey(root / "survey", SynthOptions(frames=8, width=96, height=64, altitude=3.0,
                                                      spacing=0.8, line_spacing=1.2, truth=False))
    result = CliRunner().invoke(cli, ["footprints", str(paths["navigation"]), "--camera", str(paths["camera"]),
                                      "--crs", "EPSG:32625", "-o", str(root / "s.gpkg"), "-q"])
    assert result.exit_code == 0, result.output
    return paths, root / "s.gpkg"


def test_frame_geotiff_on_the_mosaic_grid(survey, tmp_path):
    paths, _ = survey
    [tif] = frame_geotiffs(paths["navigation"], [3], tmp_path, "EPSG:32625", camera_path=paths["camera"],
                           pixel_size=0.02)
    assert tif.name == "frame_00003.tif"
    with rasterio.open(tif) as src:
        assert src.crs.to_epsg() == 32625
        assert src.res == pytest.approx((0.02, 0.02))
        # -tap alignment: the origin is a whole number of pixels.
        assert src.transform.c / 0.02 == pytest.approx(round(src.transform.c / 0.02), abs=1e-6)
        assert src.read_masks(1).any()
    mtime = tif.stat().st_mtime_ns
    frame_geotiffs(paths["navigation"], [3], tmp_path, "EPSG:32625", camera_path=paths["camera"])
    assert tif.stat().st_mtime_ns == mtime  # reused, not rebuilt


def test_frame_geotiff_unknown_index(survey, tmp_path):
    paths, _ = survey
    with pytest.raises(FrameError, match="frame index 42"):
        frame_geotiffs(paths["navigation"], [42], tmp_path, "EPSG:32625", camera_path=paths["camera"])


def test_cli_point_json(survey):
    paths, gpkg = survey
    x, y = float(paths["pose"]["x"][2]), float(paths["pose"]["y"][2])
    result = CliRunner().invoke(cli, ["frames", str(gpkg), "--point", str(x), str(y), "--json",
                                      "--navigation", str(paths["navigation"])])
    assert result.exit_code == 0, result.output
    found = json.loads(result.stdout)["frames"]
    assert found[0]["index"] == 2 and found[0]["distance_m"] == pytest.approx(0.0, abs=1e-6)
    assert found[0]["path"].endswith("frame_00002.png")
    assert [f["distance_m"] for f in found] == sorted(f["distance_m"] for f in found)


def test_cli_geotiff_dir(survey, tmp_path):
    paths, gpkg = survey
    result = CliRunner().invoke(cli, ["frames", str(gpkg), "--index", "1", "--json", "--frames-dir",
                                      str(tmp_path / "fr"), "--navigation", str(paths["navigation"]),
                                      "--camera", str(paths["camera"]), "-q"])
    assert result.exit_code == 0, result.output
    [f] = json.loads(result.stdout)["frames"]
    assert f["geotiff"] == str(tmp_path / "fr" / "frame_00001.tif")
    with rasterio.open(f["geotiff"]) as src:
        assert src.crs.to_epsg() == 32625  # taken from the GeoPackage


def test_the_old_geotiff_dir_flag_still_works_for_one_release_with_a_warning(survey, tmp_path):
    """``--geotiff-dir`` (now ``--frames-dir``, the name lsgis cog uses) writes the same GeoTIFF, warns once on
    stderr, and is hidden from ``--help``."""
    paths, gpkg = survey
    common = ["frames", str(gpkg), "--index", "1", "--json", "--navigation", str(paths["navigation"]),
              "--camera", str(paths["camera"]), "-q"]
    new = CliRunner().invoke(cli, [*common, "--frames-dir", str(tmp_path / "new")])
    old = CliRunner().invoke(cli, [*common, "--geotiff-dir", str(tmp_path / "old")])
    assert new.exit_code == old.exit_code == 0, old.output
    assert "--geotiff-dir is deprecated, use --frames-dir" in old.stderr and "deprecated" not in new.stderr
    name = "frame_00001.tif"
    with rasterio.open(tmp_path / "new" / name) as a, rasterio.open(tmp_path / "old" / name) as b:
        assert (a.read() == b.read()).all() and a.transform == b.transform
    shown = CliRunner().invoke(cli, ["frames", "--help"]).output
    assert "--frames-dir" in shown and "--geotiff-dir" not in shown


@pytest.mark.parametrize("args, message", [
    ([], "give one of --point"),
    (["--point", "0", "0", "--index", "1"], "got --point and --index"),
    (["--bbox", "1", "1", "0", "0"], "--bbox: give XMIN"),
    (["--wkt", "POLYGON ((0 0"], "--wkt: not a geometry"),
    (["--index", "1", "--frames-dir", "d"], "--frames-dir: needs --navigation"),
])
def test_cli_usage_errors(survey, args, message):
    _, gpkg = survey
    result = CliRunner().invoke(cli, ["frames", str(gpkg), *args])
    assert result.exit_code == 1
    assert message in result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("lsgis: error: ")


def test_frames_polygon_file_matches_the_same_box(tmp_path):
    """``--polygon FILE`` (here in EPSG:4326) finds what ``--bbox`` finds for the same area."""
    import json as _json

    import pyogrio.raw
    import pyproj
    import shapely
    from click.testing import CliRunner

    from lsgis.cli.main import cli
    from lsgis.testing.synth import SynthOptions, make_survey
    from lsgis.workflows import footprints_from_files

    s = make_survey(tmp_path / "s", SynthOptions(frames=12, width=96, height=64, altitude=3.0, spacing=0.8,
                                                  line_spacing=1.2))
    gpkg = tmp_path / "fp.gpkg"
    footprints_from_files(s["navigation"], gpkg, "EPSG:32625", camera_path=s["camera"])
    x0, y0 = 564300.5, 4127101.0
    box = (x0, y0, x0 + 0.6, y0 + 0.8)
    to_ll = pyproj.Transformer.from_crs("EPSG:32625", "EPSG:4326", always_xy=True)
    ring = [to_ll.transform(x, y) for x, y in [(box[0], box[1]), (box[2], box[1]), (box[2], box[3]),
                                                (box[0], box[3]), (box[0], box[1])]]
    poly = tmp_path / "area.gpkg"
    pyogrio.raw.write(str(poly), shapely.to_wkb(np.array([shapely.Polygon(ring)])), [], [], layer="area",
                      driver="GPKG", geometry_type="Polygon", crs="EPSG:4326")
    by_box = CliRunner().invoke(cli, ["frames", str(gpkg), "--bbox", *map(str, box), "--json", "-q"])
    by_poly = CliRunner().invoke(cli, ["frames", str(gpkg), "--polygon", str(poly), "--json", "-q"])
    assert by_box.exit_code == 0 and by_poly.exit_code == 0, by_poly.output
    a = [f["index"] for f in _json.loads(by_box.output)["frames"]]
    b = [f["index"] for f in _json.loads(by_poly.output)["frames"]]
    assert a and sorted(a) == sorted(b)
