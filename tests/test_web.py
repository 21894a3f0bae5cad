"""``lsgis web``: the static viewer, its Range server, and the page itself in headless Chromium.

The browser test (``test_viewer_in_chromium``) needs Debian's ``chromium``, Node and the
``npm ci`` of web/package-lock.json in .cache/web: ``make test`` installs them (mk/web.mk).
Where they are missing it is skipped with the reason and the command that installs them.
"""

import json
import os
import shutil
import subprocess
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pyproj
import pytest
import rasterio
import shapely
from click.testing import CliRunner
from rasterio.enums import Resampling
from rasterio.windows import Window

from lsgis.cli.main import cli
from lsgis.errors import InputError, OptionError, OutputError
from lsgis.products.query import find_frames
from lsgis.products.web import (
    ASSETS_DIR,
    MANIFEST,
    _parse_range,
    assets_digest,
    proj4_definition,
    serve,
    serving,
    write_site,
)
from lsgis.testing.synth import SynthOptions, make_survey
from lsgis.workflows import mosaic_from_files

# `make test-fast` skips these: a site is built from a mosaic and served, some views in headless Chromium.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = Path(os.environ.get("LSGIS_WEB_NODE_MODULES", ROOT / ".cache" / "web"))
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
DRIVER = Path(__file__).with_name("web") / "view.mjs"


# --- the bundle ---------------------------------------------------------------------------------

def test_bundle_is_built_from_the_current_sources():
    """The committed bundle (package data) was built from web/ as it is: else `make web-assets`."""
    build = json.loads((ASSETS_DIR / "BUILD.json").read_text())
    assert build["sources_sha256"] == assets_digest(ROOT / "web"), "web/ changed: run make web-assets"
    for name in ("lsgis-web.js", "lsgis-web.css", "index.html"):
        assert (ASSETS_DIR / name).stat().st_size > 0
    lock = json.loads((ROOT / "web" / "package-lock.json").read_text())["packages"]
    for package in ("ol", "geotiff", "proj4"):
        assert build["packages"][package] == lock[f"node_modules/{package}"]["version"]
    notices = (ASSETS_DIR / "THIRD-PARTY-LICENSES.txt").read_text()
    for package in build["packages"]:
        assert f"\n{package} {build['packages'][package]} (" in notices, package
    assert "BSD 2-Clause" in notices or "Redistribution and use in source and binary forms" in notices


def test_proj4_definition_is_the_same_crs():
    """proj4js gets the same projection: points project alike through pyproj's EPSG and the string."""
    lon, lat = np.array([-33.1, -32.9, 174.7, 0.5]), np.array([37.2, 37.4, -41.3, -80.0])
    for crs, k in (("EPSG:32625", slice(0, 2)), ("EPSG:2193", slice(2, 3)), ("EPSG:3031", slice(3, 4))):
        text = proj4_definition(crs)
        assert "+type=crs" not in text and "+proj=" in text
        ref = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon[k], lat[k])
        got = pyproj.Transformer.from_crs("EPSG:4326", pyproj.CRS.from_proj4(text), always_xy=True).transform(
            lon[k], lat[k])
        assert np.allclose(ref, got, atol=0.01), (crs, ref, got)


# --- the server ---------------------------------------------------------------------------------

