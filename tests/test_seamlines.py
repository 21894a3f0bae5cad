"""The GeoPackage's seamlines, checked against the synthetic truth.

Poses cast by lsgis.testing.synth, with SciPy rotations.
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pyogrio
import pytest
import rasterio
import rasterio.features
import shapely
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.mosaic import engine
from lsgis.mosaic.parts import PART_SUFFIX
from lsgis.mosaic.seamlines import tolerance_m
from lsgis.products.query import find_frames
from lsgis.testing.synth import SynthOptions, make_survey, ray_cast_image_to_map
from lsgis.workflows import footprints_from_files, mosaic_from_files

# `make test-fast` skips these: whole mosaics, their seamlines checked against the truth.
pytestmark = pytest.mark.slow

PIXEL = 0.002
TOL = tolerance_m(PIXEL)
VALIDATE_GPKG = Path("/usr/lib/python3/dist-packages/osgeo_utils/samples/validate_gpkg.py")


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """Two lines of 30 frames, attitude and crab: several parts (8 tile rows each), seams across tiles."""
    return make_survey(tmp_path_factory.mktemp("seams"), SynthOptions(
        frames=60, width=96, height=64, altitude=3.0, spacing=0.6, line_spacing=1.3, frames_per_line=30,
        attitude_deg=2, crab_deg=5, truth=False))


def build(survey, out, **kw):
    return mosaic_from_files(survey["navigation"], out, crs="EPSG:32625", camera_path=survey["camera"],
                             pixel_size=PIXEL, **kw)


@pytest.fixture(scope="module")
def reference(survey, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "m.tif"
    build(survey, out, workers=1)
    return out


def read_seamlines(gpkg):
    meta, _, wkb, values = pyogrio.raw.read(gpkg, layer="seamlines")
    return shapely.from_wkb(wkb), dict(zip(meta["fields"], values)), meta


def read_footprints(gpkg):
    meta, _, wkb, values = pyogrio.raw.read(gpkg, layer="footprints")
    fields = dict(zip(meta["fields"], values))
    return dict(zip(fields["index"].tolist(), shapely.from_wkb(wkb)))


class Truth:
    """Which frame sees a ground point nearest its principal point, by brute force over every frame.

    Each frame's image -> map homography is cast from the true pose by
    :func:`lsgis.testing.synth.ray_cast_image_to_map` (SciPy's rotations, not
    :mod:`lsgis.core.geometry`); the nadir score is the squared distance from the
    principal point in focal lengths of the frame pixel's centre
    (``lsgis.mosaic.warp.nadir_score_image``): a frame pixel here covers a dozen
    mosaic pixels, so that rounding moves seams by more than a mosaic pixel.
    """

    def __init__(self, survey):
        nav = read_navigation(survey["navigation"])
        self.camera = read_camera(survey["camera"])
        pose = {"x": nav.x, "y": nav.y, "altitude": nav.altitude, "heading": nav.heading, "pitch": nav.pitch,
                "roll": nav.roll}
        casts = [ray_cast_image_to_map(self.camera, pose, k) for k in range(len(nav.x))]
        self.inv = np.array([np.linalg.inv(G.astype(float)) for G, _ in casts])
        self.centre = np.array([c for _, c in casts])

    def source(self, x, y):
        """Navigation index of the frame the nadir rule picks at (x, y), or -1."""
        c = self.camera
        d = np.column_stack([x - self.centre[:, 0], y - self.centre[:, 1], np.ones(len(self.centre))])
        p = np.einsum("kij,kj->ki", self.inv, d)
        u, v = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        # The score of the frame pixel the point falls in (its centre), as the mosaic samples it.
        score = ((np.floor(u) + 0.5 - c.cx) / c.fx) ** 2 + ((np.floor(v) + 0.5 - c.cy) / c.fy) ** 2
        score[~((u >= 0) & (u < c.width) & (v >= 0) & (v < c.height))] = np.inf
        return int(np.argmin(score)) if np.isfinite(score).any() else -1

    def settled(self, x, y, radius):
        """The source at (x, y) when the same at 8 points ``radius`` around it, else None."""
        k = self.source(x, y)
        angles = np.arange(8) * np.pi / 4
        same = all(self.source(x + radius * np.cos(a), y + radius * np.sin(a)) == k for a in angles)
        return k if same else None


@pytest.fixture(scope="module")
def truth(survey):
    return Truth(survey)


def test_seamlines_do_not_overlap(reference):
    seams, fields, meta = read_seamlines(reference.with_suffix(".gpkg"))
    assert meta["geometry_type"] == "MultiPolygon" and meta["crs"] == "EPSG:32625"
    assert list(meta["fields"]) == ["image", "index", "area_m2"]
    assert shapely.is_valid(seams).all() and len(seams) == len(set(fields["index"].tolist())) > 30
    a, b = shapely.STRtree(seams).query(seams, predicate="intersects")
    a, b = a[a < b], b[a < b]
    assert len(a) > len(seams) / 2  # neighbours touch
    overlap = shapely.area(shapely.intersection(seams[a], seams[b])).sum()
    assert overlap < 1e-9 * shapely.area(seams).sum()
    np.testing.assert_allclose(fields["area_m2"], shapely.area(seams))


def test_seamlines_union_to_the_mosaics_valid_area(reference):
    seams, _, _ = read_seamlines(reference.with_suffix(".gpkg"))
    with rasterio.open(reference) as src:
        mask = src.read_masks(1)
        valid = shapely.union_all([shapely.geometry.shape(g) for g, v in
                                   rasterio.features.shapes(mask, mask=mask > 0, transform=src.transform)])
    union = shapely.union_all(seams)
    assert union.area == pytest.approx(valid.area, rel=0.01)
    # Everything apart lies within the decimation's tolerance of the valid area's edge.
    assert shapely.difference(union, valid.buffer(TOL)).area < 1e-9
    assert shapely.difference(valid, union.buffer(TOL)).area < 1e-9


def test_each_seamline_lies_in_its_frames_footprint(reference):
    gpkg = reference.with_suffix(".gpkg")
    seams, fields, _ = read_seamlines(gpkg)
    footprints = read_footprints(gpkg)
    for seam, index in zip(seams, fields["index"]):
        assert shapely.difference(seam, footprints[int(index)].buffer(TOL)).area < 1e-9


def test_the_seamline_holding_a_point_is_the_nadir_frame(reference, truth, rng):
    seams, fields, _ = read_seamlines(reference.with_suffix(".gpkg"))
    x0, y0, x1, y1 = shapely.union_all(seams).bounds
    tree = shapely.STRtree(seams)
    checked = 0
    for x, y in zip(rng.uniform(x0, x1, 600), rng.uniform(y0, y1, 600)):
        k = truth.settled(x, y, 2 * TOL)
        if k is None:
            continue  # near a seam or a footprint's edge
        holding = tree.query(shapely.Point(x, y), predicate="covered_by")
        assert [int(fields["index"][h]) for h in holding] == ([k] if k >= 0 else [])
        checked += k >= 0
    assert checked > 150


def test_frames_marks_the_frame_the_pixel_came_from(reference, truth, rng):
    """Also near seams: there the blend rule decides, exactly, not the seamline's decimated edge."""
    gpkg = reference.with_suffix(".gpkg")
    seams, fields, _ = read_seamlines(gpkg)
    checked = near = 0
    pairs = [(i, j) for i, j in zip(*shapely.STRtree(seams).query(seams, predicate="intersects")) if i < j]
    for i, j in pairs[:16]:
        # Points on a shared seam (a line) and off it by less than the tolerance.
        line = shapely.intersection(shapely.boundary(seams[i]), shapely.boundary(seams[j]))
        if line.length == 0:
            continue
        for t in rng.uniform(0, 1, 2):
            p = line.interpolate(t, normalized=True)
            x, y = p.x + rng.uniform(-TOL, TOL), p.y + rng.uniform(-TOL, TOL)
            k = truth.settled(x, y, PIXEL)  # a pixel off the true seam: the mosaic's pixel agrees
            if k is None or k < 0:
                continue
            found = find_frames(gpkg, shapely.Point(x, y))
            assert [f["index"] for f in found if f["taken_from"]] == [k]
            checked += 1
            near += line.distance(shapely.Point(x, y)) < TOL
    assert checked > 12 and near > 12


