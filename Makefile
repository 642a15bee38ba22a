# Set-up and entry points. `make demo` and `make test` create .venv on first use, in
# either order: the demo installs the package alone, the tests add the test, bench and
# dev extras on top. `make docs` adds the docs extra and builds the documentation site
# into docs/_build/html.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
DOCS_STAMP := $(VENV)/.installed-docs
DOCS_OUT := docs/_build/html

.PHONY: demo test bench lint docs clean

$(PY):
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
		{ echo "morphable needs Python >= 3.11 (found $$($(PYTHON) --version))"; exit 1; }
	@$(PYTHON) -m venv $(VENV) 2>/dev/null || { \
		echo "python venv module missing: installing python3-venv"; \
		apt-get update -qq && apt-get install -y -qq python3-venv && $(PYTHON) -m venv $(VENV); }
	$(PY) -m pip install -q --upgrade pip

# the package and its run-time dependencies only: what `make demo` needs
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e .
	@touch $@

$(TEST_STAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[test,bench,dev]'
	@touch $@

$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[docs]'
	@touch $@

demo: $(STAMP)
	$(VENV)/bin/morphable demo

test: $(TEST_STAMP)
	$(PY) -m pytest

bench: $(TEST_STAMP)
	$(PY) -m pip install -q -e '.[peers]'
	@# every benchmark runs (quick defaults); a missed target fails `make bench` at the end
	status=0; for f in benchmarks/bench_*.py; do echo "== $$f"; $(PY) $$f || status=1; done; \
		exit $$status

lint: $(TEST_STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

# the documentation site into $(DOCS_OUT): first the examples of the docstrings and of the
# pages as doctests, then Sphinx with warnings as errors (-W), from a fresh environment (-E)
# so that a warning is never hidden by a cached page. The internal links are checked: a
# page's link to a missing page or anchor is a warning (myst-parser), and so is a
# docstring's :func:/:class:/:attr: to a name the code does not have (-n, docs/conf.py).
docs: $(DOCS_STAMP)
	$(PY) -m pytest -q -p no:cacheprovider --doctest-glob='*.md' src README.md $(wildcard docs/*.md)
	$(PY) -m sphinx -b html -E -n -W --keep-going -q docs $(DOCS_OUT)
	@echo "documentation: $(DOCS_OUT)/index.html"

clean:
	rm -rf $(VENV) morphable-demo .pytest_cache docs/_build docs/api
