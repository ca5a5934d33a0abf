# carpool: build, test and demo entry points.
#   make demo   build everything, train an agent briefly on the hard task and show the benchmark (out/demo/)
#   make test       cargo tests (release) + the C API's programs + every Python test (what CI runs)
#   make c-examples the C API's static library, its C/C++ examples, test program and bench (target/c/)
#   make test-fast  the same without the tests marked slow (the Ray/RLlib cluster tests)
#   make train  train PPO (randomized vehicles) and compare it with the baseline controllers
#   make benchmark    the classical controllers and the zero policy on every split of the hard task
#   make robust       the robust-agent recipe: a DAgger student of the MPC with observation history, 3 seeds (~5-20 min)
#   make leaderboard  train every learned agent with 3 seeds (PPO with and without randomization, PPO with history and a
#                     privileged critic, the robust recipe), benchmark everything with 95 % intervals, write docs/leaderboard.md
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := build

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

export PIP_DISABLE_PIP_VERSION_CHECK := 1

# The extension builds in target/ with the tests and the CLI: carpool-py has no Rust
# tests (`test = false`), so `cargo test` never builds pyo3 and maturin's pyo3 settings
# never invalidate the test build. Its feature set still differs from the Rust build's
# (pyo3's macros turn on syn's extra-traits and visit-mut, numpy num-traits' i128), so on
# a fresh clone maturin recompiles the proc macros and everything above them, the
# carpool crates included: 6 m 20 s of its own, overlapping the Rust build, in the
# clean-clone run of 2026-12-24 (docs/development.md, "Build, test, and what they cost").
PY_TARGET_DIR := target

# Keep BLAS/OpenMP single-threaded in tests; the 2-core CI box is shared with
# the Rust rayon pool.
TEST_ENV := OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1

.PHONY: venv puffer build build-rust build-cli build-py build-tests c-examples header-check test test-fast demo train benchmark robust leaderboard bench fmt lint lint-py clean distclean

venv: $(STAMP)
.venv: $(STAMP)

$(STAMP): requirements-dev.txt pyproject.toml scripts/install_pufferlib.sh
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip
	$(VPY) -m pip install -r requirements-dev.txt
	bash scripts/install_pufferlib.sh $(VPY)
	touch $@

# PufferLib 3.0.0 for carpool.puffer (part of the venv above; this target re-runs just it):
# its PyPI sdist cannot be a requirement (see the script), so the script fetches it with pip,
# fixes its setup.py and builds it against the venv's torch (~2 min on 2 cores; once).
puffer:
	test -x $(VPY) || $(MAKE) $(STAMP)
	bash scripts/install_pufferlib.sh $(VPY)

# Every Rust artifact but the extension in ONE cargo invocation, so that one feature
# resolution serves them all: the tests and the binaries they run (the `carpool` CLI,
# carpool-shm-tool), and the C API's static library (target/release/libcarpool_capi.a).
# A `cargo build -p X` of one of them resolves features for X's dependencies alone and
# compiles iceoryx2's tree (and serde, libc, ...) once more: measured 3.9 min on a fresh
# clone for `-p carpool-capi`. `cargo test` afterwards finds everything fresh.
CARGO_RUST := cargo build --workspace --exclude carpool-py --release --lib --bins --tests
build-rust:
	+$(CARGO_RUST)

# The CLI (target/release/carpool) and the Rust tests, compiled: both are build-rust.
build-cli build-tests: build-rust

# The CLI and the extension under make's jobserver (the `+` passes it on to cargo and
# maturin's cargo). Only the extension needs the venv, so on a fresh machine the Rust
# build runs while pip downloads and installs it (mostly waiting on the network and the
# disk): three jobs on two cores, so that cargo has two while pip holds one. The two
# cargo builds share target/ and take turns (cargo locks it); the extension's shares
# what its feature set has in common with the Rust build's (see PY_TARGET_DIR).
build:
	+$(MAKE) -j3 build-rust build-py

# `maturin develop` installs carpool into the venv (editable: python/ is on
# the path, the compiled _core lands in python/carpool/).
build-py: $(STAMP)
	+VIRTUAL_ENV=$(CURDIR)/$(VENV) CARGO_TARGET_DIR=$(PY_TARGET_DIR) \
		$(VENV)/bin/maturin develop --release

# Release: the physics tests are heavy. The Rust build (build-rust: tests, CLI, C library)
# runs while pip installs the venv; the extension and the C programs then build on top.
# Rust first, then Python; either failing fails the target.
test:
	+$(MAKE) -j3 build-py c-examples
	cargo test --workspace --release
	$(TEST_ENV) $(VPY) -m pytest -q tests

# For the edit-test loop: skips the tests marked `slow` in pyproject.toml (each takes
# tens of seconds: Ray clusters, RLlib); `make test` still runs them.
test-fast:
	+$(MAKE) -j3 build-py c-examples
	cargo test --workspace --release
	$(TEST_ENV) $(VPY) -m pytest -q -m "not slow" tests

