# The two front-door commands: `make run` and `make test` (both set up .venv when needed).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum environment.txt | cut -d' ' -f1)
SITE   ?= sample_sites/campus.geojson
PORT   ?= 8080

.PHONY: setup run plan test test-fast lint format bench clean

setup: $(STAMP)

$(STAMP): environment.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.txt
	@# make the repository importable (planner, workbench) without building a wheel
	$(PY) -c "import sysconfig, pathlib; pathlib.Path(sysconfig.get_paths()['purelib'], 'scanplan.pth').write_text(str(pathlib.Path.cwd()) + '\n')"
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

run: setup
	$(PY) -m workbench $(SITE) --port $(PORT)

plan: setup
	$(PY) -m planner plan $(SITE) --out out/plan.json

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not e2e"

lint: setup
	$(VENV)/bin/ruff check planner workbench tests bench
	$(VENV)/bin/ruff format --check planner workbench tests bench
	$(VENV)/bin/mypy  # planner/ and workbench/, configured in pyproject.toml

format: setup
	$(VENV)/bin/ruff format planner workbench tests bench
	$(VENV)/bin/ruff check --fix planner workbench tests bench

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
