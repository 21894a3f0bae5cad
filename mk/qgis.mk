# The QGIS plugin: its test suite in Debian's real QGIS (3.22 on Debian 12, 3.40 on Debian 13) and its zip.
# Included by the main Makefile; also runs alone: make -f mk/qgis.mk test-qgis
#
#   test-qgis        install QGIS if missing (root on Debian), make .venv-qgis, run tests/qgis
#                    (QGIS_TESTS: other pytest arguments, e.g. QGIS_TESTS="-x tests/qgis/test_package.py")
#   test-qgis-matrix the same on Debian 12 and 13: this machine's release, and the other in a chroot
#   plugin           dist/lsgis-qgis-plugin-<version>.zip (Plugin Manager > Install from ZIP)
#   qgis-screenshot  re-render docs/img/qgis-dialog.png from the dialog (offscreen)

SHELL := /bin/bash
QGIS_VENV := .venv-qgis
QGIS_PY := $(QGIS_VENV)/bin/python
QGIS_STAMP := $(QGIS_VENV)/.installed
# Debian's python3, whose dist-packages hold the qgis bindings (not a pyenv or conda python).
QGIS_SYSTEM_PYTHON := /usr/bin/python3
# proj-bin: in a venv, Debian's pyproj (Debian 13's satisfies lsgis, so pip keeps it) finds PROJ's
# data through the `proj` executable only; without it every CRS lookup fails.
QGIS_APT_PACKAGES := qgis python3-qgis qgis-providers proj-bin
# Pins chosen for the QGIS found (evaluated when the venv is made, after QGIS is installed).
# osgeo.gdal_array is built against Debian's numpy ABI, so pip's numpy keeps Debian's major:
# Debian 12 (QGIS 3.22, Python 3.11) has numpy 1.24, where numpy 2 breaks gdal_array and
# opencv-python-headless >= 4.12 requires numpy 2; Debian 13 (QGIS 3.40, Python 3.13) has numpy 2.2,
# where a numpy<2 pin has no wheel and pip compiles numpy from source. affine 3 needs attrs >= 23.1
# (Debian 12 ships 22.2; Debian 13 25.x).
QGIS_NUMPY_MAJOR = $(shell $(QGIS_SYSTEM_PYTHON) -c 'import numpy; print(numpy.__version__.split(".")[0])' 2>/dev/null)
QGIS_NUMPY_NEXT = $(shell echo $$(( $(QGIS_NUMPY_MAJOR) + 1 )))
comma := ,
QGIS_PINS = $(if $(filter 1,$(QGIS_NUMPY_MAJOR)),'numpy<2' 'opencv-python-headless<4.12',$(if $(QGIS_NUMPY_MAJOR),'numpy>=$(QGIS_NUMPY_MAJOR)$(comma)<$(QGIS_NUMPY_NEXT)'))
QGIS_PIP_PACKAGES = pytest 'pytest-qgis>=5,<6' $(QGIS_PINS) 'attrs>=23.1'
QGIS_TEST_ENV := LSGIS_QGIS_SUITE=1 QT_QPA_PLATFORM=offscreen
QGIS_TESTS ?= tests/qgis
PLUGIN_NAME := lsgis_qgis
PLUGIN_VERSION = $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' pyproject.toml | head -n 1)
PLUGIN_ZIP = dist/lsgis-qgis-plugin-$(PLUGIN_VERSION).zip

.PHONY: test-qgis test-qgis-matrix qgis-system plugin qgis-screenshot

# QGIS itself: apt when we may, otherwise say what to install (never a skip).
qgis-system:
	@if ! $(QGIS_SYSTEM_PYTHON) -c 'import qgis.core' 2>/dev/null || ! command -v proj >/dev/null \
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
	$(QGIS_TEST_ENV) $(QGIS_PY) -m pytest $(QGIS_TESTS) -q

# Root: debootstrap and chroot (mk/matrix.sh; chroots cached in .cache/, git-ignored).
test-qgis-matrix:
	mk/matrix.sh test-qgis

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
