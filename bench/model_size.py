"""Memory of a loaded model against its joint count (issue 11 item 4); a report, not a test.

For each joint count a fresh subprocess builds a random serial chain (``test/urdf_factory``,
revolute joints with random geometry and inertia), then records its resident set size (RSS,
psutil) after each stage of what the node does with a model:

* ``import``: Python, numpy, Pinocchio and this package imported, nothing built;
* ``xml``: the URDF string exists;
* ``load_model``: :func:`robot_dynamics_ros.core.model_loading.load_model` (our XML checks,
  Pinocchio's URDF parser and ``pin.Model``);
* ``dynamics``: :class:`robot_dynamics_ros.core.dynamics.RobotDynamics` (a model copy, one
  ``pin.Data``, the :class:`JointLayout` index maps and coupling matrix);
* ``gravity``: one ``g(q)`` evaluated;
* ``batch``: one 100-point ``inverse_dynamics_batch`` and ``forward_dynamics_batch`` with
  ``--threads`` threads (default 2, the node's ``forward_dynamics.threads``), which builds the
  ``pin.ModelPool``.

Every stage also reports the size of the largest objects we hold, so what grows can be told
apart. The joint counts beyond ``MAX_JOINTS`` are measured with the limit lifted
(``--unlimited``) to show why the limit is there.

Usage::

    .venv/bin/python bench/model_size.py                # 50 100 200 300 joints
    .venv/bin/python bench/model_size.py --joints 50 100 --json out.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]

_CHILD = r"""
import gc, json, sys, time
import psutil
sys.path.insert(0, {test_dir!r})
process = psutil.Process()
rss = lambda: process.memory_info().rss / 2**20
stages = {{}}
import numpy as np
import pinocchio as pin
from robot_dynamics_ros.core import model_loading
from robot_dynamics_ros.core.dynamics import RobotDynamics
import urdf_factory
stages["import"] = rss()
joints = {joints}
if {unlimited}:
    model_loading.MAX_JOINTS = 10 ** 9
    model_loading.MAX_URDF_BYTES = 10 ** 12
rng = np.random.default_rng(joints)
xml = urdf_factory.serial_chain(rng, ("revolute",) * joints, fixed_joints=False)
stages["xml"] = rss()
started = time.perf_counter()
loaded = model_loading.load_model(urdf_xml=xml)
load_seconds = time.perf_counter() - started
stages["load_model"] = rss()
dynamics = RobotDynamics(loaded)
stages["dynamics"] = rss()
dynamics.gravity_torques(np.zeros(dynamics.dof))
stages["gravity"] = rss()
points = np.zeros((100, dynamics.dof))
dynamics.inverse_dynamics_batch(points, points, points, {threads})
dynamics.forward_dynamics_batch(points, points, points, {threads})
stages["batch"] = rss()
gc.collect()
held = {{
    "urdf_bytes": len(xml.encode()),
    "coupling_bytes": dynamics.layout.coupling.nbytes
    + dynamics.layout._coupling_transposed.nbytes,
}}
print(json.dumps({{"joints": joints, "rss_mb": stages, "held": held,
                  "load_seconds": load_seconds}}))
"""


def measure(joints: int, unlimited: bool, threads: int, timeout: float) -> dict:
    """Run one measurement in a fresh interpreter; return its stages (MiB) or the error."""
    code = _CHILD.format(test_dir=str(REPO / "test"), joints=joints, unlimited=unlimited,
                         threads=threads)
    try:
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                timeout=timeout, cwd=REPO, check=False)
    except subprocess.TimeoutExpired:
        return {"joints": joints, "error": f"timed out after {timeout} s"}
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["?"])[-1]
        return {"joints": joints, "error": last}
    return json.loads(result.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> str:
    """Markdown table of RSS per stage (MiB)."""
    stages = ["import", "load_model", "dynamics", "gravity", "batch"]
    lines = ["| joints | " + " | ".join(stages) + " | load s | URDF KiB | coupling KiB |",
             "|---" * (len(stages) + 4) + "|"]
    for row in rows:
        if "error" in row:
            lines.append(f"| {row['joints']} | {row['error']} |")
            continue
        rss = row["rss_mb"]
        held = row["held"]
        lines.append(
            f"| {row['joints']} | " + " | ".join(f"{rss[stage]:.0f}" for stage in stages)
            + f" | {row['load_seconds']:.2f} | {held['urdf_bytes'] / 1024:.0f}"
            f" | {held['coupling_bytes'] / 1024:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Measure the joint counts given on the command line and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", type=int, nargs="+", default=[50, 100, 200, 300])
    parser.add_argument("--unlimited", action="store_true",
                        help="lift MAX_JOINTS / MAX_URDF_BYTES to measure beyond them")
    parser.add_argument("--threads", type=int, default=2, help="batch threads (ModelPool size)")
    parser.add_argument("--timeout", type=float, default=300.0, help="per joint count, s")
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    args = parser.parse_args(argv)
    rows = [measure(joints, args.unlimited, args.threads, args.timeout)
            for joints in args.joints]
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
