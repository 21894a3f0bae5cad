"""``lsgis cog`` on bad input: exit non-zero, one line naming file, line and field, nothing written."""

import json

import numpy as np
import pyogrio
import pytest
from click.testing import CliRunner

from lsgis.cli.main import cli


def run_cog(survey, out_dir, *extra, nav=None, camera=None):
    args = ["cog", str(nav or survey["navigation"]), "--camera", str(camera or survey["camera"]),
            "--crs", "EPSG:32625", "-o", str(out_dir / "mosaic.tif"), "-q", *extra]
    return CliRunner().invoke(cli, args)


def nav_rows(survey):
    lines = survey["navigation"].read_text().splitlines()
    return lines[0], [line.split() for line in lines[1:]]


def rewrite_nav(survey, rows, header=None):
    h, _ = nav_rows(survey)
    survey["navigation"].write_text("\n".join([header or h] + [" ".join(r) for r in rows]) + "\n")


def assert_clean_failure(result, out_dir, *words):
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    assert lines[0].startswith("lsgis: error: ")
    assert "Traceback" not in result.output
    for w in words:
        assert w in lines[0], (w, lines[0])
    leftovers = list(out_dir.iterdir()) if out_dir.exists() else []
    assert leftovers == [], leftovers


def _set(survey, row, col, value):
    _, rows = nav_rows(survey)
    rows[row][col] = value
    rewrite_nav(survey, rows)


NAV_CASES = {
    "non-numeric": (lambda s: _set(s, 3, 1, "56430O.1"), "line 5, field 'x'"),
    "nan": (lambda s: _set(s, 2, 2, "NaN"), "line 4, field 'y'"),
    "infinite": (lambda s: _set(s, 1, 5, "-inf"), "line 3, field 'pitch'"),
    "altitude zero": (lambda s: _set(s, 0, 3, "0"), "line 2, field 'altitude'"),
    "horizon": (lambda s: _set(s, 4, 5, "1.3"), "line 6, field 'pitch'"),
    "missing columns": (lambda s: rewrite_nav(s, [r[:5] if i == 2 else r for i, r in enumerate(nav_rows(s)[1])]),
                        "line 4, field 'pitch'"),
}


@pytest.mark.parametrize("case", NAV_CASES, ids=list(NAV_CASES))
def test_bad_navigation_rows(small_survey, tmp_path, case):
    damage, where = NAV_CASES[case]
    damage(small_survey)
    out = tmp_path / "out"
    assert_clean_failure(run_cog(small_survey, out), out, str(small_survey["navigation"]), where)


@pytest.mark.parametrize("content,words", [(b"", "no frames"), (b"\x00\x01\x02binary", "binary")])
def test_empty_and_binary_navigation(small_survey, tmp_path, content, words):
    small_survey["navigation"].write_bytes(content)
    out = tmp_path / "out"
    assert_clean_failure(run_cog(small_survey, out), out, words)


def _image(survey, i):
    return survey["dir"] / f"images/frame_{i:05d}.png"


IMAGE_CASES = {
    "missing image": (lambda s: _image(s, 3).unlink(), "line 5, field 'image'", "not found"),
    "unreadable image": (lambda s: _image(s, 7).write_bytes(b"\x89PNG\r\n\x1a\ntruncated"), "line 9, field 'image'",
                         "cannot decode"),
    "wrong size": (lambda s: _image(s, 9).write_bytes(_png(40, 30)), "line 11, field 'image'", "40x30"),
}


def _png(w, h):
    import cv2
    return cv2.imencode(".png", np.zeros((h, w), np.uint8))[1].tobytes()


@pytest.mark.parametrize("case", IMAGE_CASES, ids=list(IMAGE_CASES))
def test_bad_images(small_survey, tmp_path, case):
    damage, where, words = IMAGE_CASES[case]
    damage(small_survey)
    out = tmp_path / "out"
    assert_clean_failure(run_cog(small_survey, out), out, str(small_survey["navigation"]), where, words)


