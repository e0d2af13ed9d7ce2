"""Model size limits and URDF-path refusals of the model loader (issue 11 items 4 and 9).

Memory of a model grows with the cube of its joint count: every ``pinocchio.Data`` holds four
nv×nv×nv tensors of second-order RNEA derivatives (32·nv³ bytes; 864 MiB at nv = 300). The
loader refuses more than ``MAX_JOINTS`` movable joints, and URDF texts longer than
``MAX_URDF_BYTES``, before Pinocchio (or, for the size, the XML parser) sees them. The RSS per
joint count is measured by ``bench/model_size.py``, not here: these tests check behaviour (which
error, raised before which stage), not time or memory.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import (
    MAX_JOINTS,
    MAX_LINK_DEPTH,
    MAX_URDF_BYTES,
    ModelLoadError,
    example_robot_data_dir,
    load_model,
)

TIAGO_DUAL = "tiago_description/robots/tiago_dual.urdf"


def long_chain(joints: int) -> str:
    rng = np.random.default_rng(joints)
    return uf.serial_chain(rng, ("revolute",) * joints, fixed_joints=False)


def test_the_largest_real_robot_is_within_the_limit():
    """TIAGo dual (101 movable joints) is the largest robot of example-robot-data."""
    loaded = load_model(urdf_path=example_robot_data_dir() / TIAGO_DUAL)
    assert loaded.model.nv == 101 <= MAX_JOINTS


def test_a_chain_at_the_limit_loads():
    loaded = load_model(urdf_xml=long_chain(MAX_JOINTS))
    assert loaded.model.nv == MAX_JOINTS


def test_too_many_joints_are_refused_before_pinocchio_parses_the_urdf():
    """The chain also lacks a robot name, which Pinocchio refuses: our limit must come first."""
    urdf = long_chain(MAX_JOINTS + 1).replace('<robot name="random_chain">', "<robot>")
    with pytest.raises(ModelLoadError, match=rf"{MAX_JOINTS + 1} movable joints.*{MAX_JOINTS}"):
        load_model(urdf_xml=urdf)


def deep_fixed_chain(depth: int) -> str:
    """One revolute joint, then a chain of fixed links: ``depth`` links below the root."""
    inertia = ('<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
               'iyz="0" izz="0.01"/></inertial>')
    parts = ['<robot name="deep">', '<link name="base"/>', f'<link name="l1">{inertia}</link>',
             '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
             '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/>'
             '</joint>']
    for index in range(2, depth + 1):
        parts.append(f'<link name="l{index}"/><joint name="x{index}" type="fixed">'
                     f'<parent link="l{index - 1}"/><child link="l{index}"/></joint>')
    return "\n".join(parts + ["</robot>"])


def test_a_chain_at_the_depth_limit_loads():
    loaded = load_model(urdf_xml=deep_fixed_chain(MAX_LINK_DEPTH))
    assert loaded.model.nv == 1 and loaded.model.nframes > MAX_LINK_DEPTH


def test_a_too_deep_urdf_is_refused_before_pinocchio_parses_it():
    """5000 fixed links deep (520 KiB, one movable joint): Pinocchio's parser crashed on it.

    In a process of its own: before the limit this killed the interpreter with SIGSEGV.
    """
    script = ("import sys\n"
              "from test_model_size import deep_fixed_chain\n"
              "from robot_dynamics_ros.core.model_loading import ModelLoadError, load_model\n"
              "try:\n"
              "    load_model(urdf_xml=deep_fixed_chain(5000))\n"
              "except ModelLoadError as error:\n"
              "    print(error)\n"
              "    sys.exit(0)\n"
              "sys.exit(3)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=120, cwd=os.path.dirname(__file__))
    assert result.returncode == 0, (result.returncode, result.stderr[-2000:])
    assert f"5000 links deep, more than MAX_LINK_DEPTH = {MAX_LINK_DEPTH}" in result.stdout
    with pytest.raises(ModelLoadError, match="MAX_LINK_DEPTH"):
        load_model(urdf_xml=deep_fixed_chain(MAX_LINK_DEPTH + 1))


def test_a_too_long_urdf_string_is_refused_before_xml_parsing():
    """Not even XML: a parser would say "malformed"; the size limit must answer first."""
    with pytest.raises(ModelLoadError, match="too big"):
        load_model(urdf_xml="x" * (MAX_URDF_BYTES + 1))


def test_a_too_big_urdf_file_is_refused_before_reading(tmp_path):
    path = tmp_path / "huge.urdf"
    with path.open("wb") as handle:  # a sparse file: no disk space, no reading needed
        handle.truncate(MAX_URDF_BYTES + 1)
    with pytest.raises(ModelLoadError, match="too big") as error:
        load_model(urdf_path=path)
    assert str(path) in str(error.value)


def test_a_directory_is_reported_as_a_directory(tmp_path):
    with pytest.raises(ModelLoadError, match="is a directory") as error:
        load_model(urdf_path=tmp_path)
    assert "not found" not in str(error.value)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_a_device_is_reported_as_not_a_regular_file():
    with pytest.raises(ModelLoadError, match="not a regular file") as error:
        load_model(urdf_path="/dev/zero")
    assert "not found" not in str(error.value)


def test_a_missing_file_is_still_reported_as_not_found(tmp_path):
    with pytest.raises(ModelLoadError, match="not found"):
        load_model(urdf_path=tmp_path / "missing.urdf")


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_single_states_after_a_batch_match_the_batch(robot):
    """Single-state calls share the batch pool's first Data (one Data less, 32·nv³ bytes)."""
    dynamics = RobotDynamics(load_model(robot=robot))
    rng = np.random.default_rng(3)
    q, v, tau = (rng.uniform(-1.0, 1.0, (5, dynamics.dof)) for _ in range(3))
    before = [dynamics.forward_dynamics(*state) for state in zip(q, v, tau, strict=True)]
    for threads in (1, 2, 1):
        batch = dynamics.forward_dynamics_batch(q, v, tau, threads)
        torques = dynamics.inverse_dynamics_batch(q, v, batch, threads)
        after = [dynamics.forward_dynamics(*state) for state in zip(q, v, tau, strict=True)]
        np.testing.assert_allclose(batch, before, rtol=0, atol=1e-9)
        np.testing.assert_allclose(after, before, rtol=0, atol=1e-12)
        np.testing.assert_allclose(torques, tau, rtol=0, atol=1e-9)
