# Two commands on a fresh clone: `make repro` (whole DVC pipeline) and `make test`.
VENV ?= .venv
PYTHON ?= python3
BIN := $(abspath $(VENV))/bin
# DVC stage commands call `herdflow`, so the venv's bin goes first on PATH.
export PATH := $(BIN):$(PATH)
export DVC_NO_ANALYTICS := 1
# Keep numba's compile cache inside the venv (never in git).
export NUMBA_CACHE_DIR ?= $(abspath $(VENV))/numba-cache

.PHONY: install repro repro-frames test bench viewer-deps clean

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,ray]'
	touch $@

install: $(VENV)/.installed

repro: install
	$(BIN)/dvc repro

# The pipeline with a frames model distilled from each state model, played in every experiment
# (docs/learning.md: about 35 minutes on top of `make repro` on 2 cores).
repro-frames: install
	$(BIN)/dvc exp run -S 'distill.models=[predefined,perturbed]' \
		-S 'distill.experiments=[lattice,pachinko,perturbed,fear,alignment,separation-cohesion]'

test: install
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/herdflow bench

# Debian's software Vulkan driver, for `herdflow view --screenshot` without a GPU (optional).
viewer-deps:
	@if [ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || [ -e /usr/share/vulkan/icd.d/lvp_icd.aarch64.json ]; then \
		echo "software Vulkan already installed"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null; \
	else \
		echo "not root or no apt-get: skipping"; exit 1; \
	fi

clean:
	rm -rf $(VENV)
