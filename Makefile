# One entry point for developers and CI. `make install` builds and installs the package
# (Rust extension + `fresh`, `fresh-events` scripts); `make wheel` builds the release
# wheel; `make test` runs the whole suite.

PYTHON ?= python3

.PHONY: install wheel test test-rust test-python lint fuzz bench loom

install:
	$(PYTHON) -m pip install ".[test]"

# The release wheel in dist/ (abi3, manylinux2014, checked by auditwheel): installs with
# `pip install dist/fresh-*.whl`, no Rust toolchain needed. Needs maturin, ziglang and
# auditwheel (pip install maturin ziglang auditwheel).
wheel:
	PYTHON=$(PYTHON) bash scripts/build_wheel.sh dist

test: test-rust test-python

test-rust:
	cargo test --workspace --exclude fresh-py

test-python:
	$(PYTHON) -m pytest

lint:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(PYTHON) -m ruff check python tests benches
	$(PYTHON) -m ruff format --check python tests benches

fuzz:
	bash .ci/fuzz.sh

# Model checks of the capture ring and RGB slot under every interleaving with at most two
# preemptions (loom's bound, which keeps the checks to seconds). Its own target folder:
# the loom cfg rebuilds the crate and its dependencies (about 4 minutes on 2 cores).
loom:
	CARGO_TARGET_DIR=target/loom RUSTFLAGS="--cfg loom" LOOM_MAX_PREEMPTIONS=2 \
		timeout 900 cargo test --release -p fresh-events --lib capture::

bench:
	cargo bench -p fresh-benches
	$(PYTHON) benches/compare_events.py
