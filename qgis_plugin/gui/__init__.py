"""The plugin's dialog and map tool (need a QGIS GUI; the Processing part does not)."""
