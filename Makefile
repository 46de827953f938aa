# Front door: `make demo` and `make test`. Every target sets itself up on a fresh clone.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo check test test-slow test-all bench docs reproduce encounters reliability realtime-check lockstep-stress screenshots clean

setup: $(STAMP)

# Idempotent: rebuilt only when pyproject.toml changes (or the venv is missing). uv (from PyPI,
# into the venv) installs the versions pyproject.toml pins, as pip would, and compiles them.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet 'uv>=0.13,<0.14'
	$(VENV)/bin/uv pip install --quiet --compile-bytecode --python $(PY) -e '.[test]'
	touch $(STAMP)

demo: setup
	$(VENV)/bin/fleet-gcs up scenarios/paper_sim2.toml --lockstep --out runs/demo --overwrite

# The tiers. `make check`: ruff and every test that starts no fleet (unit, property, in-process).
# `make test` (what CI runs): those and the fleets, two test files at a time
# (pytest-xdist, one file per worker: a file's fleets and fixtures stay together), then the tests
# marked realtime alone (a real-time fleet beside another run would miss its deadlines). Tests
# marked slow (long multi-process and real-time runs, kill -9 of hosts, large fleets) run in
# `make test-slow`; `make test-all` runs everything.
check: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m pytest -q -rs -m "not slow and not realtime and not fleet" -n 2 --dist loadgroup

test: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m pytest -q -rs -m "not slow and not realtime" -n 2 --dist loadfile
	$(PY) -m pytest -q -rs -m "not slow and realtime"

test-slow: setup
	$(PY) -m pytest -q -m slow

test-all: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m pytest -q

bench: setup
	@$(PY) bench/run_all.py

# The scenario file's reference (docs/scenario-format.md), made from the reader itself.
docs: setup
	$(PY) tools/scenario_format.py --out docs/scenario-format.md

reproduce: setup
	$(PY) tools/reproduce.py --out docs/reproduction.md

# The swarm against generated traffic of every COLREGs class (one to three ships, rule-ignoring),
# scored per ship: CPA, tier, the class assigned, the rules complied with (docs/encounters.md).
encounters: setup
	$(PY) tools/encounters.py --out docs/encounters.md

reliability: setup
	$(PY) tools/reliability.py --out docs/reliability.md

# Five 180 s real-time runs of the realistic law over a lossy, delayed radio.
realtime-check: setup
	$(PY) tools/realtime_check.py --out docs/realtime-links.md

# Many lockstep runs of 24 vessels, mesh and hub, every lost state or batch counted (issue 30).
lockstep-stress: setup
	$(PY) tools/lockstep_stress.py --out docs/lockstep-stress.md

# The review as the real Rerun viewer draws it (headless, software Vulkan; installs Debian's
# mesa-vulkan-drivers if missing): PNGs of the default layout to docs/screenshots.
screenshots: setup
	$(PY) tools/screenshots.py --out docs/screenshots

clean:
	rm -rf runs .pytest_cache
