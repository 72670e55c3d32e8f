# stockvol: two commands do everything.  `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SITE ?= small
JOBS ?= 2
# OpenBLAS threads fight the 2 Snakemake jobs for 2 cores (10x slower small solves): one thread each.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

LOCK := requirements.lock

.PHONY: demo test lint lock clean

# The venv is exactly the lock (every version and file hash checked), then stockvol itself, built
# with the locked setuptools.  `make lock` after editing pyproject.toml's dependencies.
$(BIN)/stockvol: $(LOCK) pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --require-hashes -r $(LOCK)
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(BIN)/stockvol

.venv: $(BIN)/stockvol

demo: .venv
	$(BIN)/stockvol demo --site $(SITE) --jobs $(JOBS)

test: .venv
	$(BIN)/python -m pytest -q

# Re-resolve requirements.lock from pyproject.toml (pip-tools, Python 3.11; existing pins kept when
# still allowed, UPGRADE=1 moves all to the newest) and rewrite envs/stockvol.yaml from it.
lock: .venv
	$(BIN)/pip install --quiet 'pip-tools>=7.4,<8'
	$(BIN)/stockvol lock $(if $(UPGRADE),--upgrade)

lint: .venv
	$(BIN)/snakemake --lint --config site_dir=$(or $(SITE_DIR),demo/$(SITE)/site)

clean:
	rm -rf results logs benchmarks demo
