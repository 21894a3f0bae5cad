"""Mosaics over relief (``lsgis cog --dem``) on synthetic surveys with a scarp, against their ground truth.

The truth is the renderer's: each measured mosaic pixel is followed back into
its frame through lsgis's geometry and forward along the synthetic camera's
own ray onto the true terrain (:func:`lsgis.testing.quality.pixel_ground_error`).
"""

from __future__ import annotations

import json

import numpy as np
import pyogrio
import pytest
import rasterio
import shapely
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.core.coverage import survey_grid
from lsgis.core.relief import TerrainModel, border_pixels
from lsgis.core.survey import Relief, prepare_survey
from lsgis.errors import ReliefWarning
from lsgis.io.camera import read_camera
from lsgis.io.dem import DemSource, load_relief
from lsgis.io.navigation import read_navigation
from lsgis.mosaic.compositor import write_frame_geotiffs
from lsgis.mosaic.engine import Job, job_fingerprint
from lsgis.products.bathymetry import soundings_from_navigation, write_bathymetry
from lsgis.testing.quality import composite, pixel_ground_error
from lsgis.testing.synth import frame_rays, make_survey, realistic_options

UTM = rasterio.crs.CRS.from_epsg(32625)


@pytest.fixture(scope="module")
def scarp(tmp_path_factory):
    """A lamp-lit colour survey over 1 m of relief (hills and a scarp) at 4 m, a DVL's altitude, depth logged."""
    out = tmp_path_factory.mktemp("scarp")
    paths = make_survey(out, realistic_options(frames=36, width=240, height=160, altitude=4.0, relief=1.0,
                                               altimeter="dvl", jpeg_quality=None, noise=0.0))
    nav, cam = read_navigation(out / "navigation.txt"), read_camera(out / "camera.json")
    return paths, nav, cam


def _errors(paths, survey, grid):
    _, _, labels = composite(survey, grid, "nadir")
    return pixel_ground_error(survey, grid, labels, paths["scene"], paths["pose"], step=3) / grid.pixel_size


@pytest.fixture(scope="module")
def measured(scarp):
    paths, nav, cam = scarp
    flat = prepare_survey(nav, cam)
    grid = survey_grid(flat)
    no_depth = nav.subset(np.arange(len(nav)))
    no_depth.depth = None
    runs = {"flat": flat}
    runs["dem, depth"] = prepare_survey(nav, cam, relief=load_relief(paths["dem"], UTM, nav, cam))
    for altimeter in ("dvl", "vertical"):
        relief = load_relief(DemSource(paths["dem"], altimeter=altimeter), UTM, no_depth, cam)
        runs[f"dem, altitude ({altimeter})"] = prepare_survey(no_depth, cam, relief=relief)
    return grid, {name: _errors(paths, s, grid) for name, s in runs.items()}, runs


def test_dem_projection_is_within_a_tenth_of_a_pixel(measured, capsys):
    """The issue's target with the true DEM: <= 0.1 px median, <= 0.5 px p95 where the ground is seen;
    flat projection misses it by far (the scarp and hills move ground points by centimetres)."""
    grid, errors, _ = measured
    with capsys.disabled():
        print(f"\n  1 m relief at 4 m, {grid.pixel_size * 1e3:.1f} mm pixels: error median / p95 / max, px")
        for name, e in errors.items():
            print(f"    {name:24s} {np.median(e):7.3f} {np.percentile(e, 95):7.3f} {e.max():7.2f}  ({len(e)} px)")
    for name in ("dem, depth", "dem, altitude (dvl)"):
        e = errors[name]
        assert len(e) > 50_000
        assert np.median(e) <= 0.1 and np.percentile(e, 95) <= 0.5, name
    assert np.percentile(errors["flat"], 95) > 3.0  # the relief is there to be corrected
    # The altimeter matters: read as a vertical range, a DVL's altitude is barely better than flat.
    assert np.percentile(errors["dem, altitude (vertical)"], 95) > 10 * np.percentile(errors["dem, depth"], 95)


