# Two commands on a fresh machine with Python 3.11:
#   make run    set up .venv, install pronto_jax, solve and plot the reference mission
#   make test   set up .venv with the dev tools and run the test suite
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: run test test-all bench-quick venv dev clean

$(VENV)/.installed: pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found; set PYTHON=/path/to/python3.11" >&2; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.dev-installed: $(VENV)/.installed
	$(PY) -m pip install --quiet -e ".[dev,peers]"
	@# comma-deps-acados (extra peers) vendors a slim CasADi over the full one's files (IPOPT, fatrop):
	@# where the module's version is not the distribution's, reinstall the full CasADi's files
	$(PY) -c "import casadi, importlib.metadata as m, sys; sys.exit(casadi.__version__ != m.version('casadi'))" \
	    || $(PY) -m pip install --quiet --force-reinstall --no-deps "casadi==$$($(PY) -c "import importlib.metadata as m; print(m.version('casadi'))")"
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $@

venv: $(VENV)/.installed
dev: $(VENV)/.dev-installed

run: $(VENV)/.installed
	$(PY) -m pronto_jax.app.main --out $(OUT)

test: $(VENV)/.dev-installed
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not slow"

test-all: $(VENV)/.dev-installed
	$(PY) -m pytest -q -n 2 --dist loadgroup

bench-quick: $(VENV)/.dev-installed
	$(VENV)/bin/pronto-bench --quick

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
