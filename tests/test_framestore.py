"""The frame store: frames the lamp correction decoded, read back by the compositor instead of decoding them again."""

import numpy as np
import pytest
import rasterio
from pyproj import CRS

import lsgis.mosaic.compositor as compositor
from lsgis.core.survey import prepare_survey
from lsgis.errors import LsgisError
from lsgis.io.camera import read_camera
from lsgis.io.navigation import read_navigation
from lsgis.mosaic.framestore import FrameStore
from lsgis.testing.synth import make_survey, realistic_options
from lsgis.workflows import build_mosaic

# `make test-fast` skips these: whole mosaics with and without the frame store.
pytestmark = pytest.mark.slow


def test_frames_come_back_as_they_were_put(tmp_path):
    store = FrameStore(tmp_path / "store", budget_bytes=10_000)
    grey = np.arange(40 * 60, dtype=np.uint8).reshape(40, 60)
    rgb16 = np.arange(10 * 20 * 3, dtype=np.uint16).reshape(10, 20, 3) * 50
    assert store.put(3, grey) and store.put(7, rgb16[:, ::-1])  # a view: kept as its values
    assert np.array_equal(store.get(3), grey) and store.get(3).dtype == np.uint8
    assert np.array_equal(store.get(7), rgb16[:, ::-1]) and store.get(7).dtype == np.uint16
    assert store.get(4) is None  # never put
    # over the budget: refused, and not half-kept
    assert not store.put(8, np.zeros((100, 100), np.uint8)) and store.get(8) is None
    assert len(store) == 2 and store.used == grey.nbytes + rgb16.nbytes
    # a file gone or cut short since: None (the caller decodes the frame), never an error
    (tmp_path / "store" / "0000003.raw").unlink()
    (tmp_path / "store" / "0000007.raw").write_bytes(b"\0" * 10)
    assert store.get(3) is None and store.get(7) is None
    store.remove()
    assert not (tmp_path / "store").exists()


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    paths = make_survey(tmp_path_factory.mktemp("store"), realistic_options(frames=24, width=192, height=128,
                                                                            seed=4))
    return paths["dir"]


def _survey(d):
    return prepare_survey(read_navigation(d / "navigation.txt"), read_camera(d / "camera.json"))


def _decodes(monkeypatch):
    """Frames the compositor decodes (the planning pass's decoding is in lsgis.mosaic.illumination)."""
    seen = []
    real = compositor.read_frame
    monkeypatch.setattr(compositor, "read_frame", lambda path, *a, **k: seen.append(str(path)) or real(path, *a, **k))
    return seen


@pytest.mark.parametrize("budget_frames", [None, 10])
def test_the_compositor_reads_the_planning_pass_frames_and_the_mosaic_is_the_same(realistic, tmp_path, monkeypatch,
                                                                                  budget_frames):
    survey = _survey(realistic)
    crs = CRS.from_epsg(32625)
    off = build_mosaic(survey, crs, tmp_path / "off" / "m.tif", keep_frames=False)
    frame_bytes = 192 * 128 * 3
    if budget_frames is not None:  # a disk with room for 10 frames: the others are decoded again
        real = FrameStore.beside
        monkeypatch.setattr(FrameStore, "beside", staticmethod(
            lambda path, budget_bytes=None: real(path, budget_frames * frame_bytes)))
    made = []
    real_init = FrameStore.__init__

    def spy(self, *a, **k):
        real_init(self, *a, **k)
        made.append(self)
    monkeypatch.setattr(FrameStore, "__init__", spy)
    decoded = _decodes(monkeypatch)
    on = build_mosaic(survey, crs, tmp_path / "on" / "m.tif", keep_frames=True)
    kept = len(survey) if budget_frames is None else budget_frames
    assert len(made) == 1
    assert len(decoded) == len(survey) - kept, (len(decoded), kept)
    with rasterio.open(off.mosaic) as a, rasterio.open(on.mosaic) as b:
        assert np.array_equal(a.read(), b.read()) and np.array_equal(a.read_masks(1), b.read_masks(1))
    # the store's folder is gone, and nothing else was left beside the outputs
    assert not made[0].folder.exists()
    assert sorted(p.name for p in (tmp_path / "on").iterdir()) == ["m.coverage.tif", "m.gpkg", "m.tif"]


def test_no_store_for_raw_pixels_and_none_left_after_a_failure(realistic, tmp_path, monkeypatch):
    survey = _survey(realistic)
    made = []
    real_init = FrameStore.__init__
    monkeypatch.setattr(FrameStore, "__init__", lambda self, *a, **k: made.append(self) or real_init(self, *a, **k))
    build_mosaic(survey, CRS.from_epsg(32625), tmp_path / "raw" / "m.tif", correction="none")
    assert made == []  # nothing decodes the frames before the compositor
    # a failure after the planning pass (here: the compositor) leaves no store behind
    monkeypatch.setattr(compositor.Compositor, "tiles", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "No space")))
    with pytest.raises(LsgisError, match="space"):
        build_mosaic(survey, CRS.from_epsg(32625), tmp_path / "fail" / "m.tif")
    assert len(made) == 1 and not made[0].folder.exists()
    assert list((tmp_path / "fail").iterdir()) == []
