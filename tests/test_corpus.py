"""The bad-input corpus: every command, every input kind, one table.

Each row of :data:`CASES` damages a private copy of a tiny survey (or builds a
bad file) and returns the command line to run; the test then checks the
promise: the expected exit code, one line naming the file, line and field
(or the option), no traceback, nothing written by C libraries on stderr,
nothing in the output folder and every input byte-identical. Rows marked
``frame=True`` are one frame's problem: with ``--skip-bad-frames`` the run
completes and lists the frame with the same words.

Adding a case is adding a row: ``Case(id, build, words)`` where ``build(w)``
takes a :class:`~tests.reliability.Workspace` and returns the arguments.
"""

from __future__ import annotations

import json
import re
import struct
import warnings
import zlib
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Callable

import cv2
import numpy as np
import pytest
import rasterio
import rasterio.errors
from affine import Affine

from .reliability import Workspace, assert_clean_failure, invoke, leftovers, snapshot


@dataclass(frozen=True)
class Case:
    id: str
    build: Callable  # Workspace -> list of arguments (damaging the workspace's inputs first)
    words: tuple  # substrings of the one-line message
    exit: int = 1  # 1: lsgis's error; 2: click's usage error
    frame: bool = False  # one frame's problem: --skip-bad-frames lists it and completes

    @property
    def command(self) -> str:
        return self.id.split("/")[0]


# ----------------------------------------------------------------------------- bad files, made here


def png(width, height, dtype=np.uint8, channels=1) -> bytes:
    shape = (height, width) if channels == 1 else (height, width, channels)
    return cv2.imencode(".png", np.zeros(shape, dtype))[1].tobytes()


def encoded(ext, image) -> bytes:
    return cv2.imencode(ext, image)[1].tobytes()


def png_bomb(width=100_000, height=100_000) -> bytes:
    """A valid PNG header claiming ``width x height`` pixels over a few bytes of zeros (10 GB decoded)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = zlib.compress(b"\0" * 1_000_000, 9)  # the first rows; a real bomb would carry them all
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", rows) + chunk(b"IEND", b""))


def cut(data: bytes, fraction=0.5) -> bytes:
    return data[: int(len(data) * fraction)]


def frame(i, content, *extra, **kw):
    """``build`` for cog with frame ``i``'s file replaced: bytes, ``content(w)``, None (removed) or "folder"."""
    def build(w):
        data = content(w) if callable(content) else content
        w.image(i).unlink()
        if data == "folder":
            w.image(i).mkdir()
        elif data is not None:
            w.image(i).write_bytes(data)
        return w.cog(*extra, **kw)
    return build


def grey_frame():
    return (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)


def camera(w, **fields) -> str:
    """The survey's camera file with ``fields`` changed (None removes one)."""
    spec = json.loads(w.camera.read_text())
    for k, v in fields.items():
        if v is None:
            spec.pop(k, None)
        else:
            spec[k] = v
    return str(w.write("cam.json", json.dumps(spec)))


def gmml(w, old, new, count=1) -> str:
    text = w.gmml.read_text()
    assert old in text, old
    return str(w.write("edited.gmml", text.replace(old, new, count)))


def gmml_re(w, pattern, new) -> str:
    text, n = re.subn(pattern, new, w.gmml.read_text(), count=1, flags=re.S)
    assert n == 1, pattern
    return str(w.write("edited.gmml", text))


FIRST_H = r"<HOMOGRAPHY>[^<]*</HOMOGRAPHY>"
XXE = ("<?xml version='1.0'?>\n<!DOCTYPE GMML [<!ENTITY x SYSTEM 'file:///etc/passwd'>]>", "<CRS>&x;")
LAUGHS = ("<?xml version='1.0'?>\n<!DOCTYPE lolz [<!ENTITY lol 'lol'>"
          + "".join(f"<!ENTITY lol{i} '{('&lol%s;' % (i - 1 if i > 1 else '')) * 10}'>" for i in range(1, 10))
          + "]>\n<lolz>&lol9;</lolz>\n")


def sparse(w, name, size) -> str:
    """A file of ``size`` bytes that takes no disk (a hole)."""
    path = w.inp / name
    with open(path, "wb") as f:
        f.truncate(size)
    return str(path)


# ----------------------------------------------------------------------------- navjoin inputs

T0 = datetime(1996, 7, 23, 1, 0, 0, tzinfo=timezone.utc)


def series(w, rows=None, header="time,x,y,altitude,heading,pitch,roll", name="nav.csv") -> str:
    """A 1 Hz navigation series of 100 s; ``rows`` edits: {row index: replacement line}."""
    lines = [header] + [f"{T0.timestamp() + k:.1f},{564300 + 0.1 * k:.2f},4127100.0,8.0,0.1,0.01,0.0"
                        for k in range(100)]
    for k, line in (rows or {}).items():
        lines[k + 1] = line
    return str(w.write(name, "\n".join(lines) + "\n"))


def stamps(w, seconds=(5, 18, 31), folder="shots") -> str:
    path = w.inp / folder
    path.mkdir(exist_ok=True)
    for s in seconds:
        (path / f"ESC.{(T0 + timedelta(seconds=s)).strftime('%y%m%d_%H%M%S')}.png").write_bytes(b"")
    return str(path)


def navjoin(w, *extra, nav=None, images=None, output=None) -> list:
    return ["navjoin", nav or series(w), "--images", images or stamps(w), "-o",
            str(output or w.out / "joined.txt"), "-q", *extra]


# ----------------------------------------------------------------------------- compare inputs


def raster(w, name, crs="EPSG:32625", transform=None) -> str:
    """The mosaic's pixels under another georeferencing."""
    with rasterio.open(w.mosaic) as src:
        data, t = src.read(1), src.transform
    profile = dict(driver="GTiff", width=data.shape[1], height=data.shape[0], count=1, dtype="uint8")
    if crs is not None:
        profile.update(crs=crs, transform=transform or t)
    path = w.inp / name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(path, "w", **profile) as dst:
            dst.write(data, 1)
    return str(path)


# ----------------------------------------------------------------------------- the table

N = "navigation.txt"
R = "--resolution-at-1m"

