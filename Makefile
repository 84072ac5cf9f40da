# quadpend: `make demo` runs the paper experiment, `make test` runs every test.
# Both set the workspace up on first use (ros2_ws/bootstrap.sh) and build it (colcon).
SHELL := /bin/bash
.DEFAULT_GOAL := help
ENTER := . ros2_ws/activate.sh &&
PYTEST_ARGS ?=

.PHONY: help setup build demo test bench lint clean distclean

help: ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

setup: ## create the venv and install the pinned ROS 2 wheels and Python deps (idempotent)
	@ros2_ws/bootstrap.sh

build: setup ## colcon build quadpend_msgs, quadpend_sim and quadpend_control into ros2_ws/install
	@ros2_ws/build.sh
	@$(ENTER) python -c "from quadpend_sim.physics import kernels; kernels.compile_all()"  # JIT build only: numba cache

demo: build ## run MPC-PD and PD-PD on config/paper.yaml through the node graph, record, analyse
	@$(ENTER) quadpend demo

test: build ## run every test (pytest's summary line last)
	@$(ENTER) python -m pytest $(PYTEST_ARGS)

bench: build ## run the benchmarks and write results/bench-<time>.json
	@mkdir -p results
	@$(ENTER) quadpend bench --json results/bench-$$(date -u +%Y%m%dT%H%M%SZ).json

lint: setup ## ruff over the packages, tests, benchmarks and examples (tests/test_layout.py runs it too)
	@$(ENTER) ruff check src tests benchmarks examples

clean: ## remove colcon's build, install and log folders
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log

distclean: clean ## also remove the venv
	rm -rf ros2_ws/.venv
