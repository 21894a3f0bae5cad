# lsgis: `make demo` and `make test` set themselves up from nothing.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint test-matrix setup clean benchmark

include mk/qgis.mk
include mk/web.mk

# Debian's python3 lacks venv/ensurepip until python3-venv is installed.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv python3-pip >/dev/null; \
	  else echo "lsgis: install python3-venv (sudo apt-get install python3-venv)" >&2; exit 1; fi; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

DEMO := out/demo

demo: $(STAMP)
	$(VENV)/bin/lsgis cog samples/survey/navigation.txt --camera samples/survey/camera.json --overwrite \
	  --crs EPSG:32625 -o $(DEMO)/mosaic.tif --gpkg $(DEMO)/mosaic.gpkg --frames-dir $(DEMO)/frames
	@echo
	@echo "Outputs in $(DEMO)/:"
	@echo "  mosaic.tif   Cloud-Optimized GeoTIFF (EPSG:32625, internal mask and overviews): lamp-corrected,"
	@echo "               seams blended away (--blend multiband; --no-correction for raw pixels)"
	@echo "  mosaic.gpkg  layers footprints, seamlines (the pixels taken from each frame), track and coverage"
	@echo "  frames/      each frame as its own GeoTIFF"
	@echo "Open them in QGIS: Layer > Add Layer > Add Raster Layer... for mosaic.tif, and"
	@echo "drag mosaic.gpkg onto the map for its layers (or: qgis $(DEMO)/mosaic.tif $(DEMO)/mosaic.gpkg)."

# Every suite: the library and CLI here (the web viewer in headless Chromium: mk/web.mk), then the
# QGIS plugin in a real QGIS (mk/qgis.mk). TESTS narrows the library suite (pytest arguments, e.g.
# TESTS="-x tests/test_geometry.py"), QGIS_TESTS the plugin's (default tests/qgis). Debian's QGIS
# first: its python3-gdal brings GDAL's validate_gpkg.py, which a library test runs on the GeoPackage.
TESTS ?=
test: qgis-system $(STAMP) web-deps lint
	$(PY) -m pytest -q -p no:cacheprovider --doctest-modules lsgis
	LSGIS_WEB_NODE_MODULES=$(abspath $(WEB_CACHE)) $(PY) -m pytest -q --ignore=tests/qgis $(TESTS)
	$(MAKE) test-qgis

# The library's suite without the tests marked slow (end-to-end runs) and the docstrings' examples:
# about a minute, for the edit-test loop.
test-fast: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider --doctest-modules lsgis
	$(PY) -m pytest -q --ignore=tests/qgis -m "not slow" $(TESTS)

# ruff (pyflakes, pycodestyle, import order) and import-linter (the layers of docs/design.md).
lint: $(STAMP)
	$(VENV)/bin/ruff check lsgis tests benchmarks qgis_plugin
	$(VENV)/bin/lint-imports

# Root: `make test` on Debian 12 and 13, the other release in a chroot (mk/matrix.sh; cached in .cache/).
test-matrix:
	mk/matrix.sh test

benchmark: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) $(QGIS_VENV) out build dist *.egg-info .qgis-settings