def test_footprints_are_the_true_ray_terrain_outline(scarp, measured):
    """Every footprint vertex within 1 px of where the true camera's border ray meets the true terrain."""
    paths, nav, cam = scarp
    grid, _, runs = measured
    scene, pose = paths["scene"], paths["pose"]
    uv = border_pixels(cam)
    worst = 0.0
    for name in ("dem, depth", "dem, altitude (dvl)"):
        survey = runs[name]
        for p in range(len(survey)):
            k = int(survey.index[p])
            centre, rays, _, _ = frame_rays(scene.opts, cam, pose, k, (uv[:, 0] - cam.cx) / cam.fx,
                                            (uv[:, 1] - cam.cy) / cam.fy)
            hits = centre + scene.intersect(centre, rays)[:, None] * rays
            worst = max(worst, float(np.hypot(*(hits[:, :2] - survey.footprints[p]).T).max()))
    assert worst <= grid.pixel_size, f"{worst * 1e3:.1f} mm"


def test_a_level_dem_mosaics_like_the_flat_seafloor(scarp):
    """A DEM of one level, at the depth the flat plane is at: the remap path agrees with the homography's."""
    paths, nav, cam = scarp
    flat_nav = nav.subset(np.arange(len(nav)))
    flat_nav.depth = 1700.0 - (flat_nav.altitude + 0.0)  # the plane at elevation -1700
    level = Relief(TerrainModel(np.full((4, 4), -1700.0), -1e3, 1e3, 500.0))
    flat = prepare_survey(flat_nav, cam)
    grid = survey_grid(flat)
    a, va, _ = composite(flat, grid, "nadir")
    b, vb, _ = composite(prepare_survey(flat_nav, cam, relief=level), grid, "nadir")
    both = va & vb
    assert (va ^ vb).sum() <= 0.002 * both.sum()  # edge pixels: the mask rounds the same way to 1/32 px
    diff = np.abs(a - b)[:, both]
    assert np.median(diff) == 0 and np.percentile(diff, 99.9) <= 2


