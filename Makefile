# Two set-up-and-go targets (README): `make demo` and `make test`. Both install what is missing
# (Debian packages for headless EGL, a virtualenv with minwarp and its test extra) and then run.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.minwarp-installed

.PHONY: setup demo test test-slow bench bench-quick bench-foundation clean

setup: $(STAMP)

$(STAMP): pyproject.toml tools/setup_system.sh
	bash tools/setup_system.sh
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: setup
	$(PY) -m tools.demo --out out/demo

test: setup
	$(VENV)/bin/pytest -q

test-slow: setup
	$(VENV)/bin/pytest -q -m slow

# the benchmark report (`minwarp bench`: time against error for every method, Table 1-3 analogues, scale)
bench: setup
	$(VENV)/bin/minwarp bench --out out/bench

bench-quick: setup
	$(VENV)/bin/minwarp bench --quick --out out/bench-quick

# LDI ray casting, LDI shading and the reference renderer alone
bench-foundation: setup
	$(PY) -m tools.bench_foundation

clean:
	rm -rf out build *.egg-info
