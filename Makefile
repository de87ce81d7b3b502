# Two entry points: `make serve` and `make test`. Each builds .venv from nothing when missing
# (or when pyproject.toml changed since the last install): a plain `pip install -e '.[test,bench]'`,
# then `icpg warm-up` (numba compiles the CPG kernel into its cache, ~15 s, so the tests' services
# run it from their first tick; without it a service starts on the interpreted kernel instead).
#   make serve ARGS='--port 9000'                  flags for `icpg serve`
#   make test-fast                                   the developer's loop (no slow, browser, installs)
#   make test-install                                the container, fresh clone and fresh venv checks
#   make test PYTEST_ARGS=tests/test_api.py           one file
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: serve test test-long test-install test-fast venv bench container-smoke wheelhouse clean

WORKERS ?= 2

# Python may cache compiled modules (__pycache__, ignored by git) even where the environment says
# not to: without the cache every test process, every `icpg serve` and every runtime process
# compiles the project (and pytest re-rewrites ~400 plugin modules) from source, about 10 s a run
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench]'
	$(VENV)/bin/icpg warm-up
	touch $(STAMP)

venv: $(STAMP)

serve: $(STAMP)
	$(VENV)/bin/icpg serve $(ARGS)

# the suite on WORKERS pytest-xdist workers (whole files to a worker: a file's server starts
# once; the files with the longest tests first), browser tests included: everything but the
# three checks that install the product from nothing (`make test-install`). CI runs both.
test: $(STAMP)
	$(PY) -m pytest -q -n $(WORKERS) --dist loadfile -m "not install and not long" $(PYTEST_ARGS)

# the whole scenarios played in real time, each 40 s to 3 min: a therapist's whole session in
# Chromium, the console's therapy flow, crashes of either process mid-set, a narrow patient's
# session, a 20-minute recording's downloads, control handed over between two browsers. CI
# runs them after `make test`. Exit 5 as for test-install.
test-long: $(STAMP)
	$(PY) -m pytest -q -n $(WORKERS) --dist loadfile -m "long and not install" $(PYTEST_ARGS); \
	  rc=$$?; test $$rc -eq 0 -o $$rc -eq 5

# the product installed from nothing: the container image built and run with podman, a fresh
# clone's `make test` + `make serve`, `pip install .` in a fresh venv and the console shown from
# it. One at a time (each is an install that uses both cores). Exit 5 (none selected:
# PYTEST_ARGS named a file without them) is not a failure.
test-install: $(STAMP)
	$(PY) -m pytest -q -m install $(PYTEST_ARGS); rc=$$?; test $$rc -eq 0 -o $$rc -eq 5

# the developer's loop: everything but the slow tests, the browser and the installs (CI runs
# those too), with fewer Hypothesis examples
test-fast: $(STAMP)
	$(PY) -m pytest -q -n $(WORKERS) --dist loadfile --hypothesis-profile=fast \
	  -m "not slow and not browser and not install and not long" $(PYTEST_ARGS)

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# Build the image with podman (local stand-in base, wheelhouse, no network), run it, check it,
# remove it; needs root and `apt-get install podman runc debootstrap`. See docs/deployment.md.
container-smoke: $(STAMP)
	$(PY) scripts/container_smoke.py

# The wheels (and libgomp1 .deb) for an air-gapped `docker build --build-arg WHEELHOUSE=wheelhouse`
wheelhouse: $(STAMP)
	$(PY) scripts/build_wheelhouse.py --debs wheelhouse

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
