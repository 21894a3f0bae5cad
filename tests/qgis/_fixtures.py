"""Fixtures of the QGIS suite (imported by conftest.py only where QGIS is installed)."""

import atexit
import gc
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest
from qgis.core import QgsApplication, QgsProject

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from lsgis.testing.synth import SynthOptions, make_survey  # noqa: E402
from qgis_plugin import settings  # noqa: E402
from qgis_plugin.plugin import LsgisPlugin  # noqa: E402

#: The survey of the issue: 30 frames, two and a bit lines, footprints about 3.3 x 2.2 m.
SURVEY = dict(frames=30, width=192, height=128, altitude=4.0, spacing=1.0, line_spacing=1.6)
#: A small survey over 0.6 m of relief (hills and a scarp) at 3 m: navigation.txt with a Depth column (the
#: recorded altitude is the vertical range), dem.tif of the seafloor's elevations (tagged so).
RELIEF = dict(frames=12, width=96, height=64, altitude=3.0, relief=0.6, seabed="basalt")



def _checkout_executable() -> str:
    """An ``lsgis`` program running this checkout's code, in this interpreter, as a child process.

    Not the venv's ``lsgis`` console script: that runs whatever the venv
    installed (another checkout's code, if it was installed from one), and
    the backend drops PYTHONPATH from the child's environment, so the script
    puts this checkout first on ``sys.path`` itself.
    """
    folder = Path(tempfile.mkdtemp(prefix="lsgis-exe-"))
    atexit.register(shutil.rmtree, folder, True)
    script = folder / "lsgis"
    script.write_text(f"#!{sys.executable}\nimport sys\nsys.path.insert(0, {str(ROOT)!r})\n"
                      "from lsgis.cli.main import cli\nsys.exit(cli())\n")
    script.chmod(0o755)
    return str(script)


#: The lsgis executable of the executable-mode tests: this checkout's code, run as a child process.
EXECUTABLE = _checkout_executable()


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/qgis" in str(item.fspath).replace("\\", "/"):
            item.add_marker(pytest.mark.qgis)


@pytest.fixture(scope="session")
def plugin(qgis_iface, qgis_processing):
    """The plugin as QGIS loads it: classFactory(iface), initGui(); unloaded at the end.

    The session holds the reference: Processing keeps only a C++ pointer to
    the provider, and a collected provider's algorithms are "not found".
    """
    import qgis_plugin

    instance = qgis_plugin.classFactory(qgis_iface)
    instance.initGui()
    assert isinstance(instance, LsgisPlugin)
    # pytest-qgis keeps QGIS settings in .qgis-settings/ between sessions: start from the defaults.
    settings.set_mode("auto", EXECUTABLE)
    yield instance
    instance.unload()


@pytest.fixture(scope="session")
def survey(tmp_path_factory):
    """Rendered once; tests must not modify it."""
    return make_survey(tmp_path_factory.mktemp("survey"), SynthOptions(**SURVEY))


@pytest.fixture(scope="session")
def relief_survey(tmp_path_factory):
    """Rendered once; tests must not modify it."""
    return make_survey(tmp_path_factory.mktemp("relief"), SynthOptions(**RELIEF))


@pytest.fixture(params=["library", "executable"])
def mode(request, plugin):
    """Each test using it runs twice: lsgis in QGIS's Python, and as the lsgis executable."""
    settings.set_mode(request.param, EXECUTABLE)
    yield request.param
    settings.set_mode("auto", EXECUTABLE)


@pytest.fixture(autouse=True)
def clean_project(qgis_iface):
    """An empty project for each test, and no layer left behind.

    Layers still alive at ``exitQgis()`` segfault the process at exit, so
    they are removed (and collected) after every test.
    """
    QgsProject.instance().removeAllMapLayers()
    QgsProject.instance().layerTreeRoot().removeAllChildren()
    qgis_iface.messageBar().clear_messages()
    yield
    QgsProject.instance().removeAllMapLayers()
    QgsProject.instance().layerTreeRoot().removeAllChildren()
    gc.collect()


def wait_for(predicate, timeout=120.0):
    """Run the event loop until ``predicate()`` is true (tasks, queued signals)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s")
        QgsApplication.processEvents()
        time.sleep(0.01)
