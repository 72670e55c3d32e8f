# stockvol: two commands do everything.  `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SITE ?= small
JOBS ?= 2
# OpenBLAS threads fight the 2 Snakemake jobs for 2 cores (10x slower small solves): one thread each.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
unexport PYTHONDONTWRITEBYTECODE

LOCK := requirements.lock

.PHONY: demo test lint lock clean

# The venv is exactly the lock (every version and file hash checked), then stockvol itself, built
# with the locked setuptools.  `make lock` after editing pyproject.toml's dependencies.
# The venv's bytecode is compiled once, in parallel (pip's own compile is serial: 20 of its 57 s): a job
# that cannot write it (a read-only venv on a cluster's nodes, PYTHONDONTWRITEBYTECODE set when snakemake
# is called directly) would otherwise compile every module it imports, every time: +1.0 s of CPU for a
# features job, +2.0 s for a stereo job, +3.0 s for Snakemake itself (BENCHMARKS, #12 session 12).
$(BIN)/stockvol: $(LOCK) pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --no-compile --require-hashes -r $(LOCK)
	$(BIN)/pip install --quiet --no-compile --no-deps --no-build-isolation -e .
	$(BIN)/python -m compileall -q -j 0 $$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') \
		stockvol > /dev/null || echo "compileall: some modules were left to compile on import"
	touch $(BIN)/stockvol

.venv: $(BIN)/stockvol

demo: .venv
	$(BIN)/stockvol demo --site $(SITE) --jobs $(JOBS)

# Two pytest processes share the two cores: the integration tests (Snakemake runs of 2 jobs, whose
# serial steps leave a core idle) and, beside them, the unit tests and doctests, whose report follows.
# Both must pass (pytest exits non-zero on a failure and when it collected no test).
test: .venv
	@unit_log=$$(mktemp); \
	$(BIN)/python -m pytest -q tests stockvol --ignore=tests/integration > $$unit_log 2>&1 & unit=$$!; \
	$(BIN)/python -m pytest -q tests/integration; integration_rc=$$?; \
	wait $$unit; unit_rc=$$?; echo "--- unit tests and doctests:"; cat $$unit_log; rm -f $$unit_log; \
	test $$integration_rc -eq 0 -a $$unit_rc -eq 0

# Re-resolve requirements.lock from pyproject.toml (pip-tools, Python 3.11; existing pins kept when
# still allowed, UPGRADE=1 moves all to the newest) and rewrite envs/stockvol.yaml from it.
lock: .venv
	$(BIN)/pip install --quiet 'pip-tools>=7.4,<8'
	$(BIN)/stockvol lock $(if $(UPGRADE),--upgrade)

lint: .venv
	$(BIN)/snakemake --lint --config site_dir=$(or $(SITE_DIR),demo/$(SITE)/site)

clean:
	rm -rf results logs benchmarks demo
