# robot_dynamics_ros developer entry points (pip/venv path). See README for colcon.
#
#   make venv    create .venv and install the pinned deps + this package (editable)
#   make test    ruff + pytest on TEST_JOBS=2 workers (PYTEST_ARGS='-m "not colcon"' skips colcon)
#   make demo    scripts/demo.sh $(ROBOT)  (closed-loop demo, default robot panda; out/demo.png)
#   make bench   bench/run_bench.py $(BENCH_ARGS)  (results in out/bench)
#   make demo-docs / bench-record   the same, writing the tracked docs/demo.png / bench/results
#   make sample-recording   out/sample_calib: a sample rosbag2 for `robot-dynamics identify`
#   make ros2-cli  the real ros2 / ros2 launch into $(VENV) from ../shared/tools (once)
#   make soak    scripts/soak.py --duration $(DURATION)
#   make calibrate-demo  true robot in sim_node -> excitation -> rosbag2 -> identify --model full
#   make lint    ruff only
#   make mutate  scripts/mutate.py: each listed mutant must make its tests fail
#   make clean   build/test leftovers (keeps .venv);  make distclean also removes .venv

# Every process started from here that may initialise rclpy keeps DDS discovery on this
# machine: ':=' overrides whatever the calling shell had; ROS_DOMAIN_ID can be overridden
# (make demo ROS_DOMAIN_ID=12, or from the environment).
# ROS_DOMAIN_ID is the domain of demo, soak and your own tools. `make test` needs it set (the
# suite refuses to run otherwise) but does NOT run on it: test/conftest.py locks a free id of
# its own per run (ROS_TEST_DOMAIN_POOL, default 30-101, never this one), so concurrent runs
# and anything publishing on this domain cannot meet the tests. ROS_TEST_DOMAIN_ID=<n> pins it
# (then TEST_JOBS defaults to 1: one domain, one worker).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 77
export PYTHONUNBUFFERED := 1

PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV ?= .venv
BIN := $(abspath $(VENV))/bin
# The console scripts (robot-dynamics, dynamics_node, ...) are in $(BIN): put it first.
export PATH := $(BIN):$(PATH)
STAMP := $(VENV)/.robot_dynamics_ros.stamp
# The venv is also an ament prefix holding this package (index entry, share/, lib/<pkg>/*),
# so `ros2 run robot_dynamics_ros ...` and `ros2 launch robot_dynamics_ros ...` work on the pip
# path with AMENT_PREFIX_PATH=$(VENV) (exported here; README "Install").
AMENT_MARKER := $(VENV)/share/ament_index/resource_index/packages/robot_dynamics_ros
export AMENT_PREFIX_PATH := $(abspath $(VENV))$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
EXECUTABLES := robot-dynamics dynamics_node sim_node lifecycle_dynamics_node

PYTEST_ARGS ?=
# pytest-xdist workers for make test (each locks a ROS domain id of its own; test files are
# kept whole on one worker). TEST_JOBS=1 runs serially, in one process.
# A domain pinned with ROS_TEST_DOMAIN_ID is one domain for the run: one worker.
TEST_JOBS ?= $(if $(ROS_TEST_DOMAIN_ID),1,2)
# A failed test is run once more before it fails the run (ROS 2's own CI does the same with
# colcon's --retest-until-pass): the ROS tests time real processes over DDS on 2 shared cores.
# Every rerun is listed in the summary ("R" and "rerun"), with the traceback of the attempt
# that failed; TEST_RERUNS=0 turns reruns off.
TEST_RERUNS ?= 1
MUTATE_ARGS ?=
BENCH_ARGS ?=
DURATION ?= 30
# make demo ROBOT=ur5 runs the demo on another example-robot-data robot (default: panda).
ROBOT ?=

.PHONY: all venv test lint mutate demo demo-docs bench bench-record sample-recording ros2-cli soak \
	calibrate-demo clean distclean
.DELETE_ON_ERROR:

all: test

venv: $(STAMP) $(AMENT_MARKER)

# Reinstall only when the inputs of the install change.
#
# How the console scripts reach $(BIN): `pip install -e . --use-pep517` builds a PEP 660
# editable wheel (in an isolated build env with a current setuptools) and pip itself
# writes the wrappers for the wheel's entry points into the venv's bin/. setup.cfg's
# `[develop] script_dir` / `[install] install_scripts` (= $base/lib/robot_dynamics_ros,
# the ROS layout `ros2 run` and colcon need) are only read by `setup.py develop|install`,
# which colcon runs. Without --use-pep517 a pip that finds setuptools+wheel in the venv
# may fall back to legacy `setup.py develop`, which honours script_dir and would hide
# the scripts in $(VENV)/lib/robot_dynamics_ros; the `test -x` below catches that.
$(STAMP): requirements.txt requirements-dev.txt constraints.txt setup.py setup.cfg
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -c constraints.txt -r requirements-dev.txt
	$(BIN)/python -m pip install --no-deps --use-pep517 -e .
	test -x $(BIN)/robot-dynamics && test -x $(BIN)/dynamics_node
	touch $@

