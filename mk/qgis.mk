# The QGIS plugin: its test suite in a real QGIS 3.22 (Debian 12's) and its zip.
# Included by the main Makefile; also runs alone: make -f mk/qgis.mk test-qgis
#
#   test-qgis        install QGIS if missing (root on Debian), make .venv-qgis, run tests/qgis
#   plugin           dist/lsgis-qgis-plugin-<version>.zip (Plugin Manager > Install from ZIP)
#   qgis-screenshot  re-render docs/img/qgis-dialog.png from the dialog (offscreen)

SHELL := /bin/bash
QGIS_VENV := .venv-qgis
QGIS_PY := $(QGIS_VENV)/bin/python
QGIS_STAMP := $(QGIS_VENV)/.installed
# Debian's python3, whose dist-packages hold the qgis bindings (not a pyenv or conda python).
QGIS_SYSTEM_PYTHON := /usr/bin/python3
QGIS_APT_PACKAGES := qgis python3-qgis qgis-providers
# Seen on Debian 12: osgeo.gdal_array is built against Debian's numpy 1.24 ABI (numpy 2 breaks it, and
# opencv-python-headless >= 4.12 requires numpy 2); affine 3 needs attrs >= 23.1 (Debian ships 22.2).
QGIS_PIP_PACKAGES := pytest 'pytest-qgis>=5,<6' 'numpy<2' 'opencv-python-headless<4.12' 'attrs>=23.1'
QGIS_TEST_ENV := LSGIS_QGIS_SUITE=1 QT_QPA_PLATFORM=offscreen
PLUGIN_NAME := lsgis_qgis
PLUGIN_VERSION = $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' pyproject.toml | head -n 1)
PLUGIN_ZIP = dist/lsgis-qgis-plugin-$(PLUGIN_VERSION).zip

.PHONY: test-qgis qgis-system plugin qgis-screenshot

# QGIS itself: apt when we may, otherwise say what to install (never a skip).
qgis-system:
	@if ! $(QGIS_SYSTEM_PYTHON) -c 'import qgis.core' 2>/dev/null \
	    || ! $(QGIS_SYSTEM_PYTHON) -c 'import venv, ensurepip' 2>/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && [ -f /etc/debian_version ] && command -v apt-get >/dev/null; then \
	    echo "lsgis: installing QGIS ($(QGIS_APT_PACKAGES)), a few minutes and ~1.4 GB"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      $(QGIS_APT_PACKAGES) python3-venv >/dev/null; \
	  else \
	    echo "lsgis: the plugin tests need QGIS: sudo apt-get install $(QGIS_APT_PACKAGES) python3-venv" >&2; \
	    exit 1; \
	  fi; \
	fi
	@$(QGIS_SYSTEM_PYTHON) -c 'import qgis.core; print("QGIS", qgis.core.Qgis.QGIS_VERSION)'

$(QGIS_STAMP): pyproject.toml mk/qgis.mk | qgis-system
	@test -x $(QGIS_PY) || $(QGIS_SYSTEM_PYTHON) -m venv --system-site-packages $(QGIS_VENV)
	$(QGIS_PY) -m pip install -q --upgrade pip
	$(QGIS_PY) -m pip install -q -e . $(QGIS_PIP_PACKAGES)
	@touch $(QGIS_STAMP)

test-qgis: qgis-system $(QGIS_STAMP)
	$(QGIS_TEST_ENV) $(QGIS_PY) -m pytest tests/qgis -q

qgis-screenshot: qgis-system $(QGIS_STAMP)
	$(QGIS_TEST_ENV) LSGIS_SCREENSHOT_DIR=docs/img $(QGIS_PY) -m pytest tests/qgis/test_dialog.py -q -k screenshot

# The folder in the zip is the plugin's module name: not "lsgis", which would shadow the library.
plugin:
	@test -n "$(PLUGIN_VERSION)" || { echo "lsgis: no version in pyproject.toml" >&2; exit 1; }
	rm -rf build/qgis-plugin && mkdir -p build/qgis-plugin dist
	cp -R qgis_plugin build/qgis-plugin/$(PLUGIN_NAME)
	find build/qgis-plugin -name __pycache__ -prune -exec rm -rf {} +
	sed -i 's/^version=.*/version=$(PLUGIN_VERSION)/' build/qgis-plugin/$(PLUGIN_NAME)/metadata.txt
	cp LICENSE build/qgis-plugin/$(PLUGIN_NAME)/LICENSE 2>/dev/null || true
	rm -f $(PLUGIN_ZIP)
	cd build/qgis-plugin && python3 -m zipfile -c ../../$(PLUGIN_ZIP) $(PLUGIN_NAME)
	@echo "plugin: $(PLUGIN_ZIP)"
