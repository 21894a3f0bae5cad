"""Navigation file parsing (spec "Navigation file")."""

import math

import numpy as np
import pytest

from lsgis.errors import LsgisError, NavigationError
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
