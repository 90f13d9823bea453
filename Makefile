# The two commands a newcomer needs: `make run` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
RUN_STAMP  := $(VENV)/.installed-run
TEST_STAMP := $(VENV)/.installed-test

.PHONY: run test lint bench install system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# Reinstall when the project metadata changes: the tutor alone for `make run`, everything
# (the postgresql, report and ros extras and the test tools) for `make test`.
$(RUN_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	touch $(RUN_STAMP)

$(TEST_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(RUN_STAMP) $(TEST_STAMP)

install: $(TEST_STAMP)

## system-deps: Debian's chromium (browser tests), ROS 1 (python3-rospy, python3-rosmaster,
## python3-genpy, ros-std-msgs: the ROS 1 adapter and its tests) and time (/usr/bin/time -v, for
## the study benchmark), installed with apt-get when missing
ROS1_PACKAGES := python3-rospy python3-rosmaster python3-genpy ros-std-msgs
system-deps:
	@missing=""; command -v chromium >/dev/null 2>&1 || missing="chromium"; \
	for package in $(ROS1_PACKAGES) time; do dpkg -s $$package >/dev/null 2>&1 || missing="$$missing $$package"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	  else echo "The tests need Debian's$$missing: sudo apt-get install$$missing" >&2; exit 1; fi; fi

## run: set up .venv, solve the paper's model (cached) and start the tutor's web server on SQLite
run: $(RUN_STAMP)
	$(BIN)/atpomdp serve --params paper --db atpomdp.db --demo

## lint: ruff (rules and line length in pyproject.toml) and mypy (strict on pomdp/, domain/ and tutoring/)
lint: install
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

## test: set up .venv with the test extras, lint, and run the whole suite
test: install system-deps lint
	$(BIN)/python -m pytest

## bench: print the benchmark tables
bench: install system-deps
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache artifacts
