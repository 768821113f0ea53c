# Fresh machine: `make demo` runs the main job on the embedded simulator; `make test` runs the tests.
# Both install what they need into .venv first (CPU torch before anything that depends on torch,
# so pip never pulls a multi-GB CUDA build).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH_SPEC ?= torch==2.13.0
PLUGINS := $(sort $(wildcard plugins/*/pyproject.toml))
DEMO_DIR ?= demo

.PHONY: install demo test test-fast bench docs clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml $(PLUGINS)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e '.[test,clip]' $(foreach p,$(PLUGINS),-e $(dir $(p)))
	touch $@

demo: install
	$(PY) -m embodied_aux demo --out=$(DEMO_DIR)

test: install
	WANDB_MODE=offline $(PY) -m pytest -q

test-fast: install
	WANDB_MODE=offline $(PY) -m pytest -q -m "not slow"

# every benchmark writes its record under benchmarks/results/ (benchmarks/records.py); `make docs` renders the docs' tables from them
bench: install
	$(PY) benchmarks/bench_sim.py --record
	$(PY) benchmarks/bench_train.py --record
	$(PY) benchmarks/bench_recurrence.py --record
	$(PY) benchmarks/bench_losses.py --record
	$(PY) benchmarks/bench_pipeline.py --record
	$(PY) benchmarks/bench_memory.py --record
	$(PY) benchmarks/bench_evaluate.py --record

docs: install
	$(PY) benchmarks/render_docs.py

clean:
	rm -rf $(VENV) $(DEMO_DIR) .pytest_cache
