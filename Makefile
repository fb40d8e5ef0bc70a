# brdffit — the two quickstart commands are `make demo` and `make test`.
# Each creates .venv and installs the project into it when needed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.brdffit-installed

# Test workers (pytest-xdist): one per core, at most 4 (the largest test process peaked at
# 3.6 GB RSS; the slowest file, the notebooks, bounds the wall time anyway).
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: demo test test-slow bench bench-io bench-smoke synthetic golden lint clean docs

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

# The documentation site (mkdocs.yml, docs/): `make docs` builds site/ with warnings as errors.
# Installs the `docs` extra, and MathJax (its npm package, checked by sha256) so that the site
# renders its equations without network; the build itself fetches nothing. DOCS_NOTEBOOKS
# (default, all, none, or names) chooses the tutorials executed (docs/gen/notebooks.py).
DOCS_STAMP := $(VENV)/.brdffit-docs-installed
MATHJAX_VERSION := 3.2.2
MATHJAX_SHA256 := 1b9c0a1c44df864e915690558e72adb9cc5203360daefd385084ced3b6c64c09
MATHJAX_DIR := build/mathjax

$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -c constraints-dev.txt -e '.[test,docs]'
	touch $(DOCS_STAMP)

$(MATHJAX_DIR)/.stamp:
	mkdir -p $(MATHJAX_DIR)
	cd $(MATHJAX_DIR) && npm pack --silent mathjax@$(MATHJAX_VERSION) >/dev/null \
	  && echo "$(MATHJAX_SHA256)  mathjax-$(MATHJAX_VERSION).tgz" | sha256sum -c --quiet \
	  && tar xzf mathjax-$(MATHJAX_VERSION).tgz package/es5/tex-chtml.js \
	     package/es5/output/chtml/fonts/woff-v2
	touch $@

docs: $(DOCS_STAMP) $(MATHJAX_DIR)/.stamp
	NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(BIN)/mkdocs build --strict --clean

lint: $(STAMP)
	$(BIN)/ruff check brdffit tests

clean:
	rm -rf $(VENV) demo-output .pytest_cache
