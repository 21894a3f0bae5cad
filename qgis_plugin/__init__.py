"""lsgis for QGIS: the Processing provider, a mosaic dialog and the "Identify source frames" tool.

The plugin is glue: the pipeline is the ``lsgis`` package, called in QGIS's
Python when it is installed there, or as the ``lsgis`` executable otherwise
(see ``backend.py``).
"""

from pathlib import Path


def plugin_version() -> str:
    """The ``version`` of metadata.txt (stamped from lsgis's version by ``make plugin``)."""
    for line in (Path(__file__).resolve().parent / "metadata.txt").read_text(encoding="utf-8").splitlines():
        if line.startswith("version="):
            return line.split("=", 1)[1].strip()
    return "unknown"


def classFactory(iface):  # noqa: N802 (QGIS's plugin entry point)
    """QGIS calls this to load the plugin."""
    from .plugin import LsgisPlugin

    return LsgisPlugin(iface)