def _get(url, headers=None):
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def test_server_answers_ranges(tmp_path):
    data = np.random.default_rng(3).integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    (tmp_path / "mosaic.tif").write_bytes(data)
    with serving(tmp_path) as server:
        url = server.url + "mosaic.tif"
        assert server.url.startswith("http://127.0.0.1:")
        status, headers, body = _get(url, {"Range": "bytes=1000-1999"})
        assert (status, body, headers["Content-Range"]) == (206, data[1000:2000], "bytes 1000-1999/100000")
        assert _get(url, {"Range": "bytes=99990-"})[2] == data[99990:]
        assert _get(url, {"Range": "bytes=-7"})[2] == data[-7:]
        assert _get(url, {"Range": "bytes=99000-200000"})[2] == data[99000:]
        status, headers, _ = _get(url, {"Range": "bytes=100000-"})
        assert (status, headers["Content-Range"]) == (416, "bytes */100000")
        status, headers, body = _get(url)
        assert (status, body, headers["Accept-Ranges"]) == (200, data, "bytes")
        # Several ranges: the whole file (RFC 9110 allows it; geotiff.js asks one range at a time).
        assert _get(url, {"Range": "bytes=0-1,5-6"})[:3:2] == (200, data)
        assert _get(server.url + "missing.tif", {"Range": "bytes=0-1"})[0] == 404
        assert server.bytes_sent["/mosaic.tif"] == 1000 + 10 + 7 + 1000 + 2 * len(data)


def test_server_refuses_other_addresses(tmp_path):
    with pytest.raises(OptionError, match="loopback"):
        serve(tmp_path, host="0.0.0.0", port=0)
    with pytest.raises(InputError, match="no such site folder"):
        serve(tmp_path / "nope", port=0)


@pytest.mark.parametrize("header, size, expected", [
    ("bytes=0-0", 10, (0, 1)), ("bytes=5-", 10, (5, 10)), ("bytes=-20", 10, (0, 10)), ("items=0-1", 10, None),
])
def test_parse_range(header, size, expected):
    assert _parse_range(header, size) == expected


# --- the site -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def survey_site(tmp_path_factory):
    """A survey with gaps (lines 8 m apart, 6.6 m wide footprints; a short last line) and its mosaic.

    The pixel size (4 mm, finer than the frames' 11 mm) makes the COG 7635 x 6374 px, ~88 MB: the
    first view of a 512 x 384 page then shows one tile of its 1/16 overview, and "under 1% of the
    COG" separates a viewer that reads by range from one that reads whole levels or the file.
    """
    root = tmp_path_factory.mktemp("web")
    survey = make_survey(root / "survey", SynthOptions(frames=30, frames_per_line=8, line_spacing=8.0,
                                                       colour=True, seed=5))
    mosaic = root / "mosaic.tif"
    mosaic_from_files(survey["navigation"], mosaic, crs="EPSG:32625", camera_path=survey["camera"],
                      gpkg_path=root / "mosaic.gpkg", pixel_size=0.004)
    site = root / "site"
    result = write_site(mosaic, root / "mosaic.gpkg", site, images=survey["navigation"].parent)
    return {"root": root, "survey": survey, "mosaic": mosaic, "gpkg": root / "mosaic.gpkg", "site": site,
            "result": result}


def test_site_contents(survey_site):
    result, site = survey_site["result"], survey_site["site"]
    assert (result.frames, result.thumbnails, result.missing_images) == (30, 30, 0)
    assert (site / "mosaic.tif").read_bytes() == survey_site["mosaic"].read_bytes()
    page = (site / "index.html").read_text()
    settings = json.loads(page.split('id="lsgis-site">')[1].split("</script>")[0])
    assert settings["crs"]["code"] == "EPSG:32625" and "+zone=25" in settings["crs"]["proj4"]
    with rasterio.open(survey_site["mosaic"]) as src:
        assert settings["extent"] == pytest.approx(list(src.bounds))
    footprints = json.loads((site / "footprints.geojson").read_text())["features"]
    nav = survey_site["survey"]["pose"]
    assert [f["properties"]["index"] for f in footprints] == list(range(30))
    # Nadirs are the navigation's camera positions (the synthetic truth), to the millimetre.
    assert np.allclose([f["properties"]["x"] for f in footprints], nav["x"], atol=1e-3)
    assert np.allclose([f["properties"]["y"] for f in footprints], nav["y"], atol=1e-3)
    thumb = cv2.imread(str(site / footprints[3]["properties"]["thumb"]))
    assert max(thumb.shape[:2]) == 320 and thumb.shape[2] == 3
    assert json.loads((site / MANIFEST).read_text())["generator"] == "lsgis web"


