"""lsgis.products.gpkg: the survey GeoPackage read back with pyogrio and rasterio."""

import sqlite3

import numpy as np
import pyogrio
import pyogrio.raw
import pyproj
import pytest
import rasterio
import shapely
from rasterio.windows import Window

from lsgis.errors import CancelledError, OutputError
from lsgis.products import gpkg
from lsgis.products.gpkg import write_gpkg

UTM31 = pyproj.CRS.from_epsg(32631)
E0, N0 = 500000.0, 6000000.0


def rectangles(centres, width, height, heading_deg=0.0):
    """Footprints TL, TR, BR, BL (clockwise on the map) of rotated rectangles."""
    centres = np.asarray(centres, dtype=float)
    local = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * [width / 2, height / 2]
    h = np.radians(np.broadcast_to(heading_deg, len(centres)))
    # Heading turns clockwise from north: east' = e cos h + n sin h, north' = -e sin h + n cos h.
    rot = np.stack([np.stack([np.cos(h), np.sin(h)], -1), np.stack([-np.sin(h), np.cos(h)], -1)], -2)
    return centres[:, None, :] + np.einsum("nij,kj->nki", rot, local)


def attributes(centres, **extra):
    n = len(centres)
    attrs = dict(image=[f"frame_{i:04d}.jpg" for i in range(n)], index=np.arange(n),
                 x=centres[:, 0], y=centres[:, 1], altitude=np.full(n, 2.5),
                 heading=np.linspace(0, 90, n), pitch=np.full(n, 1.5), roll=np.full(n, -0.5),
                 area_m2=np.full(n, 6.0))
    attrs.update(extra)
    return attrs


def shoelace(corners):
    """Area of one polygon by the shoelace formula, written out.

    Relative to the first corner: on raw UTM coordinates the products are
    ~1e12 and their difference loses the digits the test compares.
    """
    corners = np.asarray(corners) - corners[0]
    total = 0.0
    for k in range(len(corners)):
        (x1, y1), (x2, y2) = corners[k], corners[(k + 1) % len(corners)]
        total += x1 * y2 - x2 * y1
    return abs(total) / 2


def read_coverage(path):
    with rasterio.open(f"GPKG:{path}:coverage") as src:
        return src.read(1), src.transform, src