@pytest.mark.parametrize("case", IMAGE_CASES, ids=list(IMAGE_CASES))
def test_skip_bad_frames_lists_them_and_keeps_the_rest(small_survey, tmp_path, case):
    damage, where, words = IMAGE_CASES[case]
    damage(small_survey)
    out = tmp_path / "out"
    res = run_cog(small_survey, out, "--skip-bad-frames")
    assert res.exit_code == 0, res.output
    assert "skipped 1 bad frame(s):" in res.output and where in res.output
    meta, _, geoms, fields = pyogrio.raw.read(out / "mosaic.gpkg", layer="footprints")
    assert len(geoms) == 11
    index = dict(zip(meta["fields"], fields))["index"]
    assert int(where.split("line ")[1].split(",")[0]) - 2 not in set(index.tolist())


CAMERA_CASES = {
    "syntax error": ('{"width": 96, "height": 64,\n "fx": 1 "fy": 2}', "line 2", "JSON syntax error"),
    "unknown key": (json.dumps({"width": 96, "height": 64, "fx": 100, "fy": 100, "focal": 3}), "field 'focal'",
                    "unknown key"),
    "missing value": (json.dumps({"width": 96, "height": 64, "fx": 100}), "field 'fy'", "missing"),
    "non-positive": (json.dumps({"width": 96, "height": 64, "fx": 100, "fy": -1}), "field 'fy'", "positive"),
}


@pytest.mark.parametrize("case", CAMERA_CASES, ids=list(CAMERA_CASES))
def test_bad_camera(small_survey, tmp_path, case):
    text, where, words = CAMERA_CASES[case]
    small_survey["camera"].write_text(text)
    out = tmp_path / "out"
    assert_clean_failure(run_cog(small_survey, out), out, str(small_survey["camera"]), where, words)


def test_missing_crs_names_the_flag(small_survey, tmp_path):
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]),
                                   "-o", str(tmp_path / "out" / "m.tif"), "-q"])
    assert_clean_failure(res, tmp_path / "out", "--crs")


@pytest.mark.parametrize("crs,words", [("EPSG:4326", "not projected"), ("EPSG:99999999", "not a CRS")])
def test_bad_crs(small_survey, tmp_path, crs, words):
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]),
                                   "--crs", crs, "-o", str(tmp_path / "m.tif"), "-q"])
    assert res.exit_code == 1 and "--crs" in res.output and words in res.output


def test_output_over_input_is_refused(small_survey):
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]),
                                   "--crs", "EPSG:32625", "-o", str(small_survey["navigation"]), "-q"])
    assert res.exit_code == 1 and "overwrite the input" in res.output


def test_shortcut_cameras_read_the_first_frame(small_survey, tmp_path):
    out = tmp_path / "m.tif"
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--fov", "45", "31", "--crs",
                                   "EPSG:32625", "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    assert "pixel size:" in res.output and out.exists() and out.with_suffix(".gpkg").exists()
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--fov", "45", "31", "--camera",
                                   str(small_survey["camera"]), "--crs", "EPSG:32625", "-o", str(out), "-q"])
    assert res.exit_code == 1 and "give one of" in res.output


def test_degrees_flag(small_survey, tmp_path):
    header, rows = nav_rows(small_survey)
    for r in rows:
        r[4:7] = [str(np.degrees(float(v))) for v in r[4:7]]
    rewrite_nav(small_survey, rows)
    out = tmp_path / "out"
    assert_clean_failure(run_cog(small_survey, out), out, "pass --degrees")
    assert run_cog(small_survey, out, "--degrees").exit_code == 0


def test_progress_json_lines(small_survey, tmp_path):
    args = ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]), "--crs", "EPSG:32625",
            "-o", str(tmp_path / "m.tif"), "--progress", "json"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0
    events = [json.loads(line) for line in res.output.splitlines() if line.startswith("{")]
    fractions = [e["progress"] for e in events]
    assert len(events) >= 5 and fractions == sorted(fractions) and fractions[-1] == 1.0