def test_site_replaces_an_earlier_site_and_refuses_other_folders(survey_site, tmp_path):
    small = tmp_path / "site"
    r1 = write_site(survey_site["mosaic"], survey_site["gpkg"], small, thumbnails=False)
    assert not r1.replaced and not (small / "thumbs").exists() and r1.missing_images == 0
    (small / "stale.txt").write_text("from before")
    r2 = write_site(survey_site["mosaic"], survey_site["gpkg"], small, thumbnails=False, title="Second")
    assert r2.replaced and not (small / "stale.txt").exists() and "<title>Second</title>" in \
        (small / "index.html").read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["site"]  # no temporary folder left
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    with pytest.raises(OutputError, match="not an lsgis web site"):
        write_site(survey_site["mosaic"], survey_site["gpkg"], other)
    assert [p.name for p in other.iterdir()] == ["mine.txt"]
    with pytest.raises(InputError, match="holds none of the 30 frames"):
        write_site(survey_site["mosaic"], survey_site["gpkg"], tmp_path / "x", images=tmp_path / "notes")
    assert not (tmp_path / "x").exists()


def test_site_refuses_a_striped_geotiff(survey_site, tmp_path):
    striped = tmp_path / "striped.tif"
    with rasterio.open(survey_site["mosaic"]) as src:
        profile = {"driver": "GTiff", "width": 2000, "height": 1500, "count": 3, "dtype": "uint8",
                   "crs": src.crs, "transform": src.transform}
        data = src.read(window=((0, 1500), (0, 2000)))
    with rasterio.open(striped, "w", **profile) as dst:
        dst.write(data)
    with pytest.raises(InputError, match="not tiled"):
        write_site(striped, survey_site["gpkg"], tmp_path / "site")


def test_cli_json(survey_site, tmp_path):
    res = CliRunner().invoke(cli, ["web", str(survey_site["mosaic"]), str(survey_site["gpkg"]), "-o",
                                   str(tmp_path / "s"), "--no-thumbnails", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["frames"] == 30 and out["thumbnails"] == 0 and out["crs"] == "EPSG:32625"
    assert "mosaic.tif" in out["files"] and out["bytes"] > survey_site["mosaic"].stat().st_size
    res = CliRunner().invoke(cli, ["web", str(survey_site["mosaic"]), "-o", str(tmp_path / "t"), "-q"])
    assert res.exit_code == 1 and "give MOSAIC and GPKG" in res.output


def test_cli_serve_answers_ranges_until_interrupted(survey_site):
    import signal
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "lsgis.cli.main", "web", "--serve", "-o", str(survey_site["site"]),
                             "--port", "0"], stderr=subprocess.PIPE, text=True, env=env,
                            # A suite started in the background (nohup, `&` without job control) runs with SIGINT
                            # ignored, which a child inherits and Python then never turns into KeyboardInterrupt.
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stderr.readline()
        assert line.startswith("serving ") and "http://127.0.0.1:" in line, line
        url = line.split(" at ")[1].split()[0]
        status, _, body = _get(url + "mosaic.tif", {"Range": "bytes=0-3"})
        assert (status, body) == (206, survey_site["mosaic"].read_bytes()[:4])
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=20)
    assert code == 0


# --- the page in a browser ----------------------------------------------------------------------

def _require_browser():
    """Fail, naming what to install, when the browser test cannot run (make test installs it all):
    a skipped viewer test would read as a passing one."""
    missing = _browser_missing()
    if missing:
        pytest.fail(missing, pytrace=False)


