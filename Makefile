# The two set-up commands of the README. Each installs what it needs first.
PYTHON ?= python3
OUT ?= results

# Ray pins gymnasium below the main environment's, so the RLlib engine is tested in its own venv.
# It sees the main install's packages (torch, numba, pybullet, ...): pip adds only what ray needs
# beyond them, its own gymnasium shadowing the main one; alone, it installs everything.
RLLIB_VENV ?= .venv-rllib
RLLIB_PYTHON = $(RLLIB_VENV)/bin/python
RLLIB_TESTS = tests/agents/test_rllib_env.py tests/agents/test_rllib_train.py

.PHONY: reproduce test test-rllib test-slow bench lint

reproduce:  ## install, then run the paper's scenario shielded and unshielded, with plots
	$(PYTHON) -m pip install -q -e .
	hri reproduce --out $(OUT)

test:  ## install with the test, RL and video extras, run the test suite, then test-rllib
	$(PYTHON) -m pip install -q -e ".[dev,rl,video]"
	$(PYTHON) -m pytest -q
	$(MAKE) test-rllib PYTHON=$(PYTHON)

test-rllib:  ## the RLlib engine's tests in $(RLLIB_VENV) (made if missing) with the rllib extra
	test -x $(RLLIB_PYTHON) || $(PYTHON) -m venv --system-site-packages $(RLLIB_VENV)
	$(RLLIB_PYTHON) -m pip install -q -e ".[rllib]" "pytest>=8"
	HRI_RLLIB_TESTS=1 OPENBLAS_NUM_THREADS=1 $(RLLIB_PYTHON) -m pytest -q $(RLLIB_TESTS)

test-slow:  ## the long runs behind the `slow` marker (full training, full reproduction)
	$(PYTHON) -m pytest -q -m slow

bench:
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_field.py
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_kinematics.py
	OPENBLAS_NUM_THREADS=1 $(PYTHON) benchmarks/bench_shield.py

lint:
	ruff check .
