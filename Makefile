# Every target works on a fresh clone: the venv is made and filled on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The dynamic marker lands in real time; the static markers fly the same start alongside
# (the start: dynmarker/station/demo.py DEMO_START).
demo: $(STAMP)
	$(BIN)/dynmarker-station demo

test: $(STAMP)
	$(BIN)/ruff check dynmarker tests
	$(BIN)/python -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	$(BIN)/ruff check dynmarker tests
	$(BIN)/ruff format --check dynmarker tests

bench: $(STAMP)
	$(BIN)/dynmarker-bench protocol --json
	$(BIN)/dynmarker-bench perception --json
	$(BIN)/dynmarker-bench timing --json
	$(BIN)/dynmarker-bench landing --runs 20 --json

clean:
	rm -rf $(VENV) runs .pytest_cache
