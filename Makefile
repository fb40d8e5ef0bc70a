# brdffit — the two quickstart commands are `make demo` and `make test`.
# Each creates .venv and installs the project into it when needed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.brdffit-installed

# Test workers (pytest-xdist): one per core, at most 4 (the largest test process peaked at
# 3.6 GB RSS; the slowest file, the notebooks, bounds the wall time anyway).
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: demo test test-slow bench bench-io bench-smoke synthetic golden lint clean

$(STAMP): pyproject.toml constraints-dev.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints-dev.txt -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/brdffit demo --output demo-output --force

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m slow

bench: $(STAMP)
	$(BIN)/python benchmarks/fit_speed.py
	$(BIN)/python benchmarks/io_speed.py

# Text formats' read/write at 1e4, 1e5 and 1.458e6 rows against np.loadtxt/np.savetxt
# (benchmarks/README.md, "Text file reading and writing")
bench-io: $(STAMP)
	$(BIN)/python benchmarks/io_speed.py

bench-smoke: $(STAMP)
	$(BIN)/python benchmarks/fit_speed.py --smoke

synthetic: $(STAMP)
	$(BIN)/python -m brdffit._simulate.regenerate data/synthetic

golden: $(STAMP)
	$(BIN)/python tests/regenerate_golden.py

lint: $(STAMP)
	$(BIN)/ruff check brdffit tests

clean:
	rm -rf $(VENV) demo-output .pytest_cache
