#!/usr/bin/env bash
# The control-stack demo: simulator + dynamics node on one URDF (default: the Panda, fingers
# locked), gravity hold -> fall -> inverse-dynamics tracking. Prints a per-phase summary with
# PASS/FAIL and writes out/demo.png (docs/demo.png only via `make demo-docs`). Usage: scripts/demo.sh [robot] [demo options]
# (python -m robot_dynamics_ros.tools.demo --help). Run via `make demo`, or directly: uses
# .venv/bin when it exists. Everything it starts stops by itself.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv_bin="${VENV:-$repo/.venv}/bin"
[ -d "$venv_bin" ] && export PATH="$venv_bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-77}"
export PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}"

cd "$repo"
exec python -m robot_dynamics_ros.tools.demo "$@"
