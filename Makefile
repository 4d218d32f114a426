# Set-up and entry points. `make demo` and `make test` each do the whole set-up on a
# fresh Debian machine with Python 3.10+ and pip: a .venv, the project with its extras,
# the system library open3d needs (libusb-1.0-0) and, when run as root, Debian's chromium
# (the review page's browser test; skipped without it).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# numba's OpenMP threads wait passively (spinning costs 2-25x on shared cores); see handdb/__init__.py
OMP_WAIT_POLICY ?= PASSIVE
export OMP_WAIT_POLICY

.PHONY: demo test bench sysdeps venv clean lint mutation

demo: $(STAMP)
	rm -rf out/demo
	$(VENV)/bin/handdb demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

# mutation testing of sync/, glove/protocol.py, dbtools/sampling.py, recognizers/sig/emd.py
# ([tool.mutmut] in pyproject.toml, docs/mutation.md). CPU heavy: niced, two workers; numba
# kernels run as Python (NUMBA_DISABLE_JIT=1) so that mutants of jitted code are exercised.
# MUTANTS narrows the run to mutant-name globs, e.g. MUTANTS='glove.protocol* sync.refine*'
mutation: $(STAMP)
	NUMBA_DISABLE_JIT=1 nice -n 5 $(VENV)/bin/mutmut run --max-children 2 $(MUTANTS)
	$(VENV)/bin/mutmut results
	$(PY) tests/_mutation_scores.py

sysdeps:
	@if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
		echo "installing libusb-1.0-0 (needed by open3d) with apt"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	else \
		echo "open3d needs the system library libusb-1.0-0; run: sudo apt-get update && sudo apt-get install -y libusb-1.0-0"; \
		exit 1; \
	fi
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
		echo "installing chromium (the review page's browser test) with apt"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else \
		echo "note: no chromium; the review page's browser test will be skipped (sudo apt-get install -y chromium chromium-driver)"; \
	fi

$(STAMP): pyproject.toml | sysdeps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev,dask]'
	touch $(STAMP)

venv: $(STAMP)

clean:
	rm -rf $(VENV) out .pytest_cache
