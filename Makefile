# One-command set-up and the two README commands. `make setup` is idempotent.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
DEMO ?= demo
# Where torch comes from. Empty: the default index (PyPI's torch==2.13.0 is the CUDA build on
# Linux; machines with a local CPU-wheel index get that). CPU only, from PyTorch's own index:
#   make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu
# A given CUDA version: TORCH_INDEX=https://download.pytorch.org/whl/cuXYZ (pytorch.org lists them)
TORCH_INDEX ?=
TORCH_FLAGS := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))

.PHONY: setup demo test test-attack test-wheel lint bench clean-demo

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/install_system_deps.sh
	./scripts/install_system_deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
	$(PIP) install -q torch==2.13.0 $(TORCH_FLAGS)
	# The tests compare with pyrender (tests/gen/test_render.py) beside PyOpenGL >= 3.1.7
	# (pyrender pins 3.1.0, which lacks what OSMesa needs): without deps here, its other
	# dependencies are in the dev extra.
	# A user install needs none of this (pyrender is the optional `pyrender` extra).
	$(PIP) install -q --no-deps pyrender==0.1.45
	$(PIP) install -q -e ".[train,dev]"
	# torch-dependent test libraries, without deps so they cannot pull another torch build
	$(PIP) install -q --no-deps kornia==0.9.2 kornia-rs==0.2.0 pytorch-msssim==1.0.0
	@echo "setup: in this dev venv pip check names pyrender's PyOpenGL==3.1.0 pin (expected; a user install is clean)"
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
		tests/trainer/test_attack_faults.py tests/trainer/test_attack_tensorboard.py \
		tests/trainer/test_chaos_fit.py

# The wheel as a user gets it: build, install into a fresh venv, use outside the checkout.
test-wheel: setup
	./scripts/run_tests.sh -m wheel tests/test_wheel.py

lint: setup
	$(VENV)/bin/ruff check stillbox_gen trainer tests bench

bench: setup
	$(PY) bench/bench_generate.py

clean-demo:
	rm -rf $(DEMO)
