"""Navigation file parsing (spec "Navigation file")."""

import math

import numpy as np
import pytest
from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.errors import LsgisError, NavigationError, OptionError
from lsgis.io import navigation as navigation_module
from lsgis.io.navigation import read_navigation, write_navigation

from .conftest import write_nav

SEED_ROWS = [
    ["./Images/ESC.960723_014628.0595.png", 564300.6113, 4127126.725, 7.9424, 3.269538, 0, 0],
    ["./Images/ESC.960723_014641.0596.png", 564300.6482, 4127129.847, 8.134399, 3.269538, 0, 0],
]


def test_seed_table_a1_with_header(tmp_path):
    nav = read_navigation(write_nav(tmp_path / "nav.txt", SEED_ROWS))
    assert nav.images == [r[0] for r in SEED_ROWS]
    assert nav.x.tolist() == [564300.6113, 564300.6482]
    assert nav.heading[0] == 3.269538
    assert nav.lines.tolist() == [2, 3]
    assert nav.paths[0] == tmp_path / "Images" / "ESC.960723_014628.0595.png"


def test_commas_comments_blank_lines_and_absolute_paths(tmp_path):
    text = ("# survey\n\n/abs/a b.png, 1, 2, 3, 0.1, 0.0, 0.0  # trailing\n"
            "rel.png,4,5,6,0.2,0.01,-0.01\n")
    (tmp_path / "n.csv").write_text(text)
    nav = read_navigation(tmp_path / "n.csv")
    assert nav.images == ["/abs/a b.png", "rel.png"]
    assert nav.lines.tolist() == [3, 4]
    assert str(nav.paths[0]) == "/abs/a b.png"
    assert nav.roll[1] == -0.01


def test_degrees_are_converted(tmp_path):
    nav = read_navigation(write_nav(tmp_path / "n.txt", [["a.png", 1, 2, 3, 90, 5, -3]]), degrees=True)
    assert nav.heading[0] == pytest.approx(math.pi / 2)
    assert nav.pitch[0] == pytest.approx(math.radians(5))


def test_optional_time_column(tmp_path):
    nav = read_navigation(write_nav(tmp_path / "n.txt", [["a.png", 1, 2, 3, 0, 0, 0, "1996-07-23T01:46:28Z"],
                                                         ["b.png", 1, 2, 3, 0, 0, 0, "1996-07-23T01:46:41Z"]]))
    assert nav.time[1] - nav.time[0] == 13.0


def test_round_trip_keeps_unit_and_values(tmp_path, rng):
    rows = [[f"f{i}.png", *rng.uniform(0, 1e3, 2).round(4), 5.5, *np.round(rng.uniform(0, 90, 3), 6)]
            for i in range(5)]
    nav = read_navigation(write_nav(tmp_path / "n.txt", rows), degrees=True)
    write_navigation(tmp_path / "out.txt", nav)
    back = read_navigation(tmp_path / "out.txt", degrees=True)
    assert back.images == nav.images
    assert np.allclose(back.heading, nav.heading, atol=1e-9)
    assert np.allclose(back.x, nav.x, atol=1e-4)


BAD = [
    ("non-numeric", [["a.png", "x1", 2, 3, 0, 0, 0]], 2, "x"),
    ("nan", [["a.png", 1, 2, "nan", 0, 0, 0]], 2, "altitude"),
    ("inf", [["a.png", 1, 2, 3, "inf", 0, 0]], 2, "heading"),
    ("missing columns", [["a.png", 1, 2, 3, 0, 0, 0], ["b.png", 1, 2, 3, 0]], 3, "pitch"),
    ("too many columns", [["a.png", 1, 2, 3, 0, 0, 0, 5, 6]], 2, "column 9"),
    ("altitude zero", [["a.png", 1, 2, 0, 0, 0, 0]], 2, "altitude"),
    ("altitude negative", [["a.png", 1, 2, -1.5, 0, 0, 0]], 2, "altitude"),
    ("degrees without --degrees", [["a.png", 1, 2, 3, 187.0, 0, 0]], 2, "heading"),
    ("bad time", [["a.png", 1, 2, 3, 0, 0, 0, "yesterday"]], 2, "time"),
]


@pytest.mark.parametrize("name,rows,line,field", BAD, ids=[b[0] for b in BAD])
def test_bad_rows_name_file_line_and_field(tmp_path, name, rows, line, field):
    path = write_nav(tmp_path / "nav.txt", rows)
    with pytest.raises(NavigationError) as info:
        read_navigation(path)
    err = info.value
    assert (err.line, err.field) == (line, field)
    assert str(err).startswith(f"{path}, line {line}, field '{field}': ")
    assert isinstance(err, ValueError) and isinstance(err, LsgisError)