def test_skip_bad_frames_covers_horizon_frames(small_survey, tmp_path):
    _set(small_survey, 4, 5, "1.3")
    out = tmp_path / "out"
    res = run_cog(small_survey, out, "--skip-bad-frames")
    assert res.exit_code == 0, res.output
    assert "skipped 1 bad frame(s):" in res.output and "line 6, field 'pitch'" in res.output
    assert "sees the horizon" in res.output
    meta, _, geoms, fields = pyogrio.raw.read(out / "mosaic.gpkg", layer="footprints")
    assert 4 not in set(dict(zip(meta["fields"], fields))["index"].tolist()) and len(geoms) == 11


def test_illumination_options_reach_the_frames(small_survey, tmp_path):
    import rasterio
    plain, fixed = tmp_path / "plain.tif", tmp_path / "fixed.tif"
    args = ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]), "--crs", "EPSG:32625",
            "-q", "--workers", "2"]
    assert CliRunner().invoke(cli, args + ["-o", str(plain)]).exit_code == 0
    res = CliRunner().invoke(cli, args + ["-o", str(fixed), "--clahe", "--vignetting", "--normalise-gain"])
    assert res.exit_code == 0, res.output
    with rasterio.open(plain) as a, rasterio.open(fixed) as b:
        assert np.array_equal(a.read_masks(1), b.read_masks(1))
        assert np.abs(a.read(1).astype(int) - b.read(1).astype(int)).mean() > 2  # CLAHE changes the pixels