def test_frames_json_carries_taken_from(reference, truth, rng):
    gpkg = reference.with_suffix(".gpkg")
    seams, _, _ = read_seamlines(gpkg)
    x0, y0, x1, y1 = shapely.union_all(seams).bounds
    runner = CliRunner()
    for x, y in zip(rng.uniform(x0, x1, 50), rng.uniform(y0, y1, 50)):
        k = truth.settled(x, y, 2 * TOL)
        if k is not None and k >= 0:
            break
    res = runner.invoke(cli, ["frames", str(gpkg), "--point", str(x), str(y), "--json"])
    assert res.exit_code == 0, res.output
    found = json.loads(res.output)["frames"]
    assert [f["index"] for f in found if f["taken_from"] is True] == [k]
    assert all(f["taken_from"] is False for f in found if f["index"] != k) and len(found) >= 2
    human = runner.invoke(cli, ["frames", str(gpkg), "--point", str(x), str(y)])
    marked = [line for line in human.output.splitlines() if line.endswith("<- mosaic")]
    assert len(marked) == 1 and int(marked[0].split()[0]) == k


def test_a_geopackage_without_seamlines_still_answers(survey, reference, tmp_path):
    gpkg = tmp_path / "fp.gpkg"
    footprints_from_files(survey["navigation"], gpkg, "EPSG:32625", camera_path=survey["camera"])
    assert "seamlines" not in [name for name, _ in pyogrio.list_layers(gpkg)]
    seams, _, _ = read_seamlines(reference.with_suffix(".gpkg"))
    p = shapely.Point(*seams[len(seams) // 2].representative_point().coords[0])
    found = find_frames(gpkg, p)
    assert found and all(f["taken_from"] is None for f in found)
    res = CliRunner().invoke(cli, ["frames", str(gpkg), "--point", str(p.x), str(p.y), "--json"])
    assert res.exit_code == 0 and all(f["taken_from"] is None for f in json.loads(res.output)["frames"])


def test_an_area_lists_the_frames_it_was_taken_from(reference):
    gpkg = reference.with_suffix(".gpkg")
    seams, fields, _ = read_seamlines(gpkg)
    area = seams[len(seams) // 2].representative_point().buffer(0.05)
    taken = {f["index"] for f in find_frames(gpkg, area) if f["taken_from"]}
    assert taken == {int(i) for i, s in zip(fields["index"], seams) if s.intersects(area)}
    assert 1 <= len(taken) < len(find_frames(gpkg, area))


def test_geopackage_validates(reference):
    if not VALIDATE_GPKG.exists():  # make test installs it (Debian's QGIS brings python3-gdal)
        pytest.fail(f"GDAL's {VALIDATE_GPKG} is not installed: apt-get install python3-gdal", pytrace=False)
    res = subprocess.run(["/usr/bin/python3", str(VALIDATE_GPKG), str(reference.with_suffix(".gpkg"))],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_skipped_frame_has_no_seamline(small_survey, tmp_path):
    bad = Path(small_survey["dir"]) / "images" / "frame_00005.png"
    bad.write_bytes(b"not a png")
    out = tmp_path / "m.tif"
    with pytest.warns(Warning):
        mosaic_from_files(small_survey["navigation"], out, crs="EPSG:32625", camera_path=small_survey["camera"],
                          skip_bad_frames=True)
    _, fields, _ = read_seamlines(out.with_suffix(".gpkg"))
    assert 5 not in fields["index"].tolist() and len(fields["index"]) >= 8
    assert str(fields["image"][0]).startswith("images/frame_")


def _same(a, b):
    sa, fa, _ = read_seamlines(a.with_suffix(".gpkg"))
    sb, fb, _ = read_seamlines(b.with_suffix(".gpkg"))
    assert fa["index"].tolist() == fb["index"].tolist()
    assert shapely.equals_exact(sa, sb, 0.0).all()


@pytest.mark.slow
def test_two_workers_give_the_same_seamlines(survey, reference, tmp_path):
    build(survey, tmp_path / "two.tif", workers=2)
    _same(reference, tmp_path / "two.tif")


@pytest.mark.slow
def test_resume_reuses_the_parts_seamlines(survey, reference, tmp_path):
    out = tmp_path / "m.tif"
    calls = []

    def interrupt(fraction, message):
        calls.append(message)
        if message.startswith("compositing: 2/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build(survey, out, workers=1, progress=interrupt)
    folder = engine.work_folder(out)
    kept = sorted(folder.glob("part*" + engine.MARKER))
    assert len(kept) == 2 and len(list(folder.glob("part*" + PART_SUFFIX))) == 2
    messages = []
    build(survey, out, workers=1, resume=True, progress=lambda f, m: messages.append(m))
    assert any("(2 reused)" in m for m in messages)
    _same(reference, out)
