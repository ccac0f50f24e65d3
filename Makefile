PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
# --no-compile: Python byte-compiles the modules it imports on first use; compiling every file of
# jax, scipy and matplotlib up front made the install 64 s here instead of 25 s
	$(BIN)/pip install --no-compile -e '.[dev,reference]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxstruct demo --out out

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

clean:
	rm -rf $(VENV) out