# Symlinks into the source tree (the package is installed editable): edits show at once.
# File by file: `ros2 launch PKG FILE` searches share/PKG with os.walk, which does not enter
# symlinked folders.
SHARE := $(VENV)/share/robot_dynamics_ros
$(AMENT_MARKER): $(STAMP) setup.py $(wildcard launch/*.launch.py config/*.yaml)
	rm -rf $(SHARE) && mkdir -p $(VENV)/lib/robot_dynamics_ros $(SHARE)/config $(SHARE)/launch $(dir $@)
	for exe in $(EXECUTABLES); do ln -sfn ../../bin/$$exe $(VENV)/lib/robot_dynamics_ros/$$exe; done
	ln -sfn $(CURDIR)/package.xml $(SHARE)/package.xml
	for file in config/*.yaml launch/*.launch.py; do ln -sfn $(CURDIR)/$$file $(SHARE)/$$file; done
	touch $@

# Lint problems do not hide test results: both run, either failing fails the target.
test: venv
	@status=0; \
	$(BIN)/ruff check . || status=1; \
	$(BIN)/python -m pytest $(if $(filter-out 0 1,$(TEST_JOBS)),-n $(TEST_JOBS) --dist loadfile) \
	  $(if $(filter-out 0,$(TEST_RERUNS)),--reruns $(TEST_RERUNS) --reruns-delay 2 --rerun-show-tracebacks -raR) \
	  $(PYTEST_ARGS) || status=$$?; \
	exit $$status

lint: venv
	$(BIN)/ruff check .

# Each mutant of scripts/mutate.py runs its tests in a temporary copy (own domain id each).
mutate: venv
	$(BIN)/python scripts/mutate.py $(MUTATE_ARGS)

# Generated files go to out/ (ignored); only the explicit *-docs / *-record targets rewrite
# tracked files.
demo: venv
	bash scripts/demo.sh $(ROBOT)

demo-docs: venv
	bash scripts/demo.sh panda --plot docs/demo.png

bench: venv
	$(BIN)/python bench/run_bench.py --output out/bench $(BENCH_ARGS)

bench-record: venv
	$(BIN)/python bench/run_bench.py --output bench/results $(BENCH_ARGS)

# The real ros2 CLI and ros2 launch (Jazzy sources in ../shared/vendor) into the venv, once:
# the tests that run the documented ros2 commands use it (or a ros2 on PATH; else they skip).
# The tools pip-install a dozen source packages; each built in an isolated build env of its
# own costs a setuptools install, so they are built with the venv's setuptools and wheel
# instead (PIP_NO_BUILD_ISOLATION=0 means --no-build-isolation): 133 s -> 88 s on 2 cores.
SHARED_TOOLS ?= $(abspath ..)/shared/tools
ros2-cli: venv
	@if [ -x $(BIN)/ros2 ] && $(BIN)/ros2 launch --help >/dev/null 2>&1; then \
	  echo "ros2-cli: $(BIN)/ros2 already has launch"; \
	elif [ -f $(SHARED_TOOLS)/install-ros2-launch ]; then \
	  $(BIN)/python -m pip install -q -c constraints.txt "setuptools>=61,<80" wheel \
	  && PIP_NO_BUILD_ISOLATION=0 bash $(SHARED_TOOLS)/install-ros2-launch $(VENV); \
	else echo "ros2-cli: no $(SHARED_TOOLS)/install-ros2-launch: use the ros2 of a ROS 2 Jazzy" \
	  "install (source /opt/ros/jazzy/setup.bash), or give the tools: make ros2-cli" \
	  "SHARED_TOOLS=<dir>" >&2; exit 2; fi

sample-recording: venv
	$(BIN)/python scripts/sample_recording.py out/sample_calib

soak: venv
	$(BIN)/python scripts/soak.py --duration $(DURATION)

# ROBOT=ur5 (default), panda (fingers locked), kinova, xarm7; outputs in out/calibration_demo/.
calibrate-demo: venv
	$(BIN)/python -m robot_dynamics_ros.tools.calibration_demo $(or $(ROBOT),ur5) -o out/calibration_demo

clean:
	rm -rf build install log out .pytest_cache .ruff_cache .hypothesis *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
