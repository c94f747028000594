# The two commands of a fresh machine: `make demo` and `make test`.
# Both create .venv if missing and install everything in ONE pip command with torch==2.13.0
# pinned (an unpinned torch-dependent package would otherwise pull a multi-GB CUDA build).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_FLAGS ?= --disable-pip-version-check --progress-bar off

LOCK := constraints.txt

.PHONY: demo test install clean bench chromium lock fresh-test

$(BIN)/python:
	$(PY) -m venv $(VENV)

# -c $(LOCK): the exact versions the suite passed with (reproducible set-up; `make lock` renews).
$(STAMP): pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/pip install $(PIP_FLAGS) -c $(LOCK) "torch==2.13.0" -e ".[all,dev]"
	@touch $(STAMP)

# Headless Chromium for the viewer's browser tests (Debian package; skipped cleanly if absent).
chromium:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	  && (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
	  >/dev/null 2>&1; } || echo "note: chromium not installed; browser tests will be skipped"

install: $(STAMP)

demo: install
	$(BIN)/hoflow demo --out hoflow_demo --force

test: install chromium
	$(BIN)/python -m pytest -q

# Re-resolve pyproject.toml's ranges in a fresh venv, run the suite there, write $(LOCK) if it passes.
lock:
	PY=$(PY) bash tools/lock.sh

# Clone the committed tree into a temp dir and run .ci/run (= make test) there: what CI does.
fresh-test:
	bash tools/fresh_test.sh

bench: install
	$(BIN)/python -m benchmarks.sampling

clean:
	rm -rf $(VENV) build *.egg-info