CASES = [
    # --- navigation files (through every command that reads one)
    Case("cog/nav-not-a-number", lambda w: w.cog(nav=w.set_nav(3, 1, "56430O.1")),
         (N, "line 5", "field 'x'", "not a number")),
    Case("cog/nav-nan", lambda w: w.cog(nav=w.set_nav(2, 2, "NaN")), (N, "line 4", "field 'y'", "finite")),
    Case("cog/nav-infinite", lambda w: w.cog(nav=w.set_nav(1, 5, "-inf")), (N, "line 3", "field 'pitch'")),
    Case("cog/nav-altitude-zero", lambda w: w.cog(nav=w.set_nav(0, 3, "0")), (N, "line 2", "field 'altitude'", "> 0")),
    Case("cog/nav-altitude-negative", lambda w: w.cog(nav=w.set_nav(5, 3, "-3")), (N, "line 7", "field 'altitude'")),
    Case("cog/nav-altitude-1e-300", lambda w: w.cog(nav=w.set_nav(2, 3, "1e-300")),
         (N, "line 4", "field 'altitude'", "not an altitude")),
    Case("cog/nav-altitude-1e300", lambda w: w.cog(nav=w.set_nav(2, 3, "1e300")), (N, "line 4", "field 'altitude'")),
    Case("cog/nav-x-1e300", lambda w: w.cog(nav=w.set_nav(2, 1, "1e300")),
         (N, "line 4", "field 'x'", "not a position")),
    Case("cog/nav-outlier-row", lambda w: w.cog(nav=w.set_nav(2, 1, "1e7")),
         (N, "line 4", "field 'x'", "reaching furthest")),
    Case("cog/nav-missing-columns", lambda w: w.cog(nav=w.write_rows([r[:5] if i == 2 else r for i, r in
                                                                      enumerate(w.rows())])),
         (N, "line 4", "field 'pitch'", "5 columns")),
    Case("cog/nav-extra-columns", lambda w: w.cog(nav=w.write_rows([r + ["0", "1"] if i == 4 else r
                                                                    for i, r in enumerate(w.rows())])),
         (N, "line 6", "field 'column 9'")),
    Case("cog/nav-degrees-without-flag", lambda w: w.cog(nav=w.set_nav(3, 4, "187.0")),
         (N, "line 5", "field 'heading'", "pass --degrees")),
    Case("cog/nav-heading-out-of-range-degrees", lambda w: w.cog("--degrees", nav=w.set_nav(3, 4, "400")),
         (N, "line 5", "field 'heading'", "out of range for degrees")),
    Case("cog/nav-empty", lambda w: w.cog(nav=w.write("empty.txt", "")), ("empty.txt", "no frames")),
    Case("cog/nav-header-only",
         lambda w: w.cog(nav=w.write("h.txt", "Image Path UTMX UTMY Altitude Heading Pitch Roll\n")),
         ("h.txt", "no frames")),
    Case("cog/nav-comments-only", lambda w: w.cog(nav=w.write("c.txt", "# nothing\n\n   # here\n")),
         ("c.txt", "no frames")),
    Case("cog/nav-binary", lambda w: w.cog(nav=w.write("b.txt", b"\x00\x01\x02binary\xff")), ("b.txt", "binary")),
    Case("cog/nav-latin-1",
         lambda w: w.cog(nav=w.write(N, w.nav.read_bytes().replace(b"frame_00005", b"fr\xe9me_00005"))),
         (N, "line 7", "not UTF-8")),
    Case("cog/nav-utf-16", lambda w: w.cog(nav=w.write("u.txt", w.nav.read_text().encode("utf-16"))),
         ("u.txt", "binary")),
    Case("cog/nav-bad-time", lambda w: w.cog(nav=w.write_rows([r + ["1996-07-23T01:46:28Z" if i != 6 else "yesterday"]
                                                               for i, r in enumerate(w.rows())])),
         (N, "line 8", "field 'time'", "not a time")),
    Case("cog/nav-time-on-some-rows", lambda w: w.cog(nav=w.write_rows([r + ["3.0"] if i < 4 else r
                                                                        for i, r in enumerate(w.rows())])),
         (N, "line 6", "field 'time'", "some rows")),
    Case("cog/nav-missing", lambda w: w.cog(nav=w.inp / "nothere.txt"), ("nothere.txt", "file not found")),
    Case("cog/nav-is-a-folder", lambda w: w.cog(nav=w.inp / "images"), ("NAVIGATION", "is a directory"), exit=2),
    Case("cog/nav-hash-in-image-name", lambda w: w.cog(nav=w.set_nav(2, 0, "images/frame#2.png")),
         (N, "line 4", "field 'x'", "1 columns")),
    Case("cog/nav-empty-image-column", lambda w: w.cog(nav=w.write("e.csv", ",564300,4127100,3,0,0,0\n")),
         ("e.csv", "line 1", "field 'image'", "empty image path")),
    Case("cog/nav-horizon", lambda w: w.cog(nav=w.set_nav(4, 5, "1.3")), (N, "line 6", "field 'pitch'", "horizon"),
         frame=True),
    Case("footprints/nav-nan", lambda w: w.footprints(nav=w.set_nav(7, 6, "nan")), (N, "line 9", "field 'roll'")),
    Case("select/nav-not-a-number", lambda w: w.select(nav=w.set_nav(1, 2, "y?")), (N, "line 3", "field 'y'")),
    Case("gmml/nav-altitude-zero", lambda w: w.gmml_cmd(nav=w.set_nav(9, 3, "0.0")),
         (N, "line 11", "field 'altitude'")),
    Case("frames/nav-for-geotiffs", lambda w: w.frames("--index", "0", "--frames-dir", str(w.out / "gt"),
                                                      "--navigation", str(w.set_nav(0, 1, "x")), "--camera",
                                                      str(w.camera)), (N, "line 2", "field 'x'")),

    # --- camera files and camera options
    Case("cog/camera-syntax",
         lambda w: w.cog(camera=w.write("c.json", '{"width": 64, "height": 48,\n "fx": 1 "fy": 2}')),
         ("c.json", "line 2", "JSON syntax error")),
    Case("cog/camera-unknown-key", lambda w: w.cog(camera=camera(w, focal=3)),
         ("cam.json", "field 'focal'", "unknown key")),
    Case("cog/camera-missing-fy", lambda w: w.cog(camera=camera(w, fy=None)), ("cam.json", "field 'fy'", "missing")),
    Case("cog/camera-negative", lambda w: w.cog(camera=camera(w, fy=-1)), ("cam.json", "field 'fy'", "positive")),
    Case("cog/camera-fractional-width", lambda w: w.cog(camera=camera(w, width=64.5)),
         ("cam.json", "field 'width'", "whole number")),
    Case("cog/camera-not-an-object", lambda w: w.cog(camera=w.write("c.json", "[1, 2]")), ("c.json", "JSON object")),
    Case("cog/camera-empty", lambda w: w.cog(camera=w.write("c.json", "")), ("c.json", "JSON syntax error")),
    Case("cog/camera-K-shape", lambda w: w.cog(camera=camera(w, fx=None, fy=None, cx=None, cy=None,
                                                            K=[[77, 0, 32], [0, 86, 24]])), ("cam.json", "field 'K'")),
    Case("cog/camera-K-skew", lambda w: w.cog(camera=camera(w, fx=None, fy=None, cx=None, cy=None,
                                                           K=[[77, 1, 32], [0, 86, 24], [0, 0, 1]])),
         ("cam.json", "field 'K'", "no skew")),
    Case("cog/camera-two-forms", lambda w: w.cog(camera=camera(w, hfov_deg=45, vfov_deg=30)),
         ("cam.json", "field 'hfov_deg'", "only one")),
    Case("cog/camera-fov-180", lambda w: w.cog(camera=camera(w, fx=None, fy=None, cx=None, cy=None, hfov_deg=180,
                                                            vfov_deg=30)), ("cam.json", "field 'hfov_deg'")),
    Case("cog/camera-distortion-key", lambda w: w.cog(camera=camera(w, distortion={"k9": 1})),
         ("cam.json", "field 'distortion.k9'")),
    Case("cog/camera-distortion-value", lambda w: w.cog(camera=camera(w, distortion={"k1": "a"})),
         ("cam.json", "field 'distortion.k1'")),
    Case("cog/camera-lever-arm-length", lambda w: w.cog(camera=camera(w, lever_arm_m=[1, 2])),
         ("cam.json", "field 'lever_arm_m'")),
    Case("cog/camera-lever-arm-huge", lambda w: w.cog(camera=camera(w, lever_arm_m=[1e300, 0, 0])),
         ("cam.json", "field 'lever_arm_m'", "not a lever arm")),
    Case("cog/camera-under-the-seafloor", lambda w: w.cog(camera=camera(w, lever_arm_m=[0, 0, 1.0]),
                                                          nav=w.set_nav(4, 3, "0.5")),
         (N, "line 6", "field 'altitude'", "under the seafloor"), frame=True),
    Case("cog/camera-fx-in-millimetres", lambda w: w.cog(camera=camera(w, fx=2, fy=2)),
         ("cam.json", "field 'fx'", "field of view spans")),
    Case("cog/camera-cx-far-outside", lambda w: w.cog(camera=camera(w, cx=1e300)), ("cam.json", "field 'cx'")),
    Case("cog/camera-width-1e20", lambda w: w.cog(camera=camera(w, width=1e20)), ("cam.json", "field 'width'")),
    Case("cog/camera-nan", lambda w: w.cog(camera=w.write("c.json", '{"width": 64, "height": 48, "fx": NaN, "fy": 8}')),
         ("c.json", "field 'fx'")),
    Case("cog/camera-utf-16", lambda w: w.cog(camera=w.write("c.json", w.camera.read_text().encode("utf-16"))),
         ("c.json", "line 1", "not UTF-8")),
    Case("cog/camera-nested-deep", lambda w: w.cog(camera=w.write("c.json", "[" * 100_000)),
         ("c.json", "nested too deeply")),
    Case("cog/camera-2-MB", lambda w: w.cog(camera=w.write("c.json", " " * 2_000_000)),
         ("c.json", "not a camera file")),
    Case("cog/camera-missing", lambda w: w.cog(camera=w.inp / "none.json"), ("none.json", "file not found")),
    Case("cog/camera-not-the-frames-size", lambda w: w.cog(camera=camera(w, width=96, height=64)),
         (N, "field 'image'", "64x48 pixels, the camera is 96x64")),
    Case("footprints/camera-unknown-key", lambda w: w.footprints(camera=camera(w, Fx=3)), ("cam.json", "field 'Fx'")),
    Case("cog/fov-zero", lambda w: w.cog("--fov", "0", "0", camera=False), ("--fov", "field 'hfov_deg'")),
    Case("cog/fov-and-camera", lambda w: w.cog("--fov", "45", "31"), ("give one of", "--camera and --fov")),
    Case("cog/resolution-negative", lambda w: w.cog(R, "-1", camera=False), (R, "field 'resolution_at_1m'")),
    Case("cog/resolution-too-coarse", lambda w: w.cog(R, "10", camera=False), (R, "field of view spans")),
    Case("cog/no-camera", lambda w: w.cog(camera=False), ("give one of --camera",)),
    Case("select/no-camera", lambda w: w.select(camera=False), ("give one of --camera",)),

    # --- frame images
    Case("cog/image-missing", frame(3, None), (N, "line 5", "field 'image'", "not found"), frame=True),
    Case("cog/image-truncated-png", frame(7, lambda w: cut(w.image(7).read_bytes())),
         (N, "line 9", "field 'image'", "damaged or truncated PNG"), frame=True),
    Case("cog/image-header-only", frame(7, b"\x89PNG\r\n\x1a\ntruncated"),
         (N, "line 9", "field 'image'", "cannot decode"),
         frame=True),
    Case("cog/image-empty-file", frame(2, b""), (N, "line 4", "field 'image'", "not a PNG, JPEG or TIFF"), frame=True),
    Case("cog/image-text-file", frame(2, b"hello\n"), (N, "line 4", "not a PNG, JPEG or TIFF"), frame=True),
    Case("cog/image-wrong-size", frame(9, png(40, 30)), (N, "line 11", "field 'image'", "40x30"), frame=True),
    Case("cog/image-header-100000-squared", frame(4, png_bomb()),
         (N, "line 6", "field 'image'", "100000x100000 pixels, the camera is 64x48"), frame=True),
    Case("cog/image-header-100000-squared-no-camera", frame(0, png_bomb(), "--fov", "45", "31", camera=False),
         (N, "line 2", "field 'image'", "100000 x 100000", "refused before decoding")),
    Case("cog/image-16-bit-among-8", frame(3, png(64, 48, np.uint16)), (N, "line 5", "1 band(s) of uint16"),
         frame=True),
    Case("cog/image-rgb-among-grey", frame(3, png(64, 48, channels=3)), (N, "line 5", "3 band(s)"), frame=True),
    Case("cog/image-float32-tiff", frame(3, encoded(".tif", np.zeros((48, 64), np.float32))),
         (N, "line 5", "pixel type float32"), frame=True),
    Case("cog/image-truncated-jpeg", frame(3, cut(encoded(".jpg", grey_frame()), 0.7)), (N, "line 5", "truncated JPEG"),
         frame=True),
    Case("cog/image-truncated-tiff", frame(3, cut(encoded(".tif", grey_frame()), 0.3)), (N, "line 5", "TIFF"),
         frame=True),
    Case("cog/image-bmp", frame(3, encoded(".bmp", grey_frame())), (N, "line 5", "not a PNG, JPEG or TIFF"),
         frame=True),
    Case("cog/image-is-a-folder", frame(6, "folder"), (N, "line 8", "field 'image'"), frame=True),

    # --- GMML files
    Case("cog/gmml-xxe", lambda w: w.cog_gmml(gmml=w.write("x.gmml", w.gmml.read_text().replace(
        "<?xml version='1.0' encoding='UTF-8'?>", XXE[0]).replace("<CRS>", XXE[1]))), ("x.gmml", "line 2", "DOCTYPE")),
    Case("cog/gmml-billion-laughs", lambda w: w.cog_gmml(gmml=w.write("l.gmml", LAUGHS)),
         ("l.gmml", "line 2", "DOCTYPE")),
    Case("cog/gmml-undefined-entity", lambda w: w.cog_gmml(gmml=gmml(w, "<CRS>", "<CRS>&lol;")),
         ("edited.gmml", "line 4", "not well-formed")),
    Case("cog/gmml-truncated", lambda w: w.cog_gmml(gmml=w.write("t.gmml", cut(w.gmml.read_bytes(), 0.6))),
         ("t.gmml", "not well-formed")),
    Case("cog/gmml-no-resolution", lambda w: w.cog_gmml(gmml=gmml_re(w, r"<RESOLUTION>.*?</RESOLUTION>", "")),
         ("edited.gmml", "line 8", "not valid GMML")),
    Case("cog/gmml-version", lambda w: w.cog_gmml(gmml=gmml(w, 'version="1.0"', 'version="2.0"')),
         ("edited.gmml", "line 2", "fixed value")),
    Case("cog/gmml-singular",
         lambda w: w.cog_gmml(gmml=gmml_re(w, FIRST_H, "<HOMOGRAPHY>0 0 0 0 0 0 0 0 0</HOMOGRAPHY>")),
         ("edited.gmml", "line 15", "field 'HOMOGRAPHY'", "singular")),
    Case("cog/gmml-horizon", lambda w: w.cog_gmml(gmml=gmml_re(
        w, FIRST_H, "<HOMOGRAPHY>26.3 0.0 -14857927.6 0.0 -29.49 121728276.2 1.0 0.0 -564300.0</HOMOGRAPHY>")),
         ("edited.gmml", "line 15", "field 'HOMOGRAPHY'", "horizon")),
    Case("cog/gmml-duplicate-id", lambda w: w.cog_gmml(gmml=gmml(w, '<NODE id="1"', '<NODE id="0"')),
         ("edited.gmml", "Duplicate")),
    Case("cog/gmml-edge-to-later", lambda w: w.cog_gmml(gmml=gmml(w, '<EDGE node="0"', '<EDGE node="5"')),
         ("edited.gmml", "field 'node'", "not earlier")),
    Case("cog/gmml-geographic-crs", lambda w: w.cog_gmml(gmml=gmml(w, "<CRS>EPSG:32625", "<CRS>EPSG:4326")),
         ("edited.gmml", "line 4", "field 'CRS'", "not projected")),
    Case("cog/gmml-utf-16", lambda w: w.cog_gmml(gmml=w.write("u.gmml", w.gmml.read_text().replace(
        "UTF-8", "UTF-16").encode("utf-16"))), ("u.gmml", "not UTF-8")),
    Case("cog/gmml-over-1-GiB", lambda w: w.cog_gmml(gmml=sparse(w, "big.gmml", (1 << 30) + 1)),
         ("big.gmml", "bytes, more than")),
    Case("cog/gmml-missing-image", lambda w: w.cog_gmml(gmml=gmml(w, "images/frame_00003.png", "images/nothere.png")),
         ("edited.gmml", "field 'image'", "not found"), frame=True),
    Case("cog/gmml-huge-node-id",
         lambda w: w.cog_gmml(gmml=gmml_re(w, r'<NODE id="11"', '<NODE id="99999999999999999999"')),
         ("edited.gmml", "field 'id'", "larger than a node id")),
    Case("cog/gmml-infinite-altitude", lambda w: w.cog_gmml(gmml=gmml(w, 'altitude="2.934111" heading',
                                                                  'altitude="2.934111e999" heading')),
         ("edited.gmml", "line 17", "field 'altitude'", "not a finite number")),
    Case("cog/gmml-altitude-1e300", lambda w: w.cog_gmml(gmml=gmml(w, 'altitude="2.934111" heading',
                                                               'altitude="2.934111e300" heading')),
         ("edited.gmml", "line 17", "field 'altitude'", "out of range")),
    Case("cog/gmml-time-on-some-nodes", lambda w: w.cog_gmml(gmml=gmml(w, 'roll="0.0"/>', 'roll="0.0" time="3.0"/>')),
         ("edited.gmml", "field 'time'")),
    Case("cog/gmml-camera-width", lambda w: w.cog_gmml(gmml=gmml(w, '<CAMERA width="64"', '<CAMERA width="640000000"')),
         ("edited.gmml", "line 8", "field 'width'")),
    Case("cog/gmml-xinclude", lambda w: w.cog_gmml(gmml=gmml(w, "<NODES>", '<xi:include xmlns:xi="http://www.w3.org/'
                                                                   '2001/XInclude" href="/etc/passwd" parse="text"/>'
                                                                   "<NODES>")), ("edited.gmml", "not valid GMML")),
    Case("cog/gmml-with-camera", lambda w: w.cog_gmml("--camera", str(w.camera)), ("drop --camera",)),
    Case("cog/gmml-missing", lambda w: w.cog_gmml(gmml=w.inp / "none.gmml"), ("none.gmml", "file not found")),
    Case("cog/gmml-is-navigation", lambda w: w.cog_gmml(gmml=w.nav), (N, "line 1", "not well-formed")),
    Case("cog/gmml-and-navigation", lambda w: ["cog", str(w.nav), "--gmml", str(w.gmml), "-o", str(w.out / "m.tif")],
         ("not both",)),

    # --- CRS strings
    Case("cog/crs-missing", lambda w: w.cog(crs=None), ("--crs: missing",)),
    Case("cog/crs-unknown", lambda w: w.cog(crs="EPSG:99999999"), ("--crs", "not a CRS")),
    Case("cog/crs-geographic", lambda w: w.cog(crs="EPSG:4326"), ("--crs", "not projected")),
    Case("cog/crs-feet", lambda w: w.cog(crs="EPSG:2227"), ("--crs", "US survey foot")),
    Case("cog/crs-empty", lambda w: w.cog(crs=""), ("--crs: missing",)),
    Case("cog/crs-garbage", lambda w: w.cog(crs="+proj=garbage"), ("--crs", "not a CRS")),
    Case("footprints/crs-geographic", lambda w: w.footprints(crs="EPSG:4326"), ("--crs", "not projected")),
    Case("gmml/crs-unknown", lambda w: w.gmml_cmd(crs="nonsense"), ("--crs", "not a CRS")),
    Case("select/crs-geographic", lambda w: w.select(crs="EPSG:4326"), ("--crs", "not projected")),
    Case("frames/crs-geographic", lambda w: w.frames("--index", "0", "--frames-dir", str(w.out / "gt"), "--navigation",
                                                    str(w.nav), "--camera", str(w.camera), "--crs", "EPSG:4326"),
         ("--crs", "not projected")),
    Case("navjoin/crs-geographic", lambda w: navjoin(w, "--crs", "EPSG:4326"), ("--crs", "not projected")),

    # --- cog options
    Case("cog/pixel-size-zero", lambda w: w.cog("--pixel-size", "0"), ("--pixel-size", "positive")),
    Case("cog/pixel-size-tiny", lambda w: w.cog("--pixel-size", "1e-7"), ("--pixel-size", "pixel mosaic")),
    Case("cog/pixel-size-not-a-number", lambda w: w.cog("--pixel-size", "abc"), ("--pixel-size", "not a valid float"),
         exit=2),
    Case("cog/coverage-cell-zero", lambda w: w.cog("--coverage-cell", "0"), ("--coverage-cell", "positive")),
    Case("cog/coverage-cell-tiny", lambda w: w.cog("--coverage-cell", "1e-7"), ("--coverage-cell", "cells wide")),
    Case("cog/workers-zero", lambda w: w.cog("--workers", "0"), ("--workers",)),
    Case("cog/workers-negative", lambda w: w.cog("--workers", "-3"), ("--workers",)),
    Case("cog/max-overlap-3", lambda w: w.cog("--max-overlap", "3"), ("--max-overlap", "[0, 1]")),
    Case("cog/gpkg-is-the-mosaic", lambda w: w.cog("--gpkg", str(w.out / "m.tif")), ("overwrite the input",)),
    Case("cog/output-is-a-folder", lambda w: w.cog(output=w.inp), ("'-o' / '--output'", "is a directory"), exit=2),
    Case("cog/output-is-the-navigation", lambda w: w.cog(output=w.nav), ("overwrite the input",)),
    Case("cog/output-is-the-camera", lambda w: w.cog(output=w.camera), ("overwrite the input",)),
    Case("cog/output-is-a-frame", lambda w: w.cog(output=w.image(3)), ("overwrite the frame", "frame_00003.png")),
    Case("cog/gpkg-is-a-frame", lambda w: w.cog("--gpkg", str(w.image(5))), ("overwrite the frame",)),
    Case("cog/frames-dir-is-a-file", lambda w: w.cog("--frames-dir", str(w.camera)), ("--frames-dir", "is a file"),
         exit=2),
    Case("cog/webp-on-grey", lambda w: w.cog("--compress", "WEBP"), ("--compress", "colour")),
    Case("cog/no-input", lambda w: ["cog", "-o", str(w.out / "m.tif")], ("give NAVIGATION or --gmml",)),
    Case("cog/unknown-blend", lambda w: w.cog("--blend", "median"), ("--blend",), exit=2),

    # --- footprints, select and gmml options
    Case("footprints/output-is-the-navigation", lambda w: w.footprints(output=w.nav), ("overwrite the input",)),
    Case("footprints/output-is-a-frame", lambda w: w.footprints(output=w.image(0)), ("overwrite the frame",)),
    Case("footprints/coverage-cell-negative", lambda w: w.footprints("--coverage-cell", "-1"), ("--coverage-cell",)),
    Case("select/max-overlap-1.5", lambda w: w.select(max_overlap="1.5"), ("--max-overlap", "[0, 1]")),
    Case("select/max-overlap-nan", lambda w: w.select(max_overlap="nan"), ("--max-overlap", "nan")),
    Case("select/output-is-the-navigation", lambda w: w.select(output=w.nav), ("overwrite the input",)),
    Case("gmml/output-is-the-navigation", lambda w: w.gmml_cmd(output=w.nav), ("overwrite the input",)),
    Case("gmml/output-is-a-frame", lambda w: w.gmml_cmd(output=w.image(1)), ("overwrite the frame",)),
    Case("gmml/pixel-size-negative", lambda w: w.gmml_cmd("--pixel-size", "-1"), ("--pixel-size", "positive")),

    # --- frames (the GeoPackage queries)
    Case("frames/gpkg-missing", lambda w: w.frames("--point", "1", "2", gpkg=w.inp / "none.gpkg"),
         ("none.gpkg", "not found")),
    Case("frames/gpkg-is-text", lambda w: w.frames("--point", "1", "2", gpkg=w.nav), (N, "not a GeoPackage")),
    Case("frames/no-query", lambda w: w.frames(), ("give one of --point",)),
    Case("frames/two-queries", lambda w: w.frames("--point", "1", "2", "--bbox", "1", "2", "3", "4"),
         ("--point and --bbox",)),
    Case("frames/bbox-inverted", lambda w: w.frames("--bbox", "4", "4", "1", "1"), ("--bbox", "XMAX > XMIN")),
    Case("frames/wkt-syntax", lambda w: w.frames("--wkt", "POLYGON((0 0, 1"), ("--wkt", "not a geometry")),
    Case("frames/wkt-empty", lambda w: w.frames("--wkt", "POLYGON EMPTY"), ("geometry is empty",)),
    Case("frames/wkt-invalid", lambda w: w.frames("--wkt", "POLYGON((0 0, 1 1, 1 0, 0 1, 0 0))"),
         ("invalid", "Self-intersection")),
    Case("frames/point-nan", lambda w: w.frames("--point", "nan", "nan"), ("invalid",)),
    Case("frames/index-out-of-range", lambda w: w.frames("--index", "999"), ("mosaic.gpkg", "frame index 999")),
    Case("frames/layer-missing", lambda w: w.frames("--point", "1", "2", "--layer", "nope"), ("no layer 'nope'",)),
    Case("frames/layer-not-footprints", lambda w: w.frames("--point", "1", "2", "--layer", "track"),
         ("layer 'track' lacks",)),
    Case("frames/limit-zero", lambda w: w.frames("--point", "564300", "4127100", "--limit", "0"), ("--limit",)),
    Case("frames/limit-negative", lambda w: w.frames("--point", "564300", "4127100", "--limit", "-1"), ("--limit",)),
    Case("frames/geotiffs-without-navigation", lambda w: w.frames("--index", "0", "--frames-dir", str(w.out / "g")),
         ("--frames-dir: needs --navigation",)),
    Case("frames/polygon-missing", lambda w: w.frames("--polygon", str(w.inp / "none.gpkg")),
         ("none.gpkg", "not found")),
    Case("frames/polygon-of-lines", lambda w: w.frames("--polygon", f"{w.gpkg}:track"), ("LineString",)),

    # --- export
    Case("export/mosaic-missing", lambda w: w.export("--window", "0", "0", "5", "5", mosaic=w.inp / "none.tif"),
         ("none.tif", "not found")),
    Case("export/mosaic-is-text", lambda w: w.export("--window", "0", "0", "5", "5", mosaic=w.nav),
         (N, "not a raster")),
    Case("export/no-area", lambda w: w.export(), ("give one of --bbox",)),
    Case("export/two-areas", lambda w: w.export("--window", "0", "0", "5", "5", "--bbox", "1", "2", "3", "4"),
         ("--bbox and --window",)),
    Case("export/window-empty", lambda w: w.export("--window", "0", "0", "0", "5"), ("--window", "positive")),
    Case("export/window-outside", lambda w: w.export("--window", "100", "100", "500", "500"),
         ("--window", "not inside")),
    Case("export/bbox-outside", lambda w: w.export("--bbox", "1", "2", "3", "4"), ("--bbox", "outside the mosaic")),
    Case("export/bbox-inverted", lambda w: w.export("--bbox", "3", "4", "1", "2"), ("--bbox", "XMAX > XMIN")),
    Case("export/bbox-nan", lambda w: w.export("--bbox", "nan", "4", "1", "2"), ("--bbox",)),
    Case("export/unknown-extension", lambda w: w.export("--window", "0", "0", "5", "5", output="a.bmp"),
         ("a.bmp", "unknown extension")),
    Case("export/quality-zero", lambda w: w.export("--window", "0", "0", "5", "5", "--quality", "0", output="a.jpg"),
         ("--quality",)),
    Case("export/output-is-the-mosaic", lambda w: w.export("--window", "0", "0", "5", "5", output=w.mosaic),
         ("overwrite the input",)),
    Case("export/polygon-missing", lambda w: w.export("--polygon", str(w.inp / "none.gpkg")),
         ("none.gpkg", "not found")),
    Case("export/polygon-ambiguous", lambda w: w.export("--polygon", str(w.gpkg)), ("mosaic.gpkg", "3 layers")),
    Case("export/polygon-of-lines", lambda w: w.export("--polygon", f"{w.gpkg}:track"), ("LineString",)),
    Case("export/area-without-pixels", lambda w: w.export("--window", "0", "110", "1", "1"), ("no mosaic pixel",)),

    # --- navjoin
    Case("navjoin/series-missing", lambda w: navjoin(w, nav=str(w.inp / "none.csv")), ("none.csv", "file not found")),
    Case("navjoin/no-header", lambda w: navjoin(w, nav=series(w, header="838083600,1,2,3,4,5,6")),
         ("nav.csv", "line 1", "field 'time'")),
    Case("navjoin/no-time-column", lambda w: navjoin(w, nav=series(w, header="stamp,x,y,altitude,heading,pitch,roll")),
         ("nav.csv", "line 1", "field 'time'", "no time column")),
    Case("navjoin/time-not-increasing",
         lambda w: navjoin(w, nav=series(w, {5: f"{T0.timestamp() + 2:.1f},1,2,8,0,0,0"})),
         ("nav.csv", "line 7", "field 'time'", "increase")),
    Case("navjoin/not-a-number", lambda w: navjoin(w, nav=series(w, {6: f"{T0.timestamp() + 6:.1f},1,2,eight,0,0,0"})),
         ("nav.csv", "line 8", "field 'altitude'", "not a number")),
    Case("navjoin/column-count", lambda w: navjoin(w, nav=series(w, {6: f"{T0.timestamp() + 6:.1f},1,2,8,0,0,0,9"})),
         ("nav.csv", "line 8", "columns")),
    Case("navjoin/images-missing", lambda w: navjoin(w, images=str(w.inp / "none")), ("none", "not found")),
    Case("navjoin/images-empty-folder", lambda w: navjoin(w, images=stamps(w, ())), ("shots", "no images")),
    Case("navjoin/image-without-stamp", lambda w: navjoin(w, images=str(w.inp / "images")),
         ("frame_00000.png", "field 'image'", "no time stamp")),
    Case("navjoin/list-bad-time",
         lambda w: navjoin(w, images=str(w.write("list.txt", "a.png 838083610\nb.png noon\n"))),
         ("list.txt", "line 2", "field 'time'")),
    Case("navjoin/list-three-columns", lambda w: navjoin(w, images=str(w.write("list.txt", "a.png 838083610 x\n"))),
         ("list.txt", "line 1", "field 'column 3'")),
    Case("navjoin/image-outside-the-series", lambda w: navjoin(w, images=stamps(w, (5, 500))),
         ("field 'image'", "outside the navigation's time span"), frame=True),
    Case("navjoin/max-gap-zero", lambda w: navjoin(w, "--max-gap", "0"), ("--max-gap",)),
    Case("navjoin/column-unknown", lambda w: navjoin(w, "--column", "foo=bar"), ("--column", "unknown quantity")),
    Case("navjoin/column-without-name", lambda w: navjoin(w, "--column", "altitude"), ("--column", "QUANTITY=NAME")),
    Case("navjoin/column-not-in-header", lambda w: navjoin(w, "--column", "altitude=dvl"),
         ("nav.csv", "line 1", "field 'altitude'", "no column named 'dvl'")),
    Case("navjoin/time-pattern", lambda w: navjoin(w, "--time-pattern", "%Q"), ("--time-pattern", "%Q")),
    Case("navjoin/time-regex", lambda w: navjoin(w, "--time-regex", "("), ("--time-regex", "not a regular expression")),
    Case("navjoin/nav-time-format", lambda w: navjoin(w, "--nav-time-format", "%Y"),
         ("nav.csv", "line 2", "field 'time'", "'%Y'")),
    Case("navjoin/output-is-the-series", lambda w: navjoin(w, output=w.inp / "nav.csv"), ("overwrite the input",)),
    Case("navjoin/output-is-the-list", lambda w: navjoin(w, images=str(w.write("l.txt", "images/frame_00000.png "
                                                                                      "838083610\n")),
                                                         output=w.inp / "l.txt"), ("overwrite the input", "l.txt")),

    # --- compare
    Case("compare/a-missing", lambda w: w.compare(a=w.inp / "none.tif"), ("none.tif", "field 'a'", "not found")),
    Case("compare/b-is-text", lambda w: w.compare(b=w.nav), (N, "field 'b'", "not a raster")),
    Case("compare/a-without-crs", lambda w: w.compare(a=raster(w, "nocrs.tif", crs=None)),
         ("nocrs.tif", "field 'a'", "no CRS")),
    Case("compare/no-overlap", lambda w: w.compare(b=raster(w, "far.tif", transform=Affine(0.0374, 0, 1000, 0, -0.0374,
                                                                                             2000))),
         ("far.tif", "field 'b'", "does not overlap")),
    Case("compare/geographic", lambda w: w.compare(a=raster(w, "geo.tif", crs="EPSG:4326",
                                                            transform=Affine(1e-4, 0, -32, 0, -1e-4, 37))),
         ("geo.tif", "field 'a'", "projected")),
    Case("compare/rotated", lambda w: w.compare(a=raster(w, "rot.tif", transform=Affine(0.0374, 0.01, 564298, 0.01,
                                                                                          -0.0374, 4127103))),
         ("rot.tif", "field 'a'", "rotated")),
    Case("compare/k-sigma-zero", lambda w: w.compare("--k-sigma", "0"), ("--k-sigma",)),
    Case("compare/threshold-negative", lambda w: w.compare("--threshold", "-1"), ("--threshold",)),
    Case("compare/clean-negative", lambda w: w.compare("--clean", "-1"), ("--clean",)),
    Case("compare/changes-is-the-difference", lambda w: w.compare("--changes", str(w.out / "d.tif")),
         ("overwrite the input",)),
    Case("compare/output-is-a", lambda w: w.compare(output=w.mosaic), ("overwrite the input",)),
    Case("compare/shift-nan", lambda w: w.compare("--shift", "nan", "0"), ("--shift", "finite")),

    # --- optimize: fixes and fiducials files, options (its registration and solving: tests/test_optimize.py)
    Case("optimize/fixes-unknown-image",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "images/frame_00001.png 1 2 0.1\n"
                                                        "images/nope.png 1 2 0.1\n"))),
         ("fx.txt", "line 2", "field 'image'", "not in the navigation")),
    Case("optimize/fixes-not-a-number",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "images/frame_00001.png 1 y2 0.1\n"))),
         ("fx.txt", "line 1", "field 'y'", "not a number")),
    Case("optimize/fixes-sigma-zero",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "# c\nimages/frame_00001.png 1 2 0\n"))),
         ("fx.txt", "line 2", "field 'sigma_m'", "> 0")),
    Case("optimize/fixes-missing-column",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "images/frame_00001.png 1 2\n"))),
         ("fx.txt", "line 1", "field 'sigma_m'", "3 columns")),
    Case("optimize/fixes-twice",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "images/frame_00001.png 1 2 1\n"
                                                                 "images/frame_00001.png 1 2 1\n"))),
         ("fx.txt", "line 2", "fixed twice")),
    Case("optimize/fixes-empty", lambda w: w.optimize("--fixes", str(w.write("fx.txt", "# none\n"))),
         ("fx.txt", "no fixes")),
    Case("optimize/fixes-binary", lambda w: w.optimize("--fixes", str(w.write("fx.bin", b"\x00\x01\xffz"))),
         ("fx.bin", "binary")),
    Case("optimize/fixes-missing-file", lambda w: w.optimize("--fixes", str(w.inp / "none.txt")),
         ("none.txt", "file not found")),
    Case("optimize/fiducials-undefined",
         lambda w: w.optimize("--fiducials", str(w.write("fd.txt", "seen A images/frame_00001.png 3 4\n"))),
         ("fd.txt", "line 1", "field 'name'", "not defined")),
    Case("optimize/fiducials-unseen",
         lambda w: w.optimize("--fiducials", str(w.write("fd.txt", "landmark A 1 2 0.1\n"))),
         ("fd.txt", "line 1", "seen in no frame")),
    Case("optimize/fiducials-bad-row",
         lambda w: w.optimize("--fiducials", str(w.write("fd.txt", "landmark A 1 2 0.1\nspotted A 1\n"))),
         ("fd.txt", "line 2", "field 'column 1'")),
    Case("optimize/fiducials-u-not-a-number",
         lambda w: w.optimize("--fiducials", str(w.write("fd.txt", "landmark A 1 2 0.1\n"
                                                                    "seen A images/frame_00001.png u 4\n"))),
         ("fd.txt", "line 2", "field 'u'")),
    Case("optimize/nav-not-a-number", lambda w: w.optimize(nav=w.set_nav(3, 2, "4127l00")),
         (N, "line 5", "field 'y'")),
    Case("optimize/camera-missing-fx", lambda w: w.optimize(camera=camera(w, fx=None)), ("cam.json", "fx")),
    Case("optimize/crs-missing", lambda w: w.optimize(crs=None), ("--crs: missing", "EPSG:32625")),
    Case("optimize/crs-geographic", lambda w: w.optimize(crs="EPSG:4326"), ("--crs", "projected")),
    Case("optimize/nav-sigma-zero", lambda w: w.optimize("--nav-sigma", "0"), ("--nav-sigma", "positive")),
    Case("optimize/rounds-zero", lambda w: w.optimize("--rounds", "0"), ("--rounds",)),
    Case("optimize/output-is-the-navigation", lambda w: w.optimize(output=w.nav), ("overwrite the input",)),
    Case("optimize/report-is-the-output",
         lambda w: w.optimize("--report", str(w.out / "opt.txt")), ("overwrite the input",)),
    Case("optimize/output-is-the-fixes",
         lambda w: w.optimize("--fixes", str(w.write("fx.txt", "images/frame_00001.png 1 2 1\n")),
                              output=w.inp / "fx.txt"), ("overwrite the input",)),
    Case("optimize/image-missing", lambda w: (w.image(4).unlink(), w.optimize())[1],
         ("line 6", "field 'image'", "not found")),

    Case("optimize/output-is-a-frame", lambda w: w.optimize(output=w.image(2)), ("overwrite the frame",)),
    Case("optimize/camera-under-the-seafloor",
         lambda w: w.optimize(camera=camera(w, lever_arm_m=[0, 0, 1.0]), nav=w.set_nav(4, 3, "0.5")),
         (N, "line 6", "field 'altitude'", "under the seafloor")),
    Case("select/output-is-a-frame", lambda w: w.select(output=w.image(2)), ("overwrite the frame",)),
    Case("select/camera-under-the-seafloor",
         lambda w: w.select(camera=camera(w, lever_arm_m=[0, 0, 1.0]), nav=w.set_nav(4, 3, "0.5")),
         (N, "line 6", "field 'altitude'", "under the seafloor")),

    # --- heading
    Case("heading/output-is-a-frame", lambda w: w.heading(output=w.image(2)), ("overwrite the frame",)),
    Case("heading/camera-under-the-seafloor",
         lambda w: w.heading(camera=camera(w, lever_arm_m=[0, 0, 1.0]), nav=w.set_nav(4, 3, "0.5")),
         (N, "line 6", "field 'altitude'", "under the seafloor")),
    Case("heading/nav-infinite", lambda w: w.heading(nav=w.set_nav(2, 4, "inf")), (N, "line 4", "field 'heading'")),
    Case("heading/camera-negative-fy", lambda w: w.heading(camera=camera(w, fy=-3)), ("cam.json", "fy")),
    Case("heading/window-one", lambda w: w.heading("--window", "1"), ("window",)),
    Case("heading/output-is-the-navigation", lambda w: w.heading(output=w.nav), ("overwrite the input",)),

    # --- synth
    Case("synth/no-frames", lambda w: ["synth", str(w.out / "s"), "--frames", "0", "-q"], ("--frames",)),
    Case("synth/out-dir-is-a-file", lambda w: ["synth", str(w.nav), "-q"], ("OUT_DIR", "is a file"), exit=2),
]

