# The two commands of a fresh machine: `make demo` and `make test`.
# Both create .venv if missing and install everything in ONE pip command with torch==2.13.0
# pinned (an unpinned torch-dependent package would otherwise pull a multi-GB CUDA build).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_FLAGS ?= --disable-pip-version-check --progress-bar off

.PHONY: demo test install clean bench

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install $(PIP_FLAGS) "torch==2.13.0" -e ".[all,dev]"
	@touch $(STAMP)

install: $(STAMP)

demo: install
	$(BIN)/hoflow demo

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python -m benchmarks.sampling

clean:
	rm -rf $(VENV) build *.egg-info