def brute_force_coverage(footprints, transform, shape):
    """Count, at every cell centre, the footprints that contain it."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    x = transform.c + (cols + 0.5) * transform.a
    y = transform.f + (rows + 0.5) * transform.e
    counts = np.zeros(shape, dtype=int)
    for corners in footprints:
        counts += shapely.contains_xy(shapely.Polygon(corners), x, y)
    return counts


def random_survey(seed, n, spread):
    rng = np.random.default_rng(seed)
    centres = np.array([E0, N0]) + rng.uniform(0, spread, size=(n, 2))
    footprints = rectangles(centres, 3.0, 2.0, rng.uniform(0, 360, n))
    return centres, footprints


# --- footprints ------------------------------------------------------------


def test_footprints_round_trip(tmp_path):
    centres = np.array([[E0 + 10, N0 + 10], [E0 + 12, N0 + 10.5], [E0 + 14, N0 + 11]])
    fp = rectangles(centres, 3.0, 2.0, [0.0, 30.0, 200.0])
    images = ["dive 1/IMG 0001.jpg", "dive 1/IMG 0002 é ñ 海底.jpg", r"C:\d\x.jpg"]
    attrs = attributes(centres, image=images, index=np.array([4, 7, 9]),
                       area_m2=np.array([shoelace(c) for c in fp]))
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, fp, attrs, centres)

    meta, _, geometry, values = pyogrio.raw.read(path, layer="footprints")
    assert meta["geometry_type"] == "Polygon"
    assert meta["crs"] == "EPSG:32631"
    assert len(geometry) == 3
    fields = dict(zip(meta["fields"], values))
    assert list(meta["fields"]) == ["image", "index", "x", "y", "altitude", "heading",
                                    "pitch", "roll", "area_m2"]
    assert list(fields["image"]) == images
    np.testing.assert_array_equal(fields["index"], [4, 7, 9])
    for name in ("x", "y", "altitude", "heading", "pitch", "roll", "area_m2"):
        np.testing.assert_array_equal(fields[name], attrs[name], err_msg=name)

    polygons = shapely.from_wkb(geometry)
    assert shapely.is_valid(polygons).all()
    for poly, corners in zip(polygons, fp):
        ring = np.asarray(poly.exterior.coords)
        np.testing.assert_array_equal(ring[0], ring[-1])  # closed
        assert poly.exterior.is_ccw
        # The input runs clockwise, so it comes back reversed, still from TL.
        np.testing.assert_array_equal(ring[:-1], corners[[0, 3, 2, 1]])
        assert poly.area == pytest.approx(shoelace(corners), rel=1e-12)
        assert poly.area == pytest.approx(6.0, rel=1e-9)


def test_counter_clockwise_footprint_kept_as_given(tmp_path):
    centres = np.array([[E0 + 5, N0 + 5]])
    fp = rectangles(centres, 4.0, 2.0) * [-1, 1] + [2 * (E0 + 5), 0]  # mirrored: CCW
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, fp, attributes(centres), centres)
    _, _, geometry, _ = pyogrio.raw.read(path, layer="footprints")
    ring = np.asarray(shapely.from_wkb(geometry[0]).exterior.coords)
    np.testing.assert_array_equal(ring[:-1], fp[0])


def test_extra_attributes_become_fields(tmp_path):
    centres = np.array([[E0, N0], [E0 + 1, N0]])
    attrs = attributes(centres, quality=np.array([0.5, np.nan]), station=["A", "B 2"],
                       sharp=np.array([True, False]))
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attrs, centres)
    meta, _, _, values = pyogrio.raw.read(path, layer="footprints")
    fields = dict(zip(meta["fields"], values))
    assert list(meta["fields"])[-3:] == ["quality", "station", "sharp"]
    assert fields["quality"][0] == 0.5 and np.isnan(fields["quality"][1])  # NaN -> null
    assert list(fields["station"]) == ["A", "B 2"]
    assert list(fields["sharp"]) == [True, False]


def test_crs_without_epsg_code_round_trips(tmp_path):
    local = pyproj.CRS.from_proj4("+proj=tmerc +lat_0=43.1 +lon_0=5.9 +k=1 +x_0=0 +y_0=0 "
                                  "+ellps=WGS84 +units=m +no_defs")
    assert local.to_epsg() is None
    centres = np.array([[10.0, 20.0], [11.0, 20.0]])
    path = tmp_path / "s.gpkg"
    write_gpkg(path, local, rectangles(centres, 2, 2), attributes(centres), centres)
    meta, *_ = pyogrio.raw.read(path, layer="footprints")
    assert pyproj.CRS.from_user_input(meta["crs"]).equals(local, ignore_axis_order=True)
    with rasterio.open(f"GPKG:{path}:coverage") as src:
        assert pyproj.CRS.from_wkt(src.crs.to_wkt()).equals(local, ignore_axis_order=True)


# --- time --------------------------------------------------------------------


def test_time_written_as_utc_datetime(tmp_path):
    centres = np.array([[E0, N0], [E0 + 1, N0], [E0 + 2, N0]])
    seconds = np.array([1700000000.5, 1700000001.25, np.nan])
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres, time=seconds), centres)
    meta, _, _, values = pyogrio.raw.read(path, layer="footprints")
    fields = dict(zip(meta["fields"], values))
    assert meta["ogr_types"][list(meta["fields"]).index("time")] == "OFTDateTime"
    assert list(meta["fields"]).index("time") == 2  # after image, index
    np.testing.assert_array_equal(
        fields["time"][:2], np.array(["2023-11-14T22:13:20.500", "2023-11-14T22:13:21.250"],
                                     dtype="datetime64[ms]"))
    assert np.isnat(fields["time"][2])
    # Stored with a UTC designator, not as a naive local time.
    with sqlite3.connect(path) as db:
        stored = [t for (t,) in db.execute("select time from footprints order by fid")]
    assert stored[:2] == ["2023-11-14T22:13:20.500Z", "2023-11-14T22:13:21.250Z"]
    assert stored[2] is None


@pytest.mark.parametrize("time", ["absent", None])
def test_no_time_field_without_times(tmp_path, time):
    centres = np.array([[E0, N0], [E0 + 1, N0]])
    attrs = attributes(centres) if time == "absent" else attributes(centres, time=None)
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attrs, centres)
    meta, *_ = pyogrio.raw.read(path, layer="footprints")
    assert "time" not in meta["fields"]


# --- track -------------------------------------------------------------------


def read_track(path):
    meta, _, geometry, values = pyogrio.raw.read(path, layer="track")
    assert meta["geometry_type"] == "LineString"
    return shapely.from_wkb(geometry), dict(zip(meta["fields"], values))


def test_track_splits_at_a_jump(tmp_path):
    # 1 m steps, then a 100 m jump: gap = max(10 * 1 m, 5 m) = 10 m.
    x = np.concatenate([np.arange(10.0), 109 + np.arange(10.0)])
    centres = np.column_stack([E0 + x, np.full(20, N0)])
    index = np.arange(20) + 100  # navigation rows, not positions in the arrays
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres, index=index), centres)
    lines, fields = read_track(path)
    assert len(lines) == 2
    np.testing.assert_array_equal(fields["first_index"], [100, 110])
    np.testing.assert_array_equal(fields["last_index"], [109, 119])
    np.testing.assert_array_equal(fields["frames"], [10, 10])
    np.testing.assert_allclose(fields["length_m"], [9.0, 9.0])
    np.testing.assert_array_equal(np.asarray(lines[0].coords), centres[:10])
    np.testing.assert_array_equal(np.asarray(lines[1].coords), centres[10:])


@pytest.mark.parametrize("step, jump, pieces", [
    (1.0, 9.9, 1),    # below 10 x median step: one line
    (1.0, 10.1, 2),
    (0.1, 4.9, 1),    # 10 x median is 1 m, but the gap is at least 5 m
    (0.1, 5.1, 2),
])
def test_track_gap_threshold(tmp_path, step, jump, pieces):
    x = np.concatenate([np.arange(10) * step, 9 * step + jump + np.arange(10) * step])
    centres = np.column_stack([E0 + x, np.full(20, N0)])
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres), centres)
    lines, _ = read_track(path)
    assert len(lines) == pieces


def test_track_drops_single_frame_segments(tmp_path):
    x = np.concatenate([np.arange(5.0), [100.0], 200 + np.arange(5.0)])
    centres = np.column_stack([E0 + x, np.full(11, N0)])
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres), centres)
    lines, fields = read_track(path)
    np.testing.assert_array_equal(fields["first_index"], [0, 6])
    np.testing.assert_array_equal(fields["last_index"], [4, 10])


@pytest.mark.parametrize("centres", [
    np.array([[E0, N0]]),                                 # one frame
    np.full((3, 2), [E0, N0]),                             # a camera that never moved
])
def test_track_without_segments_is_an_empty_line_layer(tmp_path, centres):
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres), centres)
    info = pyogrio.read_info(path, layer="track")
    assert info["geometry_type"] == "LineString"
    assert info["features"] == 0
    assert list(info["fields"]) == ["first_index", "last_index", "frames", "length_m"]
    assert pyogrio.read_info(path, layer="footprints")["features"] == len(centres)


# --- coverage ----------------------------------------------------------------


def test_coverage_of_two_overlapping_squares(tmp_path):
    # [0.25, 10.25]^2 and [5.25, 15.25]^2 past (E0, N0): the 1 m grid snaps
    # to whole metres, so no cell centre sits on an edge.
    a = np.array([[0.25, 10.25], [10.25, 10.25], [10.25, 0.25], [0.25, 0.25]])
    fp = np.array([a, a + 5.0]) + [E0, N0]
    centres = fp.mean(axis=1)
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, fp, attributes(centres), centres, coverage_cell=1.0)
    counts, transform, src = read_coverage(path)

    assert src.dtypes == ("uint16",)
    assert src.nodata is None
    assert src.crs.to_epsg() == 32631
    assert tuple(transform)[:6] == (1.0, 0.0, E0, 0.0, -1.0, N0 + 16.0)
    assert counts.shape == (16, 16)
    expected = np.zeros((16, 16), dtype=np.uint16)
    expected[6:16, 0:10] += 1   # a: columns of x 0..10, rows of y 10..0
    expected[1:11, 5:15] += 1   # b: columns of x 5..15, rows of y 15..5
    np.testing.assert_array_equal(counts, expected)
    assert (counts == 2).sum() == 25
    assert (counts == 1).sum() == 150
    assert (counts == 0).sum() == 256 - 175


def test_coverage_of_rotated_footprints_matches_brute_force(tmp_path):
    centres, fp = random_survey(seed=1, n=12, spread=6.0)
    path = tmp_path / "s.gpkg"
    write_gpkg(path, UTM31, fp, attributes(centres), centres, coverage_cell=0.1)
    counts, transform, _ = read_coverage(path)
    # Origin on the 0.1 m lattice, extent just covering the footprints.
    assert transform.c / 0.1 == pytest.approx(round(transform.c / 0.1), abs=1e-6)
    assert transform.f / 0.1 == pytest.approx(round(transform.f / 0.1), abs=1e-6)
    assert transform.c <= fp[..., 0].min() < transform.c + 0.1
    assert transform.f - 0.1 < fp[..., 1].max() <= transform.f
    assert counts.max() >= 3  # the test means something: frames overlap
    np.testing.assert_array_equal(counts, brute_force_coverage(fp, transform, counts.shape))


@pytest.mark.parametrize("window", [7, 32])
def test_coverage_in_windows_matches_brute_force(tmp_path, monkeypatch, window):
    centres, fp = random_survey(seed=2, n=30, spread=20.0)
    path = tmp_path / "s.gpkg"
    monkeypatch.setattr(gpkg, "COVERAGE_WINDOW", window)
    write_gpkg(path, UTM31, fp, attributes(centres), centres, coverage_cell=0.25)
    counts, transform, _ = read_coverage(path)
    assert counts.shape[0] > 2 * window and counts.shape[1] > 2 * window  # many windows
    np.testing.assert_array_equal(counts, brute_force_coverage(fp, transform, counts.shape))


@pytest.mark.slow
def test_coverage_saturates_instead_of_wrapping():
    # 70000 copies of one square over a 1-cell window: the count stops at 65535.
    fp = np.repeat(np.array([[[0.2, 0.8], [0.8, 0.8], [0.8, 0.2], [0.2, 0.2]]]), 70000, axis=0)
    polygons = gpkg.footprint_polygons(fp)
    bounds = np.column_stack([fp[..., 0].min(1), fp[..., 1].min(1), fp[..., 0].max(1), fp[..., 1].max(1)])
    transform, width, height = gpkg.coverage_grid(fp, 1.0)
    counts = gpkg.count_window(polygons, bounds, transform, Window(0, 0, width, height))
    assert counts.dtype == np.uint16
    np.testing.assert_array_equal(counts, [[65535]])


# --- progress, errors, files -----------------------------------------------


def test_progress_rises_to_one(tmp_path, monkeypatch):
    centres, fp = random_survey(seed=3, n=10, spread=10.0)
    monkeypatch.setattr(gpkg, "COVERAGE_WINDOW", 16)
    calls = []
    write_gpkg(tmp_path / "s.gpkg", UTM31, fp, attributes(centres), centres,
               coverage_cell=0.2, progress=lambda f, m: calls.append((f, m)))
    fractions = [f for f, _ in calls]
    assert 4 <= len(calls) <= 20
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b > a for a, b in zip(fractions, fractions[1:]))
    assert all(isinstance(m, str) and m for _, m in calls)


@pytest.mark.parametrize("stop_at", [0.0, 0.2, 0.5])
def test_progress_error_propagates_and_removes_the_file(tmp_path, monkeypatch, stop_at):
    centres, fp = random_survey(seed=4, n=10, spread=10.0)
    monkeypatch.setattr(gpkg, "COVERAGE_WINDOW", 16)

    def cancel(fraction, message):
        if fraction >= stop_at:
            raise CancelledError("stop")

    path = tmp_path / "s.gpkg"
    with pytest.raises(CancelledError):
        write_gpkg(path, UTM31, fp, attributes(centres), centres, coverage_cell=0.2, progress=cancel)
    assert list(tmp_path.iterdir()) == []


def test_gdal_failure_is_an_output_error_naming_the_path(tmp_path):
    centres = np.array([[E0, N0], [E0 + 1, N0]])
    path = tmp_path / "missing" / "s.gpkg"
    with pytest.raises(OutputError, match="missing/s.gpkg"):
        write_gpkg(path, UTM31, rectangles(centres, 2, 2), attributes(centres), centres)


def test_existing_file_is_replaced(tmp_path):
    path = tmp_path / "s.gpkg"
    big = np.array([[E0, N0], [E0 + 1, N0], [E0 + 2, N0]])
    write_gpkg(path, UTM31, rectangles(big, 2, 2), attributes(big), big)
    small = big[:1] + 50
    write_gpkg(path, UTM31, rectangles(small, 2, 2), attributes(small), small, coverage_cell=1.0)
    assert pyogrio.read_info(path, layer="footprints")["features"] == 1
    counts, _, _ = read_coverage(path)
    np.testing.assert_array_equal(counts, np.ones((2, 2)))


def test_inconsistent_inputs_are_value_errors(tmp_path):
    centres = np.array([[E0, N0], [E0 + 1, N0]])
    fp = rectangles(centres, 2, 2)
    with pytest.raises(ValueError, match="altitude"):
        write_gpkg(tmp_path / "a.gpkg", UTM31, fp, attributes(centres, altitude=[1.0]), centres)
    with pytest.raises(ValueError, match="centres"):
        write_gpkg(tmp_path / "b.gpkg", UTM31, fp, attributes(centres), centres[:1])
    bowtie = fp.copy()
    bowtie[1] = bowtie[1][[0, 2, 1, 3]]
    with pytest.raises(ValueError, match="frame \\[1\\]"):
        write_gpkg(tmp_path / "c.gpkg", UTM31, bowtie, attributes(centres), centres)
    assert list(tmp_path.iterdir()) == []
