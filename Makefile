# Main entry points (see README).  `make demo` = setup + the main job on the bundled sample.
SHELL := /bin/bash
ENV := source env.sh &&
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
PYTEST_ARGS ?=

.PHONY: setup test test-all lint demo bench clean

setup:
	./setup.sh

test: setup
	$(ENV) python -m pytest -q -m "not slow" $(PYTEST_ARGS)

test-all: setup
	$(ENV) python -m pytest -q $(PYTEST_ARGS)

lint: setup
	$(ENV) ruff check ros2_ws/src tests benchmarks tools

demo: setup
	$(ENV) ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-42} ros2 run roadside_perception bag_tool eval bags/sample \
	  --out out/demo && echo "report: out/demo/report.md"

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log out
