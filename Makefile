# The two front-door commands: `make run` and `make test` (both set up .venv when needed).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum environment.txt | cut -d' ' -f1)
SITE   ?= sample_sites/campus.geojson
PORT   ?= 8080
NB_PORT ?= 8888
NB_MODULES := notebooks/nbplot.py notebooks/build_notebooks.py
# Jupyter refuses to run as root unless told to (containers, CI machines).
ALLOW_ROOT := $(if $(filter 0,$(shell id -u)),--allow-root)

.PHONY: setup system-run system-test run plan test test-fast notebook notebooks lint format \
	bench clean

setup: $(STAMP)

# Debian packages beyond Python (installed when root or passwordless sudo, else one line says
# what to run): libusb-1.0-0 for open3d; for the tests also chromium + chromium-driver.
system-run:
	@PYTHON=$(PYTHON) bash scripts/setup_system.sh run

system-test:
	@PYTHON=$(PYTHON) bash scripts/setup_system.sh test

$(STAMP): environment.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.txt
	@# make the repository importable (planner, workbench) without building a wheel
	$(PY) -c "import sysconfig, pathlib; pathlib.Path(sysconfig.get_paths()['purelib'], 'scanplan.pth').write_text(str(pathlib.Path.cwd()) + '\n')"
	@# compile the numba kernels of a plan (coverage, registrability, network, route) into
	@# their on-disk cache, so the first plan does not pay it
	$(PY) -c "from planner.warmup import warm_up; warm_up()"
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

run: system-run setup
	$(PY) -m workbench $(SITE) --port $(PORT)

plan: setup
	$(PY) -m planner plan $(SITE) --out out/plan.json

test: system-test setup
	$(PY) -m pytest -q

test-fast: system-run setup
	$(PY) -m pytest -q -m "not e2e"

# JupyterLab on notebooks/ (prints the URL with its token; Ctrl+C to stop).
notebook: system-run setup
	cd notebooks && ../$(VENV)/bin/jupyter lab --no-browser --ip 127.0.0.1 --port $(NB_PORT) $(ALLOW_ROOT)

# Regenerate the .ipynb files from their jupytext sources notebooks/NN_*.py.
notebooks: setup
	$(PY) notebooks/build_notebooks.py

lint: setup
	$(VENV)/bin/ruff check planner workbench tests bench $(NB_MODULES)
	$(VENV)/bin/ruff format --check planner workbench tests bench $(NB_MODULES)
	$(VENV)/bin/mypy  # planner/ and workbench/, configured in pyproject.toml

format: setup
	$(VENV)/bin/ruff format planner workbench tests bench $(NB_MODULES)
	$(VENV)/bin/ruff check --fix planner workbench tests bench $(NB_MODULES)

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