def test_cog_with_a_dem_end_to_end(scarp, tmp_path):
    paths, nav, cam = scarp
    out = tmp_path / "m.tif"
    r = CliRunner().invoke(cli, ["cog", str(paths["navigation"]), "--camera", str(paths["camera"]),
                                 "--crs", "EPSG:32625", "--dem", str(paths["dem"]), "--blend", "nadir",
                                 "--no-correction", "--frames-dir", str(tmp_path / "frames"), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    result = json.loads(r.stdout)
    assert result["frames_used"] == len(nav)
    assert result["relief"]["dem"] == str(paths["dem"]) and result["relief"]["camera_height"] == "depth"
    assert -1703 < result["relief"]["elevation_range"][0] < result["relief"]["elevation_range"][1] < -1697
    _, _, wkb, _ = pyogrio.raw.read(result["gpkg"], layer="footprints")
    polygons = shapely.from_wkb(wkb)
    assert len(polygons) == len(nav)
    assert all(len(shapely.get_coordinates(g)) == 33 for g in polygons)  # 32 border hits, closed
    assert len(list((tmp_path / "frames").glob("*.tif"))) == len(nav)


def test_frame_geotiffs_hold_the_mosaics_pixels_over_relief(scarp, measured, tmp_path):
    """Each frame GeoTIFF (--frames-dir) is the mosaic's warp of that frame: equal where the mosaic took it."""
    _, _, runs = measured
    survey = runs["dem, depth"]
    grid = survey_grid(runs["flat"])
    data, valid, labels = composite(survey, grid, "nadir")
    written = write_frame_geotiffs(survey, grid, tmp_path, UTM, positions=range(0, len(survey), 5))
    checked = 0
    for path, p in zip(written, range(0, len(survey), 5)):
        with rasterio.open(path) as f:
            c0 = round((f.bounds.left - grid.x0) / grid.pixel_size)
            r0 = round((grid.y0 - f.bounds.top) / grid.pixel_size)
            frame = f.read()
            sl = (slice(r0, r0 + f.height), slice(c0, c0 + f.width))
            mine = labels[sl] == p
            assert mine.sum() > 100
            np.testing.assert_array_equal(frame[:, mine], data[(slice(None),) + sl][:, mine])
            checked += 1
    assert checked >= 5


@pytest.mark.parametrize("case", ["not a raster", "no convention", "no coverage"])
def test_bad_dem_is_one_line_and_writes_nothing(scarp, tmp_path, case):
    paths, _, _ = scarp
    dem = tmp_path / "dem.tif"
    if case == "not a raster":
        dem.write_text("not a raster\n")
        want = "not a raster"
    else:
        with rasterio.open(paths["dem"]) as src:
            profile, z = src.profile, src.read(1)
        if case == "no coverage":
            t = profile["transform"]
            profile["transform"] = rasterio.Affine(t.a, t.b, t.c + 1e5, t.d, t.e, t.f)
            want = "no data under the survey"
        else:
            want = "--dem-depth-positive"
        with rasterio.open(dem, "w", **profile) as dst:
            dst.write(z, 1)
            if case == "no coverage":
                dst.update_tags(LSGIS_DEM_CONVENTION="elevation")
    out = tmp_path / "m.tif"
    r = CliRunner().invoke(cli, ["cog", str(paths["navigation"]), "--camera", str(paths["camera"]), "--crs",
                                 "EPSG:32625", "--dem", str(dem), "-o", str(out)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(dem) in lines[0] and want in lines[0], r.output
    assert "Traceback" not in r.output
    assert not out.exists() and not list(tmp_path.glob("m.*"))


def test_workers_give_the_same_mosaic_over_relief(scarp, tmp_path):
    """--workers 2 (the frames in worker processes) gives the one-process mosaic's pixels over a DEM."""
    paths, _, _ = scarp
    base = ["cog", str(paths["navigation"]), "--camera", str(paths["camera"]), "--crs", "EPSG:32625",
            "--dem", str(paths["dem"]), "-q"]
    pixels = []
    for name, extra in (("one", []), ("two", ["--workers", "2"])):
        r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / f"{name}.tif")] + extra)
        assert r.exit_code == 0, r.output
        with rasterio.open(tmp_path / f"{name}.tif") as src:
            pixels.append((src.read(), src.dataset_mask()))
    np.testing.assert_array_equal(pixels[0][0], pixels[1][0])
    np.testing.assert_array_equal(pixels[0][1], pixels[1][1])


def test_resume_tells_terrains_apart(scarp, measured):
    """A resumed run reuses parts only of the same job: a different terrain (or none) is another job."""
    paths, nav, cam = scarp
    grid, _, runs = measured
    t = runs["dem, depth"].relief.terrain
    lower = Relief(TerrainModel(t.z - 0.01, t.x0, t.y0, t.cell))
    surveys = [runs["flat"], runs["dem, depth"], prepare_survey(nav, cam, relief=lower)]
    prints = {job_fingerprint(Job(s, grid, UTM, "nadir", False, "f"), b"nav") for s in surveys}
    assert len(prints) == 3
    again = prepare_survey(nav, cam, relief=runs["dem, depth"].relief)
    assert job_fingerprint(Job(again, grid, UTM, "nadir", False, "f"), b"nav") in prints


def test_a_dem_from_lsgis_bathymetry_errs_only_by_its_own_error_along_the_ray(scarp, measured, tmp_path):
    """(c) of the issue: with the DEM lsgis bathymetry grids from the survey's own depth and altitude, a pixel
    is off by no more than the DEM's error carried along its ray: tan(theta) |dz| / (1 - s tan(theta)), s the
    steepest true slope between where the mosaic puts it and where it is (0.1 px allowed for interpolation)."""
    paths, nav, cam = scarp
    grid, _, _ = measured
    dem = tmp_path / "bathymetry.tif"
    write_bathymetry(dem, UTM, soundings_from_navigation(nav, cam), cell=0.1)
    # The grid stops short of the footprints' edges (max_distance from the track): filled, and said.
    with pytest.warns(ReliefWarning, match="no data under"):
        survey = prepare_survey(nav, cam, relief=load_relief(dem, UTM, nav, cam))
    _, _, labels = composite(survey, grid, "nadir")
    scene = paths["scene"]
    d = pixel_ground_error(survey, grid, labels, scene, paths["pose"], step=4, detail=True)
    dz = np.abs(survey.relief.terrain.height(d["x"], d["y"]) - (scene.height(d["x"], d["y"])
                                                                 - scene.opts.seafloor_depth))
    slope = np.zeros(len(dz))
    for f in np.linspace(0.0, 1.0, 16):
        px, py = d["x"] + f * (d["hit_x"] - d["x"]), d["y"] + f * (d["hit_y"] - d["y"])
        g = np.hypot(scene.height(px + 0.01, py) - scene.height(px - 0.01, py),
                     scene.height(px, py + 0.01) - scene.height(px, py - 0.01)) / 0.02
        slope = np.maximum(slope, g)
    grow = 1.0 - slope * d["tan"]
    bound = np.where(grow > 0, d["tan"] * dz / np.where(grow > 0, grow, 1.0), np.inf) + 0.1 * grid.pixel_size
    assert np.isfinite(bound).mean() > 0.99
    assert np.all(d["error"] <= bound)
    assert np.median(dz) > 0.01  # the DEM is not the truth: the bound has something to carry
