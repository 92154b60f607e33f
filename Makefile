# The two commands of the README: `make demo` and `make test`. Both share one virtual environment at .venv/.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# glibc's transparent huge pages for XLA's buffers (learn/host.py). A `python -m` command of the project sets them
# itself; pytest is not one of its commands, so the tests get them here. C2A_HUGEPAGES=0 or a GLIBC_TUNABLES of
# your own leaves the allocator alone.
ALLOCATOR := $(if $(or $(filter 0,$(C2A_HUGEPAGES)),$(GLIBC_TUNABLES)),,GLIBC_TUNABLES=glibc.malloc.hugetlb=1)

.PHONY: install demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m eval.demo --out runs/demo

lint: $(STAMP)
	$(PY) -m ruff check .

test: $(STAMP) lint
	$(ALLOCATOR) $(PY) -m pytest -q -n 2 --dist loadgroup tests

test-fast: $(STAMP) lint
	$(ALLOCATOR) $(PY) -m pytest -q -n 2 --dist loadgroup -m "not slow" tests

bench: $(STAMP)
	$(PY) -m bench.envs gridworld --out runs/bench/gridworld.json

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
