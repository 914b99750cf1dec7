# `make run` and `make test` set up everything on a fresh machine (Debian packages,
# the virtual environment, the package) and then run the default episode / the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# Offscreen rendering (cameras, scene previews) needs EGL + Mesa, and OSMesa as the fallback;
# installed here, never by hand.
DEB_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# Python writes the bytecode of what it imports (into .venv and src), which every later
# process then reuses: an environment that sets PYTHONDONTWRITEBYTECODE would otherwise
# make each of them compile its imports again (tens of seconds for torch and its kin).
unexport PYTHONDONTWRITEBYTECODE

# Foxglove's MCAP and ROS 2 CDR readers (Node.js), for the bag test: see tools/foxglove-read.
FOXGLOVE_READER := tools/foxglove-read
NODE_STAMP := $(FOXGLOVE_READER)/node_modules/.installed

.PHONY: run test lint bench system-deps clean clean-cache

system-deps:
	@missing=""; for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; fi

# The development install takes the optional extras too (Ray, Rerun, casadi, gymnasium with
# stable-baselines3 and torch, Cyclone DDS and the ROS 2 rclpy wheels, transformers and shapely
# for the perception studies, the odometry pipelines with GTSAM, OpenCV and evo), so the
# tests cover them.
$(STAMP): pyproject.toml | system-deps
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { echo "Python >= 3.11 required"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q --no-compile -e '.[dev,ray,viz,nmpc,rl,ros,ros-test,perception,odometry]'
	@# Two warm-ups side by side, each about a minute, once instead of in every process
	@# that starts before their caches exist: the bytecode of what we import (pip would
	@# compile all 20 000 files on one core, most never imported: tools/warm-imports.py)
	@# and numba's flight kernels (tools/warm-kernels.toml).
	$(BIN)/python tools/warm-imports.py & \
	$(BIN)/fwavsim run tools/warm-kernels.toml --out $(VENV)/.warm-kernels > /dev/null; \
	status=$$?; wait $$! || status=1; rm -rf $(VENV)/.warm-kernels; exit $$status
	@touch $@

run: $(STAMP)
	$(BIN)/fwavsim run

$(NODE_STAMP): $(FOXGLOVE_READER)/package-lock.json
	@command -v npm >/dev/null || { echo "installing Debian packages: nodejs npm"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq nodejs npm; }
	npm ci --silent --no-audit --no-fund --prefix $(FOXGLOVE_READER)
	@touch $@

# The tests on two processes (pytest-xdist; a file's tests stay together, so module fixtures
# run once), one BLAS/OpenMP thread each since the two share two cores, then those that time
# the wall clock or need every core, alone. Each lists its slowest tests, for the time budget.
test: $(STAMP) lint $(NODE_STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow and not serial" --durations=15
	$(BIN)/python -m pytest -q -m "serial and not slow" --durations=15

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples tools
	$(BIN)/ruff format --check src tests benchmarks examples tools

bench: $(STAMP)
	$(BIN)/fwavsim bench

clean-cache:
	find src -name '*.nbi' -delete -o -name '*.nbc' -delete

clean: clean-cache
	rm -rf $(VENV) runs .pytest_cache .ruff_cache $(FOXGLOVE_READER)/node_modules
