# The two set-up commands of the README. Each installs what it needs first.
PYTHON ?= python3
OUT ?= results

.PHONY: reproduce test test-slow bench lint

reproduce:  ## install, then run the paper's scenario shielded and unshielded, with plots
	$(PYTHON) -m pip install -q -e .
	hri reproduce --out $(OUT)

test:  ## install with the test, RL and video extras, then run the test suite
	$(PYTHON) -m pip install -q -e ".[dev,rl,video]"
	$(PYTHON) -m pytest -q

test-slow:  ## the long runs behind the `slow` marker (full training, full reproduction)
	$(PYTHON) -m pytest -q -m slow

bench:
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_field.py
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_kinematics.py
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_shield.py

lint:
	ruff check .
