# Two targets do all the set-up on a fresh machine: `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
# torch is pinned here (the version the tests run with); the package itself asks for a range.
TORCH   ?= torch==2.13.0
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test test-fast setup setup-test system-deps browser-deps clean

demo: setup
	$(BIN)/calib-app demo

test: setup-test
	$(BIN)/python -m pytest -q

test-fast: setup-test
	$(BIN)/python -m pytest -q -m "not slow and not browser"

# open3d 0.20 needs libusb-1.0 to import; a C compiler builds the cost volume's fused kernel (optional at run time:
# without one the engine uses its torch path, but the tests of the kernel need it).
system-deps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq libusb-1.0-0; fi
	@if ! command -v cc >/dev/null 2>&1; then \
	  echo "installing gcc (builds the fused projection kernel)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq gcc libc6-dev; fi

# The browser tests drive Debian's Chromium through Python's playwright (never `playwright install`).
browser-deps:
	@if [ ! -x /usr/bin/chromium ]; then \
	  echo "installing chromium (browser tests)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq chromium chromium-driver; fi

$(VENV)/.stamp: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.stamp-test: $(VENV)/.stamp
	$(BIN)/pip install -q -e '.[test]'
	touch $@

setup: system-deps $(VENV)/.stamp

setup-test: system-deps browser-deps $(VENV)/.stamp-test

clean:
	rm -rf $(VENV) .pytest_cache
