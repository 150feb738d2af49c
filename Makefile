# slamdoom: the two commands.
#   make run    train + evaluate the default agent (provisions everything first)
#   make test   the test suite against the real engine (provisions first)
#   make python build and install the Python package (python/) into the venv
# Everything else is a step of those two.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
export SLAMDOOM_VENV ?= $(ROOT)/.venv
# The tch crate builds against the libtorch inside the venv's torch wheel.
export LIBTORCH_USE_PYTORCH := 1
export VIRTUAL_ENV := $(SLAMDOOM_VENV)
export PATH := $(SLAMDOOM_VENV)/bin:$(PATH)
CARGO ?= cargo
BIN = $(if $(CARGO_TARGET_DIR),$(CARGO_TARGET_DIR),$(ROOT)/target)/release/slamdoom
RUN ?= runs/default

.PHONY: help setup build run test python lint bench-env clean-venv

help:
	@echo "make run    - train and evaluate the default agent; leaves $(RUN)/ (plots, GIF, eval JSON)"
	@echo "make test   - run the test suite (starts real ViZDoom engines)"
	@echo "make setup  - only provision the Python venv ($(SLAMDOOM_VENV))"
	@echo "make python - build the Python package (Gymnasium envs) and install it into the venv"

setup:
	@bash $(ROOT)/scripts/provision.sh

build: setup
	@echo "[make] building slamdoom (release)"
	$(CARGO) build --release --locked -p slamdoom

run: build
	@bash $(ROOT)/scripts/main-job.sh "$(BIN)" "$(RUN)"

test: setup
	@echo "[make] cargo fmt --check"
	$(CARGO) fmt --all -- --check
	@echo "[make] cargo clippy (warnings are errors)"
	$(CARGO) clippy --locked --workspace --all-targets -- -D warnings
	@echo "[make] cargo test (release profile: the engine tests step real games)"
	$(CARGO) test --locked --release --workspace
	@$(MAKE) --no-print-directory python
	@echo "[make] pytest python/tests (the Python package against the real engine)"
	cd / && $(SLAMDOOM_VENV)/bin/python -m pytest -q -p no:cacheprovider $(ROOT)/python/tests

python: setup
	@bash $(ROOT)/scripts/python-package.sh

bench-env: build
	$(BIN) bench env --steps 2000 --workers 2 --json
