# kpiod — two commands do everything on a fresh machine: `make demo` and `make test`.
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Find a Python >= 3.11 (python3.13, 3.12, 3.11, then python3).
PYTHON ?= $(shell for p in python3.13 python3.12 python3.11 python3; do \
            command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
            && { echo $$p; break; }; done)

.PHONY: venv lock test lint browser demo bench results robustness model expected fuzz clean

# The dev venv is installed from the lock (exact versions, hashes checked; docs/install.md), then
# kpiod itself as editable, built by the locked setuptools. pyproject.toml keeps the ranges.
LOCK  := requirements/dev.lock
# The lock's targets: CPython 3.11-3.13 on x86_64 and aarch64 Linux (`make lock` checks each has wheels).
LOCK_TARGETS := $(foreach v,3.11 3.12 3.13,$(foreach p,x86_64-manylinux_2_28 aarch64-manylinux_2_28,$(v):$(p)))

$(STAMP): pyproject.toml $(LOCK)
	@if [ -z "$(PYTHON)" ]; then \
	  echo "kpiod needs Python >= 3.11 with venv (Debian/Raspberry Pi OS: sudo apt install python3 python3-venv make)"; exit 1; fi
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { \
	  echo "could not create $(VENV): install the venv module (sudo apt install python3-venv)"; exit 1; }
	$(PY) -m pip install --quiet --require-hashes -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

venv: $(STAMP)

# Re-resolve the locks from pyproject.toml's ranges (one version of each package for every target;
# the runtime lock is the dev lock's subset), then check that every target has a wheel of every
# locked package. Versions already locked are kept while they fit; `make lock UPGRADE=1` takes the
# newest that fit.
RUNTIME_LOCK := requirements/runtime.lock
COMPILE = $(VENV)/bin/uv pip compile --python $(PY) pyproject.toml requirements/build.in --universal \
  --python-version 3.11 --fork-strategy fewest --generate-hashes --quiet --custom-compile-command 'make lock' \
  $(if $(UPGRADE),--upgrade)

lock: $(STAMP)
	$(COMPILE) --extra dev -o $(LOCK)
	$(COMPILE) -c $(LOCK) -o $(RUNTIME_LOCK)
	@for t in $(LOCK_TARGETS); do \
	  $(VENV)/bin/uv pip compile $(LOCK) --python $(PY) --no-deps --only-binary :all: --quiet \
	    --python-version $${t%%:*} --python-platform $${t#*:} >/dev/null || { echo "no wheels for $$t"; exit 1; }; \
	done; echo "$(LOCK), $(RUNTIME_LOCK): wheels for every target ($(LOCK_TARGETS))"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports --no-cache

# The headless-browser test of `kpiod web` (tests/test_web_browser.py) drives Debian's Chromium
# and ChromeDriver: installed here when missing, as root with apt-get (idempotent); elsewhere, or
# when the install fails, that test skips and says why.
browser:
	@if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing chromium and chromium-driver for the browser test of kpiod web"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    chromium chromium-driver >/dev/null; } || echo "could not install chromium: the browser test will skip"; \
	else echo "no /usr/bin/chromium or /usr/bin/chromedriver (install: apt-get install chromium chromium-driver): the browser test will skip"; fi

test: $(STAMP) lint browser
	$(PY) -m pytest

demo: $(STAMP)
	$(PY) -m kpiod demo

bench: $(STAMP)
	$(PY) -m kpiod bench

# Regenerate the shipped model (teleop data from the simulator, seeded; bit for bit only in the
# numeric environment that made it: docs/decisions/0001-replay-equivalence.md).
model: $(STAMP)
	$(PY) -m kpiod fit --generate --seed 7 -o kpiod/data/default_model.npz

results: $(STAMP)
	$(PY) tools/results.py

# The robustness matrix (docs/robustness.md and its figures): kpio, kpio-exact, kpo and the oracle
# over the assumed and true delay, currents from four directions, mass, battery, a delay step and
# jitter. SIZE=reduced runs a subset (the page says which and the full run's estimated time).
SIZE ?= full
robustness: $(STAMP)
	$(PY) tools/robustness.py --size $(SIZE) --jobs 2

# Rewrite the regression captures' expected outputs (tests/data/*.expected.msgpack) after a change
# of the core's output made on purpose; the captures themselves stay (docs/recording.md).
expected: $(STAMP)
	$(PY) tools/make_captures.py --expected

# 10^6 mutated inputs per parser on 2 processes (docs/reliability.md, "Fuzzing the parsers").
fuzz: $(STAMP)
	$(PY) tools/fuzz.py --inputs 1000000 --jobs 2

clean:
	rm -rf $(VENV) build *.egg-info
