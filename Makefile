# The README's two commands. Both build .venv from scratch when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Where a CPU build of torch is on offer (pip finds torch==$(TORCH_CPU) locally), take it
# instead of the multi-GB CUDA build an unpinned "torch" would pull.
TORCH_CPU ?= 2.13.0

.PHONY: demo test venv clean

$(BIN)/teelab: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "torch==$(TORCH_CPU)" || echo "torch $(TORCH_CPU) CPU build not on offer; pip will choose torch"
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(BIN)/teelab

venv: $(BIN)/teelab

# DEMO_ARGS: extra `teelab demo` options, e.g. DEMO_ARGS="--port 8090"
demo: venv
	$(BIN)/teelab demo $(DEMO_ARGS)

test: venv
	command -v chromium >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q chromium)
	# The store tests also run on PostgreSQL: a throwaway server from Debian's package.
	ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q postgresql)
	$(BIN)/ruff check .
	PATH="$(CURDIR)/$(BIN):$$PATH" tests/run-pytest.sh $(BIN)/python

clean:
	rm -rf $(VENV) build *.egg-info