@pytest.mark.parametrize("content,expect", [
    (b"", "no frames"), (b"# only a comment\n\n", "no frames"),
    (b"Image Path UTMX UTMY Altitude Heading Pitch Roll\n", "no frames"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary"), (b"a.png 1 2 3 0 0 0\n\xff\xfe bad\n", "UTF-8"),
])
def test_empty_or_binary_files(tmp_path, content, expect):
    path = tmp_path / "nav.txt"
    path.write_bytes(content)
    with pytest.raises(NavigationError, match=expect):
        read_navigation(path)


def test_missing_file(tmp_path):
    with pytest.raises(NavigationError, match="not found"):
        read_navigation(tmp_path / "nope.txt")


# ----------------------------------------------------------------------------- the depth column

HEADER = "Image Path UTMX UTMY Altitude Heading Pitch Roll"
ROW = "a.png 564300.5 4127100.25 3.5 0.1 0.01 -0.02"


def nav_text(tmp_path, text):
    path = tmp_path / "nav.txt"
    path.write_text(text)
    return path


@pytest.mark.parametrize("header,rows,time,depth", [
    (f"{HEADER} Depth", [f"{ROW} 1712.5", f"{ROW} 1713"], None, [1712.5, 1713.0]),
    (f"{HEADER} Time Depth", [f"{ROW} 838083600 1712.5", f"{ROW} 838083613 -2.5"], [838083600.0, 838083613.0],
     [1712.5, -2.5]),
    (f"{HEADER} depth TIME", [f"{ROW} 1712.5 1996-07-23T01:46:28Z"], [838086388.0], [1712.5]),
    (f"{HEADER} Time", [f"{ROW} 838083600"], [838083600.0], None),  # as before depth existed
    ("Image Path,UTMX,UTMY,Altitude,Heading,Pitch,Roll,Depth", [ROW.replace(" ", ",") + ",0"], None, [0.0]),
])
def test_the_header_names_the_extra_columns(tmp_path, header, rows, time, depth):
    nav = read_navigation(nav_text(tmp_path, "\n".join([header, *rows]) + "\n"))
    assert (None if nav.time is None else nav.time.tolist()) == time
    assert (None if nav.depth is None else nav.depth.tolist()) == depth
    assert nav.x.tolist() == [564300.5] * len(rows) and nav.altitude.tolist() == [3.5] * len(rows)


def test_without_a_header_one_extra_column_is_a_time_and_depth_column_says_otherwise(tmp_path):
    path = nav_text(tmp_path, f"{ROW} 1712.5\n{ROW} 1713.5\n")
    plain = read_navigation(path)
    assert plain.time.tolist() == [1712.5, 1713.5] and plain.depth is None
    nav = read_navigation(path, depth_column=8)
    assert nav.time is None and nav.depth.tolist() == [1712.5, 1713.5]
    both = nav_text(tmp_path, f"{ROW} 1996-07-23T01:46:28Z 1712.5\n")
    nav = read_navigation(both, depth_column=9)
    assert nav.time.tolist() == [838086388.0] and nav.depth.tolist() == [1712.5]
    nav = read_navigation(nav_text(tmp_path, f"{ROW} 1712.5 838083600\n"), depth_column=8)
    assert nav.time.tolist() == [838083600.0] and nav.depth.tolist() == [1712.5]
    # A header that does not name its extra column: one time, as before, unless told.
    renamed = nav_text(tmp_path, f"{HEADER} Timestamp\n{ROW} 1712.5\n")
    assert read_navigation(renamed).time.tolist() == [1712.5]
    assert read_navigation(renamed, depth_column=8).depth.tolist() == [1712.5]


@pytest.mark.parametrize("with_time", [False, True])
@pytest.mark.parametrize("degrees", [False, True])
def test_depth_round_trips_through_write_navigation(tmp_path, rng, with_time, degrees):
    n = 6
    nav = read_navigation(write_nav(tmp_path / "n.txt", [[f"f{i}.png", 1.0 + i, 2.0, 3.0, 0.5, 0.01, -0.02]
                                                         for i in range(n)]), degrees=degrees)
    nav.depth = rng.uniform(-50, 11000, n).round(4)
    nav.time = (838083600.0 + 13.0 * np.arange(n)) if with_time else None
    write_navigation(tmp_path / "out.txt", nav)
    header = (tmp_path / "out.txt").read_text().splitlines()[0]
    assert header.endswith(" Time Depth" if with_time else "Roll Depth")
    back = read_navigation(tmp_path / "out.txt", degrees=degrees)
    assert back.depth.tolist() == nav.depth.tolist()
    assert (back.time is None) == (not with_time)
    if with_time:
        assert back.time.tolist() == nav.time.tolist()
    assert np.allclose(back.heading, nav.heading, atol=1e-9) and back.images == nav.images


BAD_DEPTH = [("not a number", "deep", "not a number: 'deep'"), ("nan", "nan", "not a finite number"),
             ("infinite", "-inf", "not a finite number"), ("too deep", "12000.5", "not a vehicle's depth"),
             ("far above the water", "-150", "not a vehicle's depth"), ("overflow", "1e400", "not a finite")]


@pytest.mark.parametrize("name,token,words", BAD_DEPTH, ids=[b[0] for b in BAD_DEPTH])
def test_a_bad_depth_names_file_line_field_and_unit(tmp_path, name, token, words):
    path = nav_text(tmp_path, f"{HEADER} Time Depth\n{ROW} 1 10\n# a comment\n{ROW} 2 {token}\n{ROW} 3 10\n")
    with pytest.raises(NavigationError) as info:
        read_navigation(path)
    err = info.value
    assert (err.line, err.field) == (4, "depth")
    assert str(err).startswith(f"{path}, line 4, field 'depth': ") and words in str(err)
    assert "metres below the sea surface, positive down" in str(err)


def test_depth_on_some_rows_only_names_the_first_row_without_it(tmp_path):
    path = nav_text(tmp_path, f"{HEADER} Time Depth\n{ROW} 1 10\n{ROW} 2 11\n{ROW} 3\n{ROW} 4\n")
    with pytest.raises(NavigationError, match="depth is given on some rows but not this one") as info:
        read_navigation(path)
    assert (info.value.line, info.value.field) == (4, "depth")
    path = nav_text(tmp_path, f"{HEADER} Depth Time\n{ROW} 10 1\n{ROW} 11\n")  # the time is the one missing
    with pytest.raises(NavigationError, match="time is given on some rows") as info:
        read_navigation(path)
    assert (info.value.line, info.value.field) == (3, "time")


@pytest.mark.parametrize("header,column,word", [
    (f"{HEADER} Foo Depth", 8, "Foo"),    # the header's last words name columns 8 and 9
    (f"{HEADER} Time Foo", 9, "Foo"),
    (f"{HEADER} Depth Depth", 9, "Depth"),  # named twice
    (f"{HEADER} Depth", 8, "Roll"),       # 9 columns, the header names one extra
])
def test_an_unknown_header_word_for_an_extra_column_names_the_header_line_and_column(tmp_path, header, column,
                                                                                       word):
    path = nav_text(tmp_path, f"# survey 7\n{header}\n{ROW} 1 10\n")
    with pytest.raises(NavigationError) as info:
        read_navigation(path)
    assert (info.value.line, info.value.field) == (2, f"column {column}")
    assert f"word for column {column} is {word!r}" in str(info.value) and "line 3 has 9 columns" in str(info.value)


def test_nine_columns_without_names_are_refused_as_before(tmp_path):
    path = nav_text(tmp_path, f"{HEADER}\n{ROW} 1 10\n")
    with pytest.raises(NavigationError, match="`depth_column`") as info:
        read_navigation(path)
    assert (info.value.line, info.value.field) == (2, "column 9")
    with pytest.raises(NavigationError) as info:
        read_navigation(nav_text(tmp_path, f"{ROW} 1 10 11\n"), depth_column=9)
    assert (info.value.line, info.value.field) == (1, "column 10")


@pytest.mark.parametrize("value", [7, 10, 0, -1, "8", 8.0, True])
def test_a_bad_depth_column_is_an_option_error_before_the_file_is_read(tmp_path, value):
    with pytest.raises(OptionError, match=r"^`depth_column`: ") as info:
        read_navigation(tmp_path / "missing.txt", depth_column=value)
    assert info.value.parameter == "depth_column"


def test_depth_column_against_the_file(tmp_path):
    # The header says column 8 is the depth: another column is a contradiction.
    with pytest.raises(OptionError, match="names column 8 depth"):
        read_navigation(nav_text(tmp_path, f"{HEADER} Depth\n{ROW} 10\n"), depth_column=9)
    with pytest.raises(OptionError, match="names column 8 time"):
        read_navigation(nav_text(tmp_path, f"{HEADER} Time\n{ROW} 10\n"), depth_column=8)
    # Agreeing with it, or naming the column it leaves unnamed, is fine.
    assert read_navigation(nav_text(tmp_path, f"{HEADER} Time\n{ROW} 1 10\n"), depth_column=9).depth.tolist() == [10]
    # A depth column no row has.
    with pytest.raises(NavigationError, match="no depth in column 9") as info:
        read_navigation(nav_text(tmp_path, f"{HEADER}\n{ROW} 1\n{ROW} 2\n"), depth_column=9)
    assert (info.value.line, info.value.field) == (2, "depth")


def _outcome(path, **kwargs):
    try:
        nav = read_navigation(path, **kwargs)
    except NavigationError as exc:
        return str(exc)
    return (nav.images, nav.x.tolist(), nav.lines.tolist(), None if nav.time is None else nav.time.tolist(),
            None if nav.depth is None else nav.depth.tolist())


@pytest.mark.parametrize("damage", [None, (5, 8, "nan"), (5, 3, "-1"), (2, 8, "x"), (9, 8, "99999"),
                                    (9, 2, "x"), (11, 7, "yesterday")])
def test_block_size_changes_no_depth_result_and_no_error(tmp_path, monkeypatch, damage):
    """The vectorised blocks give what one block gives, errors in file order: a bad depth (column 9) before a
    bad altitude on a later row, and after a bad value earlier in the same block."""
    rows = [[f"f{k}.png", 564300 + k, 4127100, 3.5, 0.1, 0.0, 0.0, 838083600 + k, 1700 + k] for k in range(14)]
    if damage:
        rows[damage[0]][damage[1]] = damage[2]
        rows[damage[0] + 1][3] = "-2"  # a later bad altitude, never the first error
    path = nav_text(tmp_path, "\n".join([HEADER + " Time Depth"] + [" ".join(map(str, r)) for r in rows]) + "\n")
    whole = _outcome(path)
    if damage is None:
        assert whole[4] == [1700.0 + k for k in range(14)] and whole[3][0] == 838083600.0
    else:
        field = {8: "depth", 7: "time", 3: "altitude", 2: "y"}[damage[1]]
        assert f"line {damage[0] + 2}, field '{field}'" in whole
    for block in (1, 2, 3, 5, 13):
        monkeypatch.setattr(navigation_module, "BLOCK_ROWS", block)
        assert _outcome(path) == whole, block


def test_depth_column_reaches_the_commands_that_read_a_survey(small_survey, tmp_path):
    """``--depth-column`` (every command taking the survey options) reads a header-less column 8 as the depth;
    a header naming it needs no flag; the flag's errors name the flag."""
    nav = small_survey["navigation"]
    lines = nav.read_text().splitlines()
    depths = [1700.0 + 0.25 * k for k in range(len(lines) - 1)]
    nav.write_text("".join(f"{row} {d}\n" for row, d in zip(lines[1:], depths)))  # no header: column 8 is a time
    survey = ["--camera", str(small_survey["camera"]), "--crs", "EPSG:32625", "-q"]
    out = tmp_path / "out"
    out.mkdir()
    res = CliRunner().invoke(cli, ["select", str(nav), *survey, "--max-overlap", "1", "--depth-column", "8",
                                   "-o", str(out / "sel.txt")])
    assert res.exit_code == 0, res.output
    kept = read_navigation(out / "sel.txt")
    assert len(kept) == len(depths) and kept.depth.tolist() == depths and kept.time is None
    res = CliRunner().invoke(cli, ["select", str(nav), *survey, "--max-overlap", "1", "-o", str(out / "t.txt")])
    assert res.exit_code == 0 and read_navigation(out / "t.txt").time.tolist() == depths  # as before: a time
    res = CliRunner().invoke(cli, ["footprints", str(nav), *survey, "--depth-column", "8", "-o", str(out / "f.gpkg")])
    assert res.exit_code == 0, res.output
    for flag in ("9", "7"):
        res = CliRunner().invoke(cli, ["cog", str(nav), *survey, "--depth-column", flag, "-o", str(out / "m.tif")])
        assert res.exit_code == 1 and "--depth-column" in res.output and "`" not in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1 and not (out / "m.tif").exists()
    nav.write_text("\n".join([lines[0] + " Depth"] + [f"{row} {d}" for row, d in zip(lines[1:], depths)]) + "\n")
    res = CliRunner().invoke(cli, ["cog", str(nav), *survey, "-o", str(out / "m.tif")])
    assert res.exit_code == 0, res.output
    assert (out / "m.tif").is_file()
