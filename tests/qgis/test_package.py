"""``make plugin``: the zip Plugin Manager installs, loaded the way QGIS loads it."""

import configparser
import importlib.util
import re
import subprocess
import sys
import zipfile
from pathlib import Path

from qgis.core import QgsApplication

from ._fixtures import EXECUTABLE, ROOT

LOAD = r"""
import sys
from qgis.core import QgsApplication
app = QgsApplication([], False)
app.initQgis()
sys.path.append(QgsApplication.pkgDataPath() + "/python/plugins")  # Processing's own plugin folder
from processing.core.Processing import Processing
Processing.initialize()
import qgis.utils
qgis.utils.plugin_paths = [sys.argv[1]]
sys.path.insert(0, sys.argv[1])
qgis.utils.updateAvailablePlugins()
assert "lsgis_qgis" in qgis.utils.available_plugins, qgis.utils.available_plugins
assert qgis.utils.loadPlugin("lsgis_qgis")
# Headless, as qgis_process does: only the Processing side starts.
assert qgis.utils.startProcessingPlugin("lsgis_qgis")
registry = QgsApplication.processingRegistry()
print(sorted(a.id() for a in registry.providerById("lsgis").algorithms()))
assert qgis.utils.unloadPlugin("lsgis_qgis")
assert registry.providerById("lsgis") is None
app.exitQgis()
"""

#: Prints the profile folder qgis_process uses: it names itself as below (QGIS3 or QGIS4 in the path).
PROFILE = r"""
from qgis.core import QgsApplication
from qgis.PyQt.QtCore import QCoreApplication
QCoreApplication.setOrganizationName(QgsApplication.QGIS_ORGANIZATION_NAME)
QCoreApplication.setApplicationName(QgsApplication.QGIS_APPLICATION_NAME)
app = QgsApplication([], False)
app.initQgis()
print(QgsApplication.qgisSettingsDirPath())
app.exitQgis()
"""


def profile_folder(env) -> Path:
    """The default profile of a QGIS run with ``env`` (its HOME), from QGIS's API."""
    run = subprocess.run([sys.executable, "-c", PROFILE], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return Path(run.stdout.strip().splitlines()[-1])


def _installer_version_compare():
    """QGIS's pyplugin_installer/version_compare.py, loaded alone (its package imports the GUI)."""
    path = Path(QgsApplication.pkgDataPath()) / "python" / "pyplugin_installer" / "version_compare.py"
    spec = importlib.util.spec_from_file_location("lsgis_test_version_compare", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_plugin_zip_installs_and_loads(tmp_path):
    built = subprocess.run(["make", "-s", "-f", "mk/qgis.mk", "plugin"], cwd=ROOT, capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    version = re.search(r'^version = "(.*)"', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    archive = ROOT / "dist" / f"lsgis-qgis-plugin-{version}.zip"
    with zipfile.ZipFile(archive) as z:
        names = z.namelist()
        assert all(n.startswith("lsgis_qgis/") for n in names)  # one folder: the plugin's module name
        assert not any("__pycache__" in n for n in names)
        meta = configparser.ConfigParser()
        meta.read_string(z.read("lsgis_qgis/metadata.txt").decode())
        z.extractall(tmp_path)
    general = meta["general"]
    assert general["version"] == version
    assert general["qgisMinimumVersion"] == "3.22"
    # The Plugin Manager's own test of the range: QGIS 3.22 to every QGIS 4.
    accepts = _installer_version_compare().isCompatible
    for version, ok in (("3.22.0", True), ("3.40.6", True), ("4.0.0", True), ("4.4.1", True), ("3.20.3", False),
                        ("5.0.0", False)):
        assert accepts(version, general["qgisMinimumVersion"], general["qgisMaximumVersion"]) is ok, version
    assert general["supportsQt6"] == "True"  # what QGIS 3's Qt 6 builds ask for
    assert general["hasProcessingProvider"] == "yes"
    assert (tmp_path / "lsgis_qgis" / general["icon"]).is_file()
    # A fresh QGIS in its own process, so this copy does not meet the session's provider.
    run = subprocess.run([sys.executable, "-c", LOAD, str(tmp_path)], capture_output=True, text=True,
                         env={"QT_QPA_PLATFORM": "offscreen", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
                         timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    assert ("['lsgis:bathymetry', 'lsgis:buildmosaic', 'lsgis:comparemosaics', 'lsgis:exportarea', 'lsgis:findframes', "
            "'lsgis:footprints', 'lsgis:heading', 'lsgis:joinnavigation', 'lsgis:optimize', 'lsgis:selectframes', "
            "'lsgis:writegmml']") in run.stdout


def test_qgis_process_runs_the_installed_plugin_headless(tmp_path, survey):
    """The zip installed in a fresh profile, run by qgis_process (no GUI: initProcessing only).

    Inside the qgis_process executable the pip wheels' GEOS/PROJ/GDAL clash
    with QGIS's own, so the plugin's self-test must choose the executable.
    Debian's ``qgis_process`` shell wrapper rejects its own flags: call the
    ``.bin`` it wraps.
    """
    version = re.search(r'^version = "(.*)"', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    archive = ROOT / "dist" / f"lsgis-qgis-plugin-{version}.zip"
    if not archive.is_file():
        assert subprocess.run(["make", "-s", "-f", "mk/qgis.mk", "plugin"], cwd=ROOT).returncode == 0
    env = {"HOME": str(tmp_path / "home"), "QT_QPA_PLATFORM": "offscreen",
           "PATH": f"{Path(EXECUTABLE).parent}:{Path(sys.executable).parent}:/usr/bin:/bin"}
    plugins = profile_folder(env) / "python" / "plugins"
    assert plugins.is_relative_to(tmp_path / "home")
    plugins.mkdir(parents=True)
    with zipfile.ZipFile(archive) as z:
        z.extractall(plugins)
    enable = subprocess.run(["qgis_process.bin", "plugins", "enable", "lsgis_qgis"], env=env, capture_output=True,
                            text=True, timeout=120)
    assert enable.returncode == 0, enable.stderr[-2000:]
    gpkg = tmp_path / "fp.gpkg"
    run = subprocess.run(["qgis_process.bin", "run", "lsgis:footprints", "--",
                          f"NAV={survey['navigation']}", f"CAMERA={survey['camera']}", "CRS=EPSG:32625",
                          f"OUTPUT_GPKG={gpkg}"], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    assert f"lsgis runs as {EXECUTABLE}" in run.stdout  # this checkout's lsgis, first on PATH
    assert f"FOOTPRINTS:\t{gpkg}|layername=footprints" in run.stdout
    assert gpkg.is_file()
