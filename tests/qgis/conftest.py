"""The QGIS plugin suite: a real QGIS 3.22 (Debian's), offscreen, with pytest-qgis fixtures.

Run by ``make test-qgis`` in ``.venv-qgis`` (system site-packages, so
Debian's ``qgis`` imports), which sets ``LSGIS_QGIS_SUITE=1``. In the main
venv there is no QGIS and this folder is not collected; under
``LSGIS_QGIS_SUITE`` a missing QGIS is an error, never a silent skip.
"""

import importlib.util
import os

if importlib.util.find_spec("qgis") is None and not os.environ.get("LSGIS_QGIS_SUITE"):
    collect_ignore_glob = ["*.py"]
else:
    from ._fixtures import *  # noqa: F401,F403
