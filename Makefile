# Every target that needs Python builds the venv first, so a fresh clone needs nothing else.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: install chromium test bench demo lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Debian's Chromium for the dashboard's browser tests (Playwright drives /usr/bin/chromium; its
# own browser download cannot work here). CI runs as root; otherwise sudo, when there is one.
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" -eq 0 ]; then SUDO=; \
	  elif command -v sudo >/dev/null 2>&1; then SUDO=sudo; \
	  else echo "chromium is missing: run 'apt-get install -y chromium' as root" >&2; exit 1; fi; \
	  $$SUDO apt-get update && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y chromium; }

# Three workers on two cores, a test file per worker at a time (module fixtures such as the
# dashboard's browser and fleet stay in one process): most tests wait on simulated flights in
# real time and the suite keeps half a core busy with two (18 min of test time took 9.6 min),
# so a third worker shortens it without starving the flights. TEST_WORKERS=0 runs it serially.
TEST_WORKERS ?= 3
test: $(STAMP) chromium
	$(PY) -m pytest $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)

lint: $(STAMP)
	$(VENV)/bin/ruff check planner fleet service tests benchmarks
	$(VENV)/bin/ruff format --check planner fleet service tests benchmarks
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) -m benchmarks

# Options pass through: make demo ARGS="--vehicles 12 --scenario rotated"
demo: $(STAMP)
	$(VENV)/bin/paradeguard demo $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
