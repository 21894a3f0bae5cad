"""Shared fixtures: tiny synthetic surveys rendered in code, with known poses."""

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from lsgis.testing.synth import SurveyFiles, SynthOptions, make_survey

#: A survey exercising every convention at once: attitude, crab, lever arm,
#: a non-default K with an off-centre principal point.
HARD = dict(frames=48, width=192, height=128, fx=240.0, fy=236.0, cx=99.3, cy=61.7, altitude=4.0,
            attitude_deg=4.0, crab_deg=12.0, lever_arm=(0.3, -0.1, 0.2), spacing=1.0, line_spacing=1.6)


@pytest.fixture(scope="session")
def hard_survey(tmp_path_factory):
    """Rendered once per session; tests must not modify its files."""
    return make_survey(tmp_path_factory.mktemp("hard"), SynthOptions(**HARD))


@pytest.fixture(scope="session")
def _small_template(tmp_path_factory):
    """The 12-frame survey :func:`small_survey` copies, rendered once per session."""
    return make_survey(tmp_path_factory.mktemp("small") / "survey",
                       SynthOptions(frames=12, width=96, height=64, altitude=3.0, spacing=0.8, line_spacing=1.2))


@pytest.fixture
def small_survey(tmp_path, _small_template):
    """A fresh copy of a 12-frame survey each test may damage (a copy: rendering it each time cost ~0.7 s a test)."""
    source = Path(_small_template["dir"])
    target = tmp_path / "survey"
    shutil.copytree(source, target)
    def moved(value):
        inside = isinstance(value, Path) and value.is_relative_to(source)
        return target / value.relative_to(source) if inside else copy.deepcopy(value)

    return SurveyFiles({k: moved(v) for k, v in _small_template.items()})


def write_nav(path, rows, header=True):
    """Write a navigation file from rows of tokens."""
    lines = ["Image Path UTMX UTMY Altitude Heading Pitch Roll"] if header else []
    lines += [" ".join(str(t) for t in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_json(path, obj):
    path.write_text(json.dumps(obj))
    return path


@pytest.fixture(scope="session")
def tiny_template(tmp_path_factory):
    """A 12-frame 64 x 48 px survey with its mosaic, GeoPackage and GMML; copy it (tests/reliability.py)."""
    from .reliability import build_template

    return build_template(tmp_path_factory.mktemp("tiny"))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
