# Two-command quickstart: `make demo` and `make test`. Both create or update .venv when needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The default pins torch's CPU build. GPU users: `make CONSTRAINTS= demo` after installing a CUDA torch in .venv.
CONSTRAINTS ?= -c constraints-cpu.txt
DEMO_OUT ?= runs/demo

.PHONY: install demo test test-slow lint format benchmarks clean

$(STAMP): pyproject.toml constraints-cpu.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(CONSTRAINTS) -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	@echo "== The shipped Formation policy (trained 2.5M frames), 100 greedy episodes =="
	$(PY) examples/evaluate.py --pretrained formation_N4 --episodes 100 \
		--gif $(DEMO_OUT)/pretrained_formation.gif --json $(DEMO_OUT)/pretrained_eval.json
	@echo "== Training CDC on Formation for 300k frames (about 12 minutes on a 2-core CPU) =="
	@# A second `make demo` continues an interrupted run and keeps a finished one.
	@if [ -f $(DEMO_OUT)/eval.json ]; then \
		echo "$(DEMO_OUT) holds a finished demo run (eval.json): make DEMO_OUT=<folder> demo trains another"; \
	elif [ -f $(DEMO_OUT)/config.json ]; then \
		echo "$(PY) examples/train_cdc.py --resume $(DEMO_OUT)"; \
		$(PY) examples/train_cdc.py --resume $(DEMO_OUT); \
	else \
		echo "$(PY) examples/train_cdc.py --scenario formation --n-agents 4 --preset demo --out $(DEMO_OUT)"; \
		$(PY) examples/train_cdc.py --scenario formation --n-agents 4 --preset demo --out $(DEMO_OUT); \
	fi

# One worker per core; the Ray tests share one worker (xdist_group), so one local Ray runs at a time.
test: $(STAMP)
	$(PY) -m pytest -n auto --dist loadgroup

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

benchmarks: $(STAMP)
	$(PY) benchmarks/heat_kernel.py
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
