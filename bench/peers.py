"""Compute cost per call of rigid-body dynamics libraries on the same URDFs (figure 5).

Gravity torques ``g(q)`` and inverse dynamics ``τ(q, q̇, q̈)`` of UR5 and Panda (example-robot-data
URDFs with visual and collision elements removed, so that no library has to find meshes; the
inertial data, joints and limits are untouched), called from Python the way a node would call
them, one configuration per call. Each figure is the best of 5 repeats of the mean over a
batch of calls, µs per call. A library that does not import or cannot load the URDF is reported
as not available, with the reason.

Run: ``python bench/peers.py --json --urdf ur5=/path/ur5.urdf --urdf panda=/path/panda.urdf``
(``bench/run_bench.py`` does this in ``.venv-bench-peers`` for the libraries that are not in
the main venv).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree

import numpy as np

PEERS = ("pinocchio", "pybullet", "mujoco", "idyntree", "roboticstoolbox")
REPEATS = 5


def stripped_urdfs(directory: Path) -> dict[str, Path]:
    """Write mesh-free copies of the UR5 and Panda URDFs to ``directory`` (needs the main venv)."""
    from robot_dynamics_ros.core.model_loading import load_model

    paths = {}
    for robot in ("ur5", "panda"):
        root = ElementTree.fromstring(load_model(robot=robot).urdf_xml)
        for link in root.iter("link"):
            for tag in ("visual", "collision"):
                for element in link.findall(tag):
                    link.remove(element)
        paths[robot] = directory / f"{robot}.urdf"
        paths[robot].write_text(ElementTree.tostring(root, encoding="unicode"))
    return paths


def per_call_us(function, calls: int) -> float:
    """Best-of-``REPEATS`` mean time of ``function()``, µs."""
    function()
    best = float("inf")
    for _ in range(REPEATS):
        started = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - started) / calls)
    return best * 1e6


def states(dof: int, seed: int = 3):
    """A reproducible (q, q̇, q̈) for ``dof`` joints (rad, rad/s, rad/s²)."""
    generator = np.random.default_rng(seed)
    return (generator.uniform(-1, 1, dof), generator.uniform(-1, 1, dof),
            generator.uniform(-1, 1, dof))


def pinocchio_peer(path: Path, calls: int) -> dict:
    """Pinocchio ``computeGeneralizedGravity`` and ``rnea``."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    q, v, a = states(model.nv)
    return {"dof": model.nv,
            "gravity_us": per_call_us(lambda: pin.computeGeneralizedGravity(model, data, q),
                                      calls),
            "inverse_dynamics_us": per_call_us(lambda: pin.rnea(model, data, q, v, a), calls)}


def pybullet_peer(path: Path, calls: int) -> dict:
    """PyBullet ``calculateInverseDynamics`` (DIRECT, fixed base), lists in and out."""
    import pybullet

    client = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        movable = [j for j in range(pybullet.getNumJoints(body, physicsClientId=client))
                   if pybullet.getJointInfo(body, j, physicsClientId=client)[2]
                   != pybullet.JOINT_FIXED]
        q, v, a = (x.tolist() for x in states(len(movable)))
        zeros = [0.0] * len(movable)
        return {"dof": len(movable),
                "gravity_us": per_call_us(lambda: pybullet.calculateInverseDynamics(
                    body, q, zeros, zeros, physicsClientId=client), calls),
                "inverse_dynamics_us": per_call_us(lambda: pybullet.calculateInverseDynamics(
                    body, q, v, a, physicsClientId=client), calls)}
    finally:
        pybullet.disconnect(client)


def mujoco_peer(path: Path, calls: int) -> dict:
    """MuJoCo ``mj_inverse`` (qfrc_inverse) on the URDF compiled by MuJoCo's URDF importer.

    A ``<mujoco><compiler .../></mujoco>`` element keeps every body (``fusestatic`` off) and the
    URDF's inertias (``balanceinertia`` off). MuJoCo's joint damping/armature are 0 as in the
    URDF-less defaults; ``mj_inverse`` also runs the position and velocity stages each call.
    """
    import mujoco

    text = path.read_text()
    text = re.sub(r"<robot([^>]*)>", r'<robot\1><mujoco><compiler fusestatic="false" '
                  r'discardvisual="true" balanceinertia="false"/></mujoco>', text, count=1)
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    q, v, a = states(model.nv)

    def gravity():
        data.qpos[:] = q
        data.qvel[:] = 0.0
        data.qacc[:] = 0.0
        mujoco.mj_inverse(model, data)
        return data.qfrc_inverse.copy()

    def inverse():
        data.qpos[:] = q
        data.qvel[:] = v
        data.qacc[:] = a
        mujoco.mj_inverse(model, data)
        return data.qfrc_inverse.copy()

    return {"dof": model.nv, "gravity_us": per_call_us(gravity, calls),
            "inverse_dynamics_us": per_call_us(inverse, calls)}


