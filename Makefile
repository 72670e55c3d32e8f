# stockvol: two commands do everything.  `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SITE ?= small
JOBS ?= 2
# OpenBLAS threads fight the 2 Snakemake jobs for 2 cores (10x slower small solves): one thread each.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: demo test lint clean

$(BIN)/stockvol: pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/stockvol

.venv: $(BIN)/stockvol

demo: .venv
	$(BIN)/stockvol demo --site $(SITE) --jobs $(JOBS)

test: .venv
	$(BIN)/python -m pytest -q

lint: .venv
	$(BIN)/snakemake --lint

clean:
	rm -rf results logs benchmarks demo
