# Two entry points for a fresh machine: `make demo` and `make test`.
# torch==2.13.0 is installed first, on its own: that pin takes the CPU build; a looser range in a later
# install could pull a multi-GB CUDA build.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test install clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[export,train,bridge,dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/linkvla-demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build dist *.egg-info
