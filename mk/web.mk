# The web viewer (lsgis web): its JavaScript bundle and the headless-Chromium test's tools.
# Included by the main Makefile; also runs alone: make -f mk/web.mk web-assets
#
#   web-deps        Chromium and Node (apt, root on Debian), then `npm ci` of web/package-lock.json
#                   into .cache/web (git-ignored): esbuild, playwright-core, OpenLayers, proj4
#   web-assets      rebuild lsgis/products/web_assets/lsgis-web.{js,css} + licences + BUILD.json from web/
#   web-screenshot  re-render docs/img/web-viewer.png (tests/test_web.py in headless Chromium)
#
# The built bundle is committed (package data), so `pip install` needs no Node; tests/test_web.py
# fails when it is older than web/'s sources (BUILD.json's digest).

SHELL := /bin/bash
WEB_CACHE := .cache/web
WEB_STAMP := $(WEB_CACHE)/.installed
WEB_PY ?= .venv/bin/python

.PHONY: web-system web-deps web-assets web-screenshot

# Only what is missing: a Node from elsewhere (nodesource) ships its own npm, which Debian's npm conflicts with.
web-system:
	@missing=""; command -v chromium >/dev/null || missing=" chromium"; \
	command -v node >/dev/null || missing="$$missing nodejs"; command -v npm >/dev/null || missing="$$missing npm"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && [ -f /etc/debian_version ] && command -v apt-get >/dev/null; then \
	    echo "lsgis: installing$$missing for the web viewer's test"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "lsgis: the web viewer's test needs: sudo apt-get install$$missing" >&2; \
	    exit 1; \
	  fi; \
	fi

$(WEB_STAMP): web/package.json web/package-lock.json | web-system
	@mkdir -p $(WEB_CACHE)
	cp web/package.json web/package-lock.json $(WEB_CACHE)/
	cd $(WEB_CACHE) && npm ci --no-audit --no-fund --loglevel=error
	@touch $(WEB_STAMP)

web-deps: web-system $(WEB_STAMP)

web-assets: web-deps
	node web/build.mjs $(WEB_CACHE)

web-screenshot: web-deps
	LSGIS_SCREENSHOT_DIR=docs/img $(WEB_PY) -m pytest tests/test_web.py -q -k screenshot