def _browser_missing():
    if not Path(CHROMIUM).exists():
        return "Chromium not installed (make test installs it: apt-get install chromium, as root on Debian)"
    if shutil.which("node") is None:
        return "Node not installed (make test installs it: apt-get install nodejs npm)"
    if not (NODE_MODULES / "node_modules" / "playwright-core").is_dir():
        return f"playwright-core not in {NODE_MODULES} (make web-deps runs npm ci there)"
    return None


def _drive(server, out_dir, clicks, screenshot=None, width=512, height=384, view=None):
    job = {"view": view, "url": server.url, "node_modules": str(NODE_MODULES), "chromium": CHROMIUM,
           "out_dir": str(out_dir),
           "width": width, "height": height, "clicks": clicks, "screenshot": screenshot and str(screenshot)}
    (out_dir / "job.json").write_text(json.dumps(job))
    proc = subprocess.run(["node", str(DRIVER), str(out_dir / "job.json")], capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _expected_view(mosaic, extent, size):
    """The COG over the page's view, read by GDAL at the page's size (from its overviews)."""
    w, h = size
    with rasterio.open(mosaic) as src:
        t, (x0, y0, x1, y1) = src.transform, extent
        window = Window((x0 - t.c) / t.a, (y1 - t.f) / t.e, (x1 - x0) / t.a, (y0 - y1) / t.e)
        rgb = src.read(window=window, out_shape=(src.count, h, w), boundless=True, resampling=Resampling.average)
        mask = src.read_masks(1, window=window, out_shape=(h, w), boundless=True, resampling=Resampling.nearest)
    return np.moveaxis(rgb, 0, -1).astype(np.float64), mask > 0


def _correlation(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.mark.slow
def test_viewer_in_chromium(survey_site, tmp_path):
    """The page shows the COG, transparent where no frame saw, reads < 1% of it, and lists the frames at a click."""
    _require_browser()
    nav = survey_site["survey"]["pose"]
    # Between two frames of a line (1 m past frame k's nadir toward k+1), and a frame's own nadir.
    clicks = [[float(nav["x"][2]), float(nav["y"][2] + 1.0)], [float(nav["x"][12]), float(nav["y"][12])]]
    with serving(survey_site["site"]) as server:
        view = _drive(server, tmp_path, clicks)
        sent = dict(server.bytes_sent)
    assert view["errors"] == [], view["errors"]
    assert view["position"] == "EPSG:32625" and view["scale"]

    # Bytes: the first view (and the clicks, which move nothing) read under 1% of the COG.
    cog_bytes = (survey_site["site"] / "mosaic.tif").stat().st_size
    assert 0 < sent["/mosaic.tif"] < 0.01 * cog_bytes, (sent["/mosaic.tif"], cog_bytes)

    # Pixels: the page's mosaic against GDAL's reading of the COG's overviews over the same view.
    page = cv2.cvtColor(cv2.imread(view["mosaic_png"], cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
    assert page.shape[:2] == (view["size"][1], view["size"][0])
    expected, seen = _expected_view(survey_site["mosaic"], view["extent"], view["size"])
    kernel = np.ones((7, 7), np.uint8)  # 3 px from an edge: resampling blends the edge pixels either way
    inside = cv2.erode(seen.astype(np.uint8), kernel) > 0
    outside = cv2.erode((~seen).astype(np.uint8), kernel) > 0
    assert inside.mean() > 0.4 and outside.mean() > 0.1  # the view has both, gaps between lines included
    alpha = page[..., 3]
    assert (alpha[outside] == 0).all(), "unseen areas must be transparent"
    assert (alpha[inside] == 255).mean() > 0.999
    shown = page[..., :3].astype(np.float64)
    corr = _correlation(shown[inside], expected[inside])
    mad = float(np.abs(shown[inside] - expected[inside]).mean())
    # The same picture shifted by 2 px (a misplaced or misread view) must fail the same bar.
    corr_shifted = _correlation(shown[:, 2:][inside[:, 2:]], expected[:, :-2][inside[:, 2:]])
    print(f"web view: {sent['/mosaic.tif']} of {cog_bytes} COG bytes ({100 * sent['/mosaic.tif'] / cog_bytes:.2f}%),"
          f" correlation {corr:.3f} (shifted 2 px: {corr_shifted:.3f}), mean abs diff {mad:.1f} DN")
    assert corr > 0.9 and mad < 12, (corr, mad)
    assert corr_shifted < corr - 0.2, (corr, corr_shifted)

    # Clicks: the frames listed, nearest nadir first, are those whose footprint holds the place.
    for (x, y), listed in zip(clicks, view["clicks"]):
        point = shapely.Point(x, y)
        expected_frames = [r["index"] for r in find_frames(survey_site["gpkg"], point)]
        d = np.hypot(nav["x"] - x, nav["y"] - y)
        assert listed["frames"] == expected_frames, (x, y, listed, expected_frames)
        assert listed["frames"] == sorted(listed["frames"], key=lambda i: d[i])
        assert listed["thumbs_loaded"] == len(listed["frames"])
        # The pointer's coordinates, shown in the survey's CRS (metres), are the place clicked.
        shown_xy = [float(v) for v in listed["pointer"].split(",")]
        assert np.allclose(shown_xy, (x, y), atol=1.5 * view["resolution"]), (listed["pointer"], x, y)
    assert len(view["clicks"][0]["frames"]) >= 2 and view["clicks"][0]["frames"][0] == 2
    assert view["clicks"][1]["frames"][0] == 12


@pytest.mark.slow
def test_viewer_screenshot(survey_site, tmp_path):
    """A wider page with the footprints on and a click's frames listed: drawn, small, no page error.

    With LSGIS_SCREENSHOT_DIR set it becomes that folder's web-viewer.png (make web-screenshot:
    docs/img/web-viewer.png).
    """
    _require_browser()
    nav = survey_site["survey"]["pose"]
    shot = tmp_path / "web-viewer.png"
    click = [float(nav["x"][10]), float(nav["y"][10] + 1.2)]
    # At about the frames' own pixel size (the first view's 1/16 overview is noise that PNG cannot shrink).
    with serving(survey_site["site"]) as server:
        view = _drive(server, tmp_path, [click], screenshot=shot, width=880, height=520,
                      view={"center": [click[0] - 1.5, click[1]], "resolution": 0.02})
    assert view["errors"] == [], view["errors"]
    first = view["clicks"][0]
    assert first["frames"][0] == 10 and len(first["frames"]) >= 2 and first["thumbs_loaded"] >= 2
    picture = cv2.imread(str(shot))
    assert picture.shape[:2] == (520, 880)
    assert picture[100:500, 100:600].std() > 20  # the mosaic is there, not an empty page
    if os.environ.get("LSGIS_SCREENSHOT_DIR"):
        docs = Path(os.environ["LSGIS_SCREENSHOT_DIR"]) / "web-viewer.png"
        _palette_png(picture, docs)
        assert docs.stat().st_size < 300_000


def _palette_png(bgr, path, colours=64):
    """``bgr`` as an 8-bit palette PNG (k-means colours): the seafloor's noise keeps an RGB PNG near 1 MB."""
    import struct
    import zlib

    pixels = bgr.reshape(-1, 3).astype(np.float32)
    sample = pixels[np.random.default_rng(0).choice(len(pixels), 20_000, replace=False)]
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    _, _, centres = cv2.kmeans(sample, colours, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    labels = np.argmin(((pixels[:, None, :] - centres[None]) ** 2).sum(-1), axis=1).astype(np.uint8)
    rows = labels.reshape(bgr.shape[:2])
    raw = b"".join(b"\0" + row.tobytes() for row in rows)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", bgr.shape[1], bgr.shape[0], 8, 3, 0, 0, 0)
    palette = np.clip(np.round(centres[:, ::-1]), 0, 255).astype(np.uint8).tobytes()
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"PLTE", palette)
                     + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