BY_ID = {c.id: c for c in CASES}
assert len(BY_ID) == len(CASES), "case ids must be unique"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_fails_cleanly(case, tiny_template, tmp_path, capfd):
    w = Workspace(tiny_template, tmp_path)
    args = case.build(w)
    before = snapshot(w.inp)
    capfd.readouterr()
    result = invoke(args)
    assert_clean_failure(result, capfd.readouterr().err, case.words, case.exit)
    assert snapshot(w.inp) == before, "an input changed"
    assert leftovers(w.out) == [], "something was written"


@pytest.mark.parametrize("case", [c for c in CASES if c.frame], ids=[c.id for c in CASES if c.frame])
def test_bad_frame_is_listed_and_skipped(case, tiny_template, tmp_path, capfd):
    w = Workspace(tiny_template, tmp_path)
    args = case.build(w) + ["--skip-bad-frames"]
    before = snapshot(w.inp)
    capfd.readouterr()
    result = invoke(args)
    assert result.exit_code == 0, result.stderr
    assert capfd.readouterr().err == ""
    lines = result.stderr.splitlines()
    assert "lsgis: skipped 1 bad frame(s):" in lines, result.stderr
    at = lines.index("lsgis: skipped 1 bad frame(s):")
    entry = lines[at + 1]
    assert entry.startswith("  ") and not any(line.startswith("  ") for line in lines[at + 2:]), result.stderr
    for word in case.words:
        assert word in entry, (word, entry)
    assert snapshot(w.inp) == before
    assert leftovers(w.out), "the run made nothing"


def test_the_corpus_covers_every_command_and_input_kind():
    counts = {}
    for c in CASES:
        counts[c.command] = counts.get(c.command, 0) + 1
    assert set(counts) >= {"cog", "footprints", "frames", "select", "export", "gmml", "navjoin", "compare", "synth",
                           "optimize", "heading"}
    kinds = {c.id.split("/")[1].split("-")[0] for c in CASES}
    assert {"nav", "camera", "image", "gmml", "crs", "fixes", "fiducials"} <= kinds
    assert len(CASES) >= 30
