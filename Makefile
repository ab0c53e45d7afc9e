# One entry point for developers and CI. `make install` builds and installs the package
# (Rust extension + `fresh`, `fresh-events` scripts); `make test` runs the whole suite.

PYTHON ?= python3

.PHONY: install test test-rust test-python lint fuzz bench

install:
	$(PYTHON) -m pip install ".[test]"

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

bench:
	cargo bench -p fresh-benches
	$(PYTHON) benches/compare_events.py