# The C API (crates/carpool-capi, include/carpool.h; docs/c-api.md): its header's check,
# its static library, and against it, with the system's cc and c++, the examples
# (target/c/lane_keeping, target/c/lane_keeping_cpp), the bad-input test program
# (target/c/bad_inputs, run by tests/capi/test_capi.py) and the latency bench
# (target/c/shm_bench, benches/c/shm_bench.c). The link libraries are what `cargo rustc -p carpool-capi --release
# --crate-type staticlib -- --print native-static-libs` prints. -ffp-contract=off: no FMA,
# so float32 steering laws give the bits of numpy's. The library comes from build-rust.
CAPI_LIB    := target/release/libcarpool_capi.a
CAPI_LIBS   := -lgcc_s -lutil -lrt -lpthread -lm -ldl
CAPI_CFLAGS := -O2 -Wall -Wextra -ffp-contract=off -Iinclude
# The system's cc and c++ unless CC/CXX are given (make's own default for CXX is g++).
ifeq ($(origin CXX),default)
CXX := c++
endif
C_PROGRAMS := target/c/lane_keeping target/c/lane_keeping_cpp target/c/bad_inputs target/c/shm_bench

# First the check that include/carpool.h is current (cbindgen, in a workspace of its own:
# crates/carpool-capi/header-check/Cargo.toml says why).
c-examples: build-rust header-check
	+$(MAKE) $(C_PROGRAMS)

# The committed include/carpool.h is what cbindgen makes of the crate (a workspace of its
# own, in a target dir of its own, so that it builds beside the main build).
header-check:
	+cargo test --release --locked --manifest-path crates/carpool-capi/header-check/Cargo.toml \
		--target-dir target/header-check

target/c/lane_keeping: examples/c/lane_keeping.c include/carpool.h $(CAPI_LIB)
	mkdir -p $(@D)
	$(CC) -std=c11 $(CAPI_CFLAGS) $< $(CAPI_LIB) $(CAPI_LIBS) -o $@

target/c/lane_keeping_cpp: examples/cpp/lane_keeping.cpp include/carpool.hpp include/carpool.h $(CAPI_LIB)
	mkdir -p $(@D)
	$(CXX) -std=c++20 $(CAPI_CFLAGS) $< $(CAPI_LIB) $(CAPI_LIBS) -o $@

target/c/bad_inputs: tests/capi/bad_inputs.c include/carpool.h $(CAPI_LIB)
	mkdir -p $(@D)
	$(CC) -std=c11 $(CAPI_CFLAGS) $< $(CAPI_LIB) $(CAPI_LIBS) -o $@

target/c/shm_bench: benches/c/shm_bench.c include/carpool.h $(CAPI_LIB)
	mkdir -p $(@D)
	$(CC) -std=c11 $(CAPI_CFLAGS) $< $(CAPI_LIB) $(CAPI_LIBS) -o $@

# `build` makes the venv (build-py needs it) while the Rust build runs: on a fresh machine
# pip's downloads overlap the compile instead of preceding it.
demo: build
	$(TEST_ENV) $(VPY) python/examples/demo.py

# PPO on carpool/LaneKeeping-v0 (randomized); pass options with TRAIN_ARGS, e.g.
#   make train TRAIN_ARGS="--no-randomize --minutes 7 --out out/train_ppo/nominal"
TRAIN_ARGS ?=
train: $(STAMP) build-py
	$(TEST_ENV) $(VPY) python/examples/train_ppo.py $(TRAIN_ARGS)

# Pass options with BENCHMARK_ARGS, e.g. BENCHMARK_ARGS="--tasks carpool/LaneKeeping-v0 --episodes 64".
BENCHMARK_ARGS ?=
benchmark: $(STAMP) build-py
	$(TEST_ENV) $(VPY) -m carpool.benchmark $(BENCHMARK_ARGS)

# The robust-agent recipe (docs/tasks.md, "A learned agent at the limit"): distils the MPC
# into a policy network on the hard task's train split only, selects on its validation
# split, then scores every split; pass options with ROBUST_ARGS, e.g. ROBUST_ARGS="--seeds 0 1 2 3 4".
ROBUST_ARGS ?=
robust: $(STAMP) build-py
	$(TEST_ENV) $(VPY) python/examples/distill_mpc.py $(ROBUST_ARGS)

# Reuses the agents' seeds found in out/ (out/distill: `make robust`), trains the missing ones.
LEADERBOARD_ARGS ?=
leaderboard: $(STAMP) build-py
	$(TEST_ENV) $(VPY) python/examples/leaderboard.py $(LEADERBOARD_ARGS)

bench: build
	cargo bench --workspace

fmt:
	cargo fmt --all

# Python: ruff (rules in pyproject.toml [tool.ruff]) and mypy --strict on
# python/carpool ([tool.mypy]); both come with requirements-dev.txt.
lint: lint-py
	cargo clippy --workspace --all-targets -- -D warnings

lint-py: $(STAMP)
	$(VPY) -m ruff check python/carpool
	$(VPY) -m mypy

clean:
	cargo clean
	rm -rf target-py .pytest_cache  # target-py: where older checkouts built the extension
	rm -f python/carpool/_core*.so python/carpool/_core*.pyd
	find python tests -name __pycache__ -type d -prune -exec rm -rf {} + 2>/dev/null || true

distclean: clean
	rm -rf $(VENV)
