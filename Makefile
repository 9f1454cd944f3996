# Two entry points for a fresh machine: `make demo` and `make test`. Both install .venv from requirements.lock
# alone: every package at an exact version and hash, so a green CI means the locked set works (docs/install.md).
#   make lock           resolve pyproject.toml again to the newest allowed releases: the four locks below
#   make test-latest    the drift check: the suite on the newest releases pyproject.toml allows, in .latest/
#   make wheelhouse     the runtime's and the bridge's locked wheels, the toolkit's wheel and a bundle, for an
#                       offline vehicle that runs the service
#   make default-bundle export the shipped default bundle again, after the default model is retrained
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The locks: development and CI (every extra, torch's CPU build); the vehicle runtime alone, as
# `pip install linkvla-edge` resolves it; the vehicle's service, `pip install 'linkvla-edge[bridge]'`, at the
# runtime lock's pins plus the bridge's; the runtime at its declared lower bounds.
LOCK   ?= requirements.lock
RUNTIME_LOCK := requirements-runtime.lock
BRIDGE_LOCK  := requirements-bridge.lock
LOWEST_LOCK  := requirements-runtime-lowest.lock
LATEST ?= .latest
WHEELHOUSE ?= wheelhouse
BUNDLE ?= core/assets/default-bundle
# The locks are resolved for CI's interpreter and machine: CPython 3.11 on x86-64 Linux.
UV_TARGET := --python-version 3.11 --python-platform x86_64-manylinux_2_28 --generate-hashes --quiet
# Where uv finds torch's CPU build: this project's machines keep it in /opt/wheels (pip finds it there through
# pip.conf); elsewhere UV_TORCH='--index https://download.pytorch.org/whl/cpu' (docs/install.md).
UV_TORCH ?= --find-links /opt/wheels
EXTRAS := --extra export --extra train --extra bridge --extra dev

.PHONY: demo test install lock test-latest wheelhouse default-bundle docs clean

install: $(STAMP)

$(STAMP): $(LOCK) pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(None if sys.version_info[:2] == (3, 11) else "the lock is for CPython 3.11, and $(PYTHON) is " + sys.version.split()[0] + ": make PYTHON=python3.11 ...")'
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python tools/check_lock.py $(LOCK)
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/linkvla-demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lock: $(STAMP)
	$(BIN)/uv pip compile --upgrade --custom-compile-command 'make lock' pyproject.toml requirements.in $(EXTRAS) \
		$(UV_TARGET) $(UV_TORCH) -o requirements.lock
	$(BIN)/uv pip compile --upgrade --custom-compile-command 'make lock' pyproject.toml $(UV_TARGET) -o $(RUNTIME_LOCK)
	cp $(RUNTIME_LOCK) $(BRIDGE_LOCK)  # uv keeps an output file's pins where it can: the runtime's, so the two agree
	$(BIN)/uv pip compile --custom-compile-command 'make lock' pyproject.toml --extra bridge $(UV_TARGET) -o $(BRIDGE_LOCK)
	$(BIN)/uv pip compile --upgrade --custom-compile-command 'make lock' pyproject.toml $(UV_TARGET) \
		--resolution lowest-direct -o $(LOWEST_LOCK)

# The newest releases pyproject.toml allows (torch held at its CPU build by requirements.in), in a fresh venv:
# the whole suite there, its runtime and wheelhouse install tests on the newest runtime and bridge resolutions too.
test-latest: $(STAMP)
	rm -rf $(LATEST) && mkdir -p $(LATEST)
	$(BIN)/uv pip compile pyproject.toml requirements.in $(EXTRAS) $(UV_TARGET) $(UV_TORCH) -o $(LATEST)/requirements.lock
	$(BIN)/uv pip compile pyproject.toml $(UV_TARGET) -o $(LATEST)/$(RUNTIME_LOCK)
	cp $(LATEST)/$(RUNTIME_LOCK) $(LATEST)/$(BRIDGE_LOCK)
	$(BIN)/uv pip compile pyproject.toml --extra bridge $(UV_TARGET) -o $(LATEST)/$(BRIDGE_LOCK)
	@echo "releases newer than requirements.lock's:"; diff requirements.lock $(LATEST)/requirements.lock | grep -E '^> [a-z0-9]' || echo "  none"
	$(MAKE) --no-print-directory VENV=$(LATEST)/venv LOCK=$(LATEST)/requirements.lock install
	LINKVLA_RUNTIME_LOCK=$(LATEST)/$(RUNTIME_LOCK) LINKVLA_BRIDGE_LOCK=$(LATEST)/$(BRIDGE_LOCK) \
		$(LATEST)/venv/bin/python -m pytest -q

wheelhouse: $(STAMP)
	$(BIN)/python tools/wheelhouse.py --lock $(BRIDGE_LOCK) --bundle $(BUNDLE) -o $(WHEELHOUSE)

default-bundle: $(STAMP)
	rm -rf core/assets/default-bundle
	$(BIN)/linkvla-export --quantize -o core/assets/default-bundle

# every table in docs/ that quotes a report, rendered again from the committed reports (docs/tables.py)
docs: $(STAMP)
	$(BIN)/python docs/tables.py

clean:
	rm -rf $(VENV) $(LATEST) $(WHEELHOUSE) build dist *.egg-info
