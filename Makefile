# camcal_ros developer tasks. The README's two commands go through scripts/camcal-setup,
# which installs system prerequisites and then runs `make demo` or `make test`.
PYTHON ?= python3
VENV   := .venv
JAZZY  := .venv-jazzy
PY     := $(VENV)/bin/python
# The ROS wheels' bootstrapper sets LD_LIBRARY_PATH itself; ament_index needs this.
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
# Two cores: more BLAS threads made scipy's solves slower and erratic (ENVIRONMENT.md).
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: venv jazzy-venv demo test test-main test-jazzy lint bench demo-data clean

venv: $(VENV)/.stamp
$(VENV)/.stamp: requirements/ros-kilted.txt requirements/test.txt setup.py scripts/build_tf2_msgs.sh
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements/ros-kilted.txt -r requirements/test.txt
	bash scripts/build_tf2_msgs.sh $(CURDIR)/$(VENV)
	$(PY) -m pip install -q --no-deps -e .
	touch $@

# ROS 2 Jazzy (the LTS): its rclpy 7.1.6 and messages from PyPI, with the older numpy/scipy/
# OpenCV Jazzy users get from Ubuntu 24.04's apt, and tf2_msgs built for it. Its own process
# environment: the Kilted venv's LD_LIBRARY_PATH or _ROS_WHEELS_BOOTSTRAP_COMPLETE (set when
# make itself runs from a Kilted-venv shell) would load Kilted libraries into it.
JAZZY_ENV := env -u LD_LIBRARY_PATH -u _ROS_WHEELS_BOOTSTRAP_COMPLETE AMENT_PREFIX_PATH=$(CURDIR)/$(JAZZY)
jazzy-venv: $(JAZZY)/.stamp
$(JAZZY)/.stamp: requirements/jazzy-core.txt requirements/ros-jazzy.txt scripts/build_tf2_msgs.sh
	$(PYTHON) -m venv $(JAZZY)
	$(JAZZY_ENV) $(JAZZY)/bin/python -m pip install -q -r requirements/jazzy-core.txt -r requirements/ros-jazzy.txt
	$(JAZZY_ENV) $(JAZZY)/bin/python -m pip install -q hypothesis==6.173.2
	$(JAZZY_ENV) bash scripts/build_tf2_msgs.sh $(CURDIR)/$(JAZZY)
	touch $@

demo: venv
	$(VENV)/bin/camcal calibrate data/demo.mcap --output camera.yaml --report report.json

# lint first: a style or type error fails in seconds, before the 10-minute suites.
test: lint test-main test-jazzy

# ROS must be there: a missing rclpy or tf2_msgs fails the node suite instead of skipping it.
test-main: venv
	CAMCAL_REQUIRE_ROS=1 $(PY) -m pytest

# Core and node tests on the Jazzy stack (packaging is Kilted's: setup.py is stack-independent).
# The core's independence of rclpy is test/test_core_purity.py's job (it blocks the imports).
test-jazzy: jazzy-venv
	$(JAZZY_ENV) CAMCAL_REQUIRE_ROS=1 PYTHONPATH=$(CURDIR) $(JAZZY)/bin/python -m pytest test --ignore=test/packaging -p no:cacheprovider

# ruff (lint + format check) and mypy over the package, as CI runs them.
lint: venv
	$(VENV)/bin/ruff check camcal_ros
	$(VENV)/bin/ruff format --check camcal_ros
	$(VENV)/bin/mypy

bench: venv
	$(PY) -m bench.run_all

demo-data: venv
	$(VENV)/bin/camcal synth --output data/demo.mcap --seed 7 --views 40

clean:
	rm -rf $(VENV) $(JAZZY) build install log
