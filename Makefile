# Two entry points: `make serve` and `make test`. Each builds .venv from nothing when missing
# (or when pyproject.toml changed since the last install): a plain `pip install -e '.[test,bench]'`.
#   make serve ARGS='--port 9000'                  flags for `icpg serve`
#   make test PYTEST_ARGS='-m "not container and not slow"'   the fast loop (no podman, no clone)
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: serve test venv bench container-smoke wheelhouse clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $(STAMP)

venv: $(STAMP)

serve: $(STAMP)
	$(VENV)/bin/icpg serve $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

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