def test_gmml_round_trip_through_cog(small_survey, tmp_path):
    import rasterio
    gmml = tmp_path / "survey.gmml"
    res = CliRunner().invoke(cli, ["gmml", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]),
                                   "--crs", "EPSG:32625", "-o", str(gmml), "-q"])
    assert res.exit_code == 0, res.output
    a, b = tmp_path / "nav.tif", tmp_path / "gmml.tif"
    assert run_cog(small_survey, tmp_path).exit_code == 0
    (tmp_path / "mosaic.tif").rename(a)
    res = CliRunner().invoke(cli, ["cog", "--gmml", str(gmml), "-o", str(b), "-q"])
    assert res.exit_code == 0, res.output
    with rasterio.open(a) as x, rasterio.open(b) as y:
        assert np.array_equal(x.read(), y.read()) and x.transform == y.transform
    res = CliRunner().invoke(cli, ["cog", str(small_survey["navigation"]), "--gmml", str(gmml), "-o", str(b), "-q"])
    assert res.exit_code == 1 and "not both" in res.output
    # a --crs that says what the GMML says is redundant, not wrong; another one is refused, named
    res = CliRunner().invoke(cli, ["cog", "--gmml", str(gmml), "--crs", "EPSG:32625", "-o", str(b), "-q",
                                   "--overwrite"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["cog", "--gmml", str(gmml), "--crs", "EPSG:32626", "-o", str(b), "-q",
                                   "--overwrite"])
    assert res.exit_code == 1 and "EPSG:32626 is not the CRS of" in res.output and "EPSG:32625" in res.output, \
        res.output


# -- --json on every command (docs/json.md): one object on stdout, checked against numbers read here ---------------


def run_json(*args):
    """``lsgis ARGS --json``: exit 0 and stdout exactly one JSON object, returned."""
    res = CliRunner().invoke(cli, [*map(str, args), "--json", "-q"])
    assert res.exit_code == 0, res.output
    [line] = res.stdout.strip().splitlines()
    found = json.loads(line)
    assert isinstance(found, dict)
    return found


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A 12-frame survey rendered and mosaicked once through the JSON interface."""
    tmp = tmp_path_factory.mktemp("json")
    survey = run_json("synth", tmp / "s", "--frames", 12, "--size", 96, 64, "--altitude", 3.0, "--spacing", 0.8,
                      "--line-spacing", 1.2)
    opts = ["--camera", survey["camera"], "--crs", "EPSG:32625"]
    mosaic = run_json("cog", survey["navigation"], *opts, "-o", tmp / "m.tif")
    return tmp, survey, opts, mosaic


def test_json_synth(built):
    tmp, survey, _, _ = built
    assert survey["frames"] == 12 and survey["dir"] == str(tmp / "s")
    rows = open(survey["navigation"]).read().splitlines()[1:]
    assert len(rows) == 12
    assert set(survey) >= {"navigation", "camera", "truth", "synth"}


def test_json_cog(built):
    import rasterio
    tmp, _, _, m = built
    with rasterio.open(m["mosaic"]) as src:
        assert (m["width"], m["height"]) == (src.width, src.height)
        assert m["pixel_size"] == pytest.approx(src.res[0])
        assert m["bounds"] == pytest.approx(list(src.bounds), abs=1e-6)
    assert m["gpkg"] == str(tmp / "m.gpkg") and m["frames_used"] == 12 and m["skipped"] == []
    assert m["pixel_size_default"] is True


def test_json_footprints_and_gmml(built):
    tmp, survey, opts, m = built
    fp = run_json("footprints", survey["navigation"], *opts, "-o", tmp / "fp.gpkg")
    assert fp["frames"] == pyogrio.read_info(fp["gpkg"], layer="footprints")["features"] == 12
    assert fp["layers"] == ["footprints", "track", "coverage"]
    g = run_json("gmml", survey["navigation"], *opts, "-o", tmp / "s.gmml")
    assert g["frames"] == 12 and (g["width"], g["height"], g["pixel_size"]) == (m["width"], m["height"],
                                                                               m["pixel_size"])
    assert open(g["gmml"]).read().count("<NODE ") == 12


def test_json_select(built):
    tmp, survey, opts, _ = built
    s = run_json("select", survey["navigation"], *opts, "--max-overlap", 0.3, "-o", tmp / "sel.txt")
    rows = open(s["navigation"]).read().splitlines()[1:]
    assert s["frames"] == 12 and s["selected"] == len(rows) == len(s["kept"]) and 1 <= s["selected"] < 12
    assert s["kept"][0] == 0 and s["kept"] == sorted(s["kept"]) and s["max_overlap"] == 0.3


def test_json_export_and_frames(built):
    import rasterio
    tmp, survey, _, m = built
    e = run_json("export", m["mosaic"], "--window", 10, 20, 50, 40, "-o", tmp / "e.tif")
    assert e["window"] == [10, 20, 50, 40] and (e["width"], e["height"]) == (50, 40)
    with rasterio.open(e["path"]) as src:
        assert (src.width, src.height) == (50, 40)
        assert 0 < e["valid_pixels"] <= 50 * 40
        assert e["valid_pixels"] == int((src.read_masks(1) > 0).sum())
        assert e["transform"] == pytest.approx(list(src.transform)[:6])
    assert all(open(f, "rb") for f in e["files"])
    nav = open(survey["navigation"]).read().splitlines()[1:]
    x, y = (float(v) for v in nav[3].split()[1:3])
    f = run_json("frames", m["gpkg"], "--point", x, y)
    assert f["count"] == len(f["frames"]) >= 1 and f["frames"][0]["index"] == 3
    assert f["frames"][0]["distance_m"] == pytest.approx(0.0, abs=1e-6)


def test_json_compare(built):
    import shutil

    import rasterio
    tmp, _, _, m = built
    copy = tmp / "copy.tif"
    shutil.copy(m["mosaic"], copy)
    c = run_json("compare", m["mosaic"], copy, "-o", tmp / "d.tif")
    assert c["shift"] == pytest.approx([0.0, 0.0], abs=1e-3) and c["changed_fraction"] == 0.0
    with rasterio.open(m["mosaic"]) as src:
        valid = int((src.read_masks(1) > 0).sum())
    assert c["common_area"] == pytest.approx(valid * m["pixel_size"] ** 2, rel=0.02)
    assert c["difference"] == str(tmp / "d.tif") and c["changes"] == str(tmp / "d.changes.tif")


def test_json_heading_and_optimize(built):
    tmp, survey, opts, _ = built
    h = run_json("heading", survey["navigation"], *opts, "-o", tmp / "h.txt", "--window", 4)
    assert h["frames"] == 12 == h["recovered"] + h["interpolated"] + h["unrecovered"]
    assert h["pairs"] == 11 and 0 < h["registered"] <= 11 and h["window"] == 4
    # synth writes the true headings (no noise): the recovered ones are within a degree of them
    def headings(path):
        return np.array([float(r.split()[4]) for r in open(path).read().splitlines()[1:]])
    error = (headings(h["navigation"]) - headings(survey["navigation"]) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(error).max() < np.radians(1.0)
    o = run_json("optimize", survey["navigation"], *opts, "-o", tmp / "o.txt")
    assert o["navigation"] == str(tmp / "o.txt") and 0 < o["accepted"] <= o["tried"]
    assert o["summary"][0].startswith("pairs: ") and o["report"] is None


def test_json_navjoin(tmp_path):
    from tests.test_navjoin import make_images, write_series
    t = np.arange(0, 200, 1.0)
    nav = write_series(tmp_path / "nav.csv", t, header="time,lon,lat,altitude,heading,pitch,roll",
                       lonlat=(-32.28 + 1e-6 * t, 37.29 + 1e-6 * t))
    make_images(tmp_path / "images", [13, 26, 39])
    j = run_json("navjoin", nav, "--images", tmp_path / "images", "--degrees", "-o", tmp_path / "n.txt")
    assert j["frames"] == 3 == len(open(j["navigation"]).read().splitlines()) - 1
    assert j["crs"] == "EPSG:32625" and j["projected_from_lonlat"] is True and j["max_gap_seen"] == 1.0


def test_json_errors_are_one_object_naming_file_line_field(small_survey, tmp_path):
    _set(small_survey, 2, 1, "abc")
    res = run_cog(small_survey, tmp_path / "out", "--json")
    assert res.exit_code == 1
    [line] = res.stdout.strip().splitlines()
    error = json.loads(line)["error"]
    assert error["file"] == str(small_survey["navigation"]) and error["line"] == 4 and error["field"] == "x"
    assert error["type"] == "NavigationError" and error["exit_code"] == 1 and "not a number" in error["message"]
    res = CliRunner().invoke(cli, ["select", str(small_survey["navigation"]), "--max-overlap", "2", "-o",
                                   str(tmp_path / "s.txt"), "--json"])
    assert res.exit_code == 1
    error = json.loads(res.stdout)["error"]
    assert error["type"] == "OptionError" and error["file"] is None and "--max-overlap" in error["message"]


@pytest.mark.parametrize("command", sorted(cli.commands))
def test_every_command_has_json(command):
    assert "--json" in CliRunner().invoke(cli, [command, "--help"]).output


@pytest.mark.parametrize("as_json", [False, True])
def test_internal_error_exits_70_in_one_line_with_the_traceback_on_request(small_survey, tmp_path, monkeypatch,
                                                                           as_json):
    """A bug (an exception that is no LsgisError) is exit 70, apart from click's usage errors (2): one
    line naming it; the traceback only with LSGIS_DEBUG=1; with --json the error object says 70."""
    import lsgis.workflows

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(lsgis.workflows, "mosaic_from_files", broken)
    extra = ("--json",) if as_json else ()
    result = run_cog(small_survey, tmp_path / "out", *extra)
    assert result.exit_code == 70, result.output
    assert "lsgis: internal error: RuntimeError: a bug" in result.output and "Traceback" not in result.output
    if as_json:
        error = json.loads(result.stdout.strip().splitlines()[-1])["error"]
        assert error["exit_code"] == 70 and error["type"] == "RuntimeError", error
    monkeypatch.setenv("LSGIS_DEBUG", "1")
    debug = run_cog(small_survey, tmp_path / "out2", *extra)
    assert debug.exit_code == 70 and "Traceback" in debug.output, debug.output
    usage = CliRunner().invoke(cli, ["cog", "--no-such-option"])
    assert usage.exit_code == 2, usage.output


def test_show_versions_names_every_library_and_its_native_one():
    import rasterio

    result = CliRunner().invoke(cli, ["--show-versions"])
    assert result.exit_code == 0, result.output
    got = dict(line.split(": ", 1) for line in result.output.strip().splitlines())
    for name in ("lsgis", "numpy", "rasterio", "rasterio GDAL", "pyogrio", "pyogrio GDAL", "shapely",
                 "shapely GEOS", "pyproj", "pyproj PROJ", "opencv"):
        assert got.get(name), (name, result.output)
    assert got["rasterio GDAL"] == rasterio.__gdal_version__


def test_every_option_has_help_and_every_command_examples():
    """``--help`` explains every option and shows each command run (an ``Examples:`` paragraph, kept as
    written), and every example names only options its command has."""
    import shlex

    import click

    for name, command in cli.commands.items():
        options = {opt for p in command.params if isinstance(p, click.Option) for opt in p.opts + p.secondary_opts}
        for p in command.params:
            if isinstance(p, click.Option):
                assert p.help, (name, p.opts)
        text = CliRunner().invoke(cli, [name, "--help"]).output
        assert "Examples:" in text, name
        examples = text.split("Examples:", 1)[1].split("Options:", 1)[0].strip().splitlines()
        assert examples, name
        for line in examples:
            words = shlex.split(line)
            assert words[:2] == ["lsgis", name], line
            flags = [w for w in words if w.startswith("-") and not w.lstrip("-").replace(".", "").isdigit()]
            assert set(flags) <= options, (line, set(flags) - options)


OVERWRITTEN = {
    "footprints": lambda s, out: ["footprints", str(s["navigation"]), "--camera", str(s["camera"]), "--crs",
                                  "EPSG:32625", "-o", str(out / "f.gpkg"), "--no-coverage-tif"],
    "select": lambda s, out: ["select", str(s["navigation"]), "--camera", str(s["camera"]), "--max-overlap", "0.5",
                              "-o", str(out / "f.gpkg")],
    "gmml": lambda s, out: ["gmml", str(s["navigation"]), "--camera", str(s["camera"]), "--crs", "EPSG:32625",
                            "-o", str(out / "f.gpkg")],
    "synth": lambda s, out: ["synth", str(out / "f.gpkg"), "--frames", "2", "--size", "32", "24"],
}


@pytest.mark.parametrize("command", sorted(OVERWRITTEN))
def test_an_existing_output_is_refused_unless_overwrite(small_survey, tmp_path, command):
    """Every command that writes refuses an output that exists (exit 1, one line, the file untouched), as rio
    does; ``--overwrite`` replaces it."""
    out = tmp_path / "out"
    out.mkdir()
    target = out / "f.gpkg"
    if command == "synth":
        target.mkdir()
        (target / "old.txt").write_text("earlier")
    else:
        target.write_text("earlier")
    args = OVERWRITTEN[command](small_survey, out)
    refused = CliRunner().invoke(cli, [*args, "-q"])
    assert refused.exit_code == 1, refused.output
    assert "exists" in refused.stderr and "--overwrite" in refused.stderr and "`" not in refused.stderr
    assert (target / "old.txt" if command == "synth" else target).read_text() == "earlier"
    replaced = CliRunner().invoke(cli, [*args, "-q", "--overwrite"])
    assert replaced.exit_code == 0, replaced.output
    assert (target / "navigation.txt").is_file() if command == "synth" else target.read_bytes() != b"earlier"


def test_co_and_config_reach_gdal(small_survey, tmp_path):
    """``--co BLOCKSIZE=256`` gives the COG 256-px tiles (lsgis's own default is 512); ``--config`` is passed
    (a bad NAME=VALUE is a usage error, exit 2, with nothing written)."""
    import rasterio

    out = tmp_path / "m.tif"
    args = ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]), "--crs",
            "EPSG:32625", "-o", str(out), "--blend", "nadir", "--no-correction", "-q"]
    result = CliRunner().invoke(cli, [*args, "--co", "blocksize=256", "--config", "GDAL_TIFF_OVR_BLOCKSIZE=256"])
    assert result.exit_code == 0, result.output
    with rasterio.open(out) as src:
        assert src.block_shapes[0] == (256, 256) or max(src.width, src.height) < 256
        assert src.profile["blockxsize"] == 256
    bad = CliRunner().invoke(cli, [*args, "--overwrite", "--config", "NOEQUALS"])
    assert bad.exit_code == 2 and "expected NAME=VALUE" in bad.output


def test_gdal_options_are_set_where_the_parts_are_composited(small_survey, tmp_path, monkeypatch):
    """``gdal_options`` (``--config``) are GDAL's configuration while each part is composited (and the COG
    written), not only in the calling thread: a compositor built by the engine sees them."""
    import rasterio.env

    import lsgis.mosaic.engine as engine
    from lsgis.workflows import mosaic_from_files

    seen, real = [], engine.Compositor

    class Recording(real):
        def __init__(self, *a, **kw):
            seen.append(rasterio.env.getenv().get("LSGIS_TEST_OPTION"))
            super().__init__(*a, **kw)

    monkeypatch.setattr(engine, "Compositor", Recording)
    mosaic_from_files(small_survey["navigation"], tmp_path / "m.tif", "EPSG:32625",
                      camera_path=small_survey["camera"], blend="nadir", correction="none",
                      gdal_options={"lsgis_test_option": "on"})
    assert seen and set(seen) == {"on"}


def test_verbose_says_what_the_run_does_through_logging(small_survey, tmp_path):
    """``-v`` shows the library's INFO records (``lsgis.workflows``) on stderr as ``lsgis: info: ...``;
    without it there are none; ``-vv`` adds DEBUG (the COG's creation options)."""
    def run(*extra, name):
        args = ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]), "--crs",
                "EPSG:32625", "-o", str(tmp_path / name / "m.tif"), "--blend", "nadir", "--no-correction", "-q"]
        result = CliRunner().invoke(cli, [*args, *extra])
        assert result.exit_code == 0, result.output
        return result.stderr

    quiet, verbose, debug = run(name="a"), run("-v", name="b"), run("-vv", name="c")
    assert "lsgis: info:" not in quiet
    assert "12 frames, 12 usable" in verbose and "frames onto a" in verbose and "lsgis: debug:" not in verbose
    assert "lsgis: debug: COG creation options:" in debug


def test_an_existing_frame_geotiff_is_refused_unless_overwrite(small_survey, tmp_path):
    """``lsgis cog --frames-dir``: a frame GeoTIFF already there is refused before any work (named), like the
    mosaic; ``--overwrite`` replaces it."""
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "frame_00003.tif").write_text("earlier")
    args = ["cog", str(small_survey["navigation"]), "--camera", str(small_survey["camera"]), "--crs", "EPSG:32625",
            "-o", str(tmp_path / "m.tif"), "--frames-dir", str(frames), "--blend", "nadir", "--no-correction", "-q"]
    refused = CliRunner().invoke(cli, args)
    assert refused.exit_code == 1 and "frame_00003.tif: exists (--overwrite replaces it)" in refused.stderr
    assert not (tmp_path / "m.tif").exists() and (frames / "frame_00003.tif").read_text() == "earlier"
    replaced = CliRunner().invoke(cli, [*args, "--overwrite"])
    assert replaced.exit_code == 0, replaced.output
    assert (frames / "frame_00003.tif").read_bytes()[:2] in (b"II", b"MM")
