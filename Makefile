PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
# (not --no-compile: with PYTHONDONTWRITEBYTECODE set, as here, every process would then compile
# every module it imports from source: 3.5 s more to import jax, scipy and matplotlib; a clean
# clone's make test took 1148 s with it, 1048 s without, on the same code)
	$(BIN)/pip install -e '.[dev,reference]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxstruct demo --out out

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

clean:
	rm -rf $(VENV) out
