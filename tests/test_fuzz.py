"""Fuzzing the parsers (hypothesis): whatever the bytes, only lsgis's own errors come out.

Targets: the navigation reader, the camera reader, the GMML reader (parsing,
schema, checks, and the survey built from it) and the frame decoder. Each
runs :data:`EXAMPLES` inputs (``LSGIS_FUZZ_EXAMPLES``, 300 by default, which
keeps this file under 20 s); docs/reliability.md gives the longer run and
its numbers::

    LSGIS_FUZZ_EXAMPLES=100000 .venv/bin/python -m pytest -q tests/test_fuzz.py --hypothesis-show-statistics

Inputs are structured, not only random bytes: token soups for the text
readers, JSON trees over the camera's keys, and mutations (byte flips, cuts,
inserted XML fragments) of a real GMML file, so that the fuzzing gets past
the first syntax check.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from lsgis.core.geometry import frame_homography
from lsgis.core.navigation import ALTITUDE_RANGE, MAX_COORDINATE
from lsgis.errors import LsgisError
from lsgis.io.camera import read_camera
from lsgis.io.gmml import GmmlDocument, read_gmml, survey_from_gmml
from lsgis.io.images import read_frame
from lsgis.io.navigation import read_navigation

from .reliability import Workspace

# `make test-fast` skips these: hundreds of generated hostile files, each run through a command.
pytestmark = pytest.mark.slow

EXAMPLES = int(os.environ.get("LSGIS_FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))


def refused(exc) -> None:
    """Count a refusal by kind in the statistics (``--hypothesis-show-statistics``)."""
    event(f"refused: {type(exc).__name__}")


def _file(data: bytes, name: str):
    """Write ``data`` to a fresh temporary file; returns (TemporaryDirectory, path)."""
    d = tempfile.TemporaryDirectory()
    path = Path(d.name) / name
    path.write_bytes(data)
    return d, path


XML_FRAGMENTS = [b"<!DOCTYPE GMML>", b"<!ENTITY x 'y'>", b"&x;", b"&amp;", b"<NODE/>", b"</NODES>",
                 b"<EDGE node=\"0\"/>", b"\x00", b"\xff\xfe", b"NaN", b"1e999", b"-1", b"0", b"<![CDATA[", b"]]>",
                 b"<?pi x?>", b"<!-- -->", b"xmlns=\"urn:x\"", b"id=\"0\"", b"\"", b"<", b">", b"\n",
                 b"<HOMOGRAPHY>0 0 0 0 0 0 0 0 0</HOMOGRAPHY>"]

#: Mutations drawn as data, applied to the real file in the test: (operation, where 0..1, payload).
mutations = st.lists(st.tuples(st.sampled_from(["flip", "insert", "delete", "cut", "replace-value"]), st.floats(0, 1),
                               st.one_of(st.sampled_from(XML_FRAGMENTS), st.binary(max_size=8))), min_size=1,
                     max_size=4)
VALUES = [b"NaN", b"-1", b"0", b"1e308", b"abc", b"", b"3.5", b"1e-320", b"99999999999999999999"]


def mutate(original: bytes, ops) -> bytes:
    data = bytearray(original)
    for op, where, payload in ops:
        k = int(where * len(data))
        if op == "flip" and data:
            data[min(k, len(data) - 1)] ^= payload[0] if payload else 0xFF
        elif op == "insert":
            data[k:k] = payload
        elif op == "delete":
            del data[k:k + 1 + len(payload) * 25]
        elif op == "cut":
            del data[k:]
        else:  # an attribute's value or an element's text
            at = data.find(b'"', k)
            end = data.find(b'"', at + 1) if at >= 0 else -1
            if end > at:
                data[at + 1:end] = VALUES[len(payload) % len(VALUES)]
    return bytes(data)


# ----------------------------------------------------------------------------- navigation

NAV_TOKENS = ["img.png", "a/b.png", "564300.25", "4127100", "3.5", "0.1", "-0.01", "0", "-0", "1e308", "1e-320",
              "nan", "NaN", "inf", "-Infinity", "1_000", "١٢", "0x10", "1e999", "", "x", "Image", "Path", "UTMX",
              "1996-07-23T01:46:28Z", "2024-02-30", "838083600", "#", ",", ", ", " ", "\t", "\u00a0", "\u2028",
              "\x0c", "\ufeff", "\x00", "\xe9", "𝟘"]
NEWLINES = ["\n", "\r\n", "\r", "\n\n"]


@st.composite
def token_soup(draw, tokens, newlines):
    lines = []
    for _ in range(draw(st.integers(0, 12))):
        lines.append(" ".join(draw(st.lists(st.sampled_from(tokens), max_size=10))))
    text = "".join(line + draw(st.sampled_from(newlines)) for line in lines)
    encoding = draw(st.sampled_from(["utf-8", "utf-8", "utf-8", "utf-16", "latin-1"]))
    return text.encode(encoding, errors="replace")


GOOD_NAV = ("Image Path UTMX UTMY Altitude Heading Pitch Roll\n# a comment\n"
            + "".join(f"images/f{k}.png {564300 + k * 0.8:.4f} 4127100.0000 3.1 0.1 {0.01 * k:.3f} -0.02\n"
                      for k in range(8))).encode()


@FUZZ
@given(st.one_of(token_soup(NAV_TOKENS, NEWLINES), st.binary(max_size=400), mutations), st.booleans())
def test_fuzz_navigation(data, degrees):
    if isinstance(data, list):  # mutations of a good file
        data = mutate(GOOD_NAV, data)
    d, path = _file(data, "nav.txt")
    with d:
        try:
            nav = read_navigation(path, degrees=degrees)
        except LsgisError as exc:
            return refused(exc)
    event("accepted")
    # What is accepted is usable: finite, in range, one entry a row, lines ascending.
    values = np.column_stack([nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll])
    assert len(nav.images) == len(values) == len(nav.lines) > 0
    assert np.isfinite(values).all() and (np.abs(values[:, :2]) <= MAX_COORDINATE).all()
    assert ((values[:, 2] >= ALTITUDE_RANGE[0]) & (values[:, 2] <= ALTITUDE_RANGE[1])).all()
    assert (np.abs(values[:, 4:]) <= math.pi / 2 + 1e-9).all() and np.all(np.diff(nav.lines) > 0)
    assert all(nav.images)


# ----------------------------------------------------------------------------- camera

CAMERA_KEYS = ["width", "height", "fx", "fy", "cx", "cy", "K", "hfov_deg", "vfov_deg", "resolution_at_1m",
               "lever_arm_m", "distortion", "k1", "focal", ""]
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                         st.sampled_from([64, 48, 77.25, 86.5, 32.0, 24.0, 45.0, 31.0, 0.01, 0, -1]))
def _containers(inner):
    return st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(CAMERA_KEYS), inner, max_size=4))


json_values = st.recursive(json_scalars, _containers, max_leaves=12)


@st.composite
def camera_json(draw):
    spec = draw(st.dictionaries(st.sampled_from(CAMERA_KEYS), json_values, max_size=8))
    if draw(st.booleans()):  # a plausible core, so the fuzzing reaches past "missing"
        spec = {"width": 64, "height": 48, "fx": 77.25, "fy": 86.5, **spec}
    text = json.dumps(spec, allow_nan=True)
    if draw(st.booleans()):
        k = draw(st.integers(0, len(text)))
        text = text[:k] + draw(st.sampled_from(["", "]", "{", "\x00", "NaN", "1e999", "\ufeff", ","])) + text[k:]
    return text.encode("utf-8", errors="replace")


GOOD_CAMERA = json.dumps({"width": 64, "height": 48, "fx": 77.25, "fy": 86.5, "cx": 32.0, "cy": 24.0,
                          "lever_arm_m": [0.17, -0.06, 0.25], "distortion": {"k1": 0.01, "k2": 0.0}}, indent=1).encode()


@FUZZ
@given(st.one_of(camera_json(), st.binary(max_size=200), mutations))
def test_fuzz_camera(data):
    if isinstance(data, list):  # mutations of a good file
        data = mutate(GOOD_CAMERA, data)
    d, path = _file(data, "camera.json")
    with d:
        try:
            camera = read_camera(path)
        except LsgisError as exc:
            return refused(exc)
    event("accepted")
    # An accepted camera gives finite geometry looking straight down.
    H = frame_homography(camera, 564300.0, 4127100.0, 10.0, 0.0, 0.0, 0.0)
    assert np.isfinite(H).all() and camera.width * camera.height > 0


# ----------------------------------------------------------------------------- GMML


_COPIES = {}


def private_copy(template, tmp_path_factory):
    """One copy of the template for the module (the mutants sit beside its images, as IMAGES says)."""
    if template not in _COPIES:
        _COPIES[template] = Workspace(template, tmp_path_factory.mktemp("fuzz")).inp
    return _COPIES[template]


@FUZZ
@given(ops=mutations)
def test_fuzz_gmml(tiny_template, tmp_path_factory, ops):
    folder = private_copy(tiny_template, tmp_path_factory)
    path = folder / "mutant.gmml"
    path.write_bytes(mutate((folder / "survey.gmml").read_bytes(), ops))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            doc = read_gmml(path)
        except LsgisError as exc:
            return refused(exc)
        event("accepted")
        assert isinstance(doc, GmmlDocument)
        assert np.isfinite(doc.H).all() and len(doc.nav) == len(doc.H) > 0
        try:
            survey_from_gmml(path, skip_bad_frames=True)
        except LsgisError:
            pass


# ----------------------------------------------------------------------------- frames

SIGNATURES = [b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"II*\x00", b"MM\x00*", b"II+\x00", b"", b"BM", b"GIF89a"]


@FUZZ
@given(st.one_of(mutations, st.tuples(st.sampled_from(SIGNATURES), st.binary(max_size=300))), st.booleans())
def test_fuzz_frames(tiny_template, data, with_camera):
    camera = read_camera(tiny_template / "camera.json")
    if isinstance(data, tuple):  # a signature and noise
        content = data[0] + data[1]
    else:  # a real frame, damaged
        content = mutate((tiny_template / "images" / "frame_00000.png").read_bytes(), data)
    d, path = _file(content, "frame.png")
    with d:
        try:
            image = read_frame(path, camera if with_camera else None)
        except LsgisError as exc:
            return refused(exc)
    event("accepted")
    assert image.dtype in (np.uint8, np.uint16) and image.ndim in (2, 3)
    if with_camera:
        assert (image.shape[1], image.shape[0]) == camera.size
