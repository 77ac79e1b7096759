# make demo: the decoupled-vs-coupled comparison on the default arm.  make test: the test suite.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,viz]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/nmpc-arm info --json results/demo/info.json

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check nmpc_arm tests experiments

bench: $(STAMP)
	$(BIN)/nmpc-arm bench --json results/bench.json

clean:
	rm -rf $(VENV) results build *.egg-info
