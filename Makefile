# One-command set-up and the two README commands. `make setup` is idempotent.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
DEMO ?= demo

.PHONY: setup demo test test-attack test-wheel lint bench clean-demo

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/install_system_deps.sh
	./scripts/install_system_deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
	$(PIP) install -q torch==2.13.0
	# pyrender pins PyOpenGL==3.1.0, which lacks what OSMesa needs: install it without deps;
	# its real dependencies are listed in pyproject.toml.
	$(PIP) install -q --no-deps pyrender==0.1.45
	$(PIP) install -q -e ".[train,dev]"
	@echo "setup: pip's complaint that pyrender wants PyOpenGL==3.1.0 is expected (see pyproject.toml)"
	touch $(STAMP)

# The main job on small defaults: generate a tiny dataset, train briefly, evaluate, preview.
demo: setup
	./scripts/demo.sh $(DEMO)

test: setup
	./scripts/run_tests.sh

# The attack suites (also in `make test`) plus the chaos runs: kill -9 of workers at random
# moments of a generate and of a streamed fit (docs/safety.md). STILLBOX_CHAOS_RUNS=10 for more random runs.
test-attack: setup
	./scripts/run_tests.sh -m "attack or not wheel" tests/test_attack_data.py \
		tests/test_property.py tests/gen/test_attack_generate.py \
		tests/gen/test_attack_generate_faults.py tests/gen/test_attack_cache.py \
		tests/gen/test_chaos.py tests/trainer/test_attack_train.py \
		tests/trainer/test_attack_faults.py tests/trainer/test_chaos_fit.py

# The wheel as a user gets it: build, install into a fresh venv, use outside the checkout.
test-wheel: setup
	./scripts/run_tests.sh -m wheel tests/test_wheel.py

lint: setup
	$(VENV)/bin/ruff check stillbox_gen trainer tests bench

bench: setup
	$(PY) bench/bench_generate.py

clean-demo:
	rm -rf $(DEMO)