def idyntree_peer(path: Path, calls: int) -> dict:
    """Time iDynTree ``KinDynComputations`` (fixed base: identity pose, zero base twist)."""
    import idyntree.bindings as idt

    loader = idt.ModelLoader()
    if not loader.loadModelFromFile(str(path)):
        raise RuntimeError("ModelLoader could not load the URDF")
    kin_dyn = idt.KinDynComputations()
    kin_dyn.loadRobotModel(loader.model())
    dof = kin_dyn.getNrOfDegreesOfFreedom()
    q, v, a = states(dof)
    gravity_vector = np.array([0.0, 0.0, -9.81])
    base = np.eye(4)
    zero6 = np.zeros(6)
    torques = idt.FreeFloatingGeneralizedTorques(kin_dyn.model())
    external = idt.LinkWrenches(kin_dyn.model())
    external.zero()
    base_acceleration = idt.Vector6()
    joint_accelerations = idt.VectorDynSize.FromPython(a)

    def gravity():
        kin_dyn.setRobotState(base, q, zero6, np.zeros(dof), gravity_vector)
        kin_dyn.generalizedGravityForces(torques)
        return torques.jointTorques().toNumPy()

    def inverse():
        kin_dyn.setRobotState(base, q, zero6, v, gravity_vector)
        kin_dyn.inverseDynamics(base_acceleration, joint_accelerations, external, torques)
        return torques.jointTorques().toNumPy()

    return {"dof": dof, "gravity_us": per_call_us(gravity, calls),
            "inverse_dynamics_us": per_call_us(inverse, calls),
            "note_extra": "floating-base API: base forces computed too"}


def roboticstoolbox_peer(path: Path, calls: int) -> dict:
    """Robotics Toolbox for Python ``Robot.URDF``: ``gravload`` and ``rne``."""
    import roboticstoolbox as rtb

    robot = rtb.Robot.URDF(str(path))
    q, v, a = states(robot.n)
    calls = max(10, calls // 200)
    return {"dof": robot.n, "gravity_us": per_call_us(lambda: robot.gravload(q), calls),
            "inverse_dynamics_us": per_call_us(lambda: robot.rne(q, v, a), calls)}


MEASURES = {"pinocchio": (pinocchio_peer, "pinocchio", "pin"),
            "pybullet": (pybullet_peer, "pybullet", "pybullet"),
            "mujoco": (mujoco_peer, "mujoco", "mujoco"),
            "idyntree": (idyntree_peer, "idyntree", "idyntree"),
            "roboticstoolbox": (roboticstoolbox_peer, "roboticstoolbox",
                                "roboticstoolbox-python")}


def _version(distribution: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "?"


def measure_all(urdfs: dict[str, Path], calls: int = 2000) -> dict:
    """Every peer that imports here, on every URDF; the others with the reason."""
    results = {}
    for name in PEERS:
        function, module, distribution = MEASURES[name]
        try:
            __import__(module)
        except Exception as error:  # noqa: BLE001 - any import failure means "not available"
            results[name] = {"available": False,
                             "reason": f"import {module}: {type(error).__name__}: {error}"}
            continue
        entry = {"available": True, "version": _version(distribution)}
        for robot, path in urdfs.items():
            try:
                measured = function(Path(path), calls)
            except Exception as error:  # noqa: BLE001 - a peer failing to load is reported
                entry[robot] = {"error": f"{type(error).__name__}: {error}"[:200]}
                continue
            note = measured.pop("note_extra", None)
            if note:
                entry["note"] = note
            entry[robot] = measured
        if all("error" in entry[robot] for robot in urdfs):
            entry = {"available": False, "reason": "; ".join(
                f"{robot}: {entry[robot]['error']}" for robot in urdfs)}
        results[name] = entry
    return results


def install(venv: Path, requirements: Path) -> None:
    """Create ``venv`` and pip-install each requirement on its own (failures only reported)."""
    if not (venv / "bin" / "python").exists():
        base = shutil.which("python3.11") or shutil.which("python3") or sys.executable
        subprocess.run([base, "-m", "venv", str(venv)], check=True)
    python = str(venv / "bin" / "python")
    subprocess.run([python, "-m", "pip", "install", "-q", "numpy"], check=False)
    for line in requirements.read_text().splitlines():
        requirement = line.split("#", 1)[0].strip()
        if requirement:
            completed = subprocess.run([python, "-m", "pip", "install", "-q", requirement],
                                       capture_output=True, text=True)
            status = "ok" if completed.returncode == 0 else "FAILED: " + completed.stderr[-300:]
            print(f"[bench] install {requirement}: {status}", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Measure the peers importable by this interpreter on the given URDFs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--urdf", action="append", required=True, metavar="ROBOT=PATH")
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    options = parser.parse_args(argv)
    urdfs = dict(item.split("=", 1) for item in options.urdf)
    results = measure_all(urdfs, options.calls)
    print(json.dumps(results, indent=1) if options.json else results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
