# Tessera: the two quick-start commands are `make serve` and `make test` (see README.md).
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000
DATA_DIR ?= data

.PHONY: setup system-deps runtime-deps serve test lint bench bench-quick clean

$(BIN)/tessera: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,cluster]'
	touch $@

setup: $(BIN)/tessera

# Debian packages: Debian's PoCL (CPUs newer than the PoCL wheel's LLVM), and for the
# tests Chromium (browser tests) and POV-Ray (the peer).
system-deps:
	scripts/install-system-deps.sh

runtime-deps:
	scripts/install-system-deps.sh --runtime

serve: setup runtime-deps
	$(BIN)/tessera serve --host $(HOST) --port $(PORT) --data-dir $(DATA_DIR)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: setup system-deps lint
	$(BIN)/pytest -q -ra -n 2 --dist loadfile

bench-quick: setup
	$(BIN)/tessera bench --quick --out artifacts/bench-quick

bench: setup
	$(BIN)/tessera bench --out artifacts/bench

clean:
	rm -rf $(VENV) build dist *.egg-info artifacts
