"""What a survey's users open: the GeoPackage, exports, frame queries, comparisons, reports, STAC, the web viewer."""
