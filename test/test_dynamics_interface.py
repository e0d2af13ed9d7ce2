"""The face ``RobotDynamics`` shows the layers above the core, and its one extra-torque seam.

* Model facts: ``nq``/``nv``, ``has_frame``, ``joint_limits`` (URDF limits in ``joint_names``
  order, continuous joints unbounded), ``check_joint_vector``.
* ``potential_energy`` against the lecture notes' ``P = m g x`` (Example 1) and the planar 2R
  heights (Example 3), and its gradient against ``g(q)`` (``g = ∂P/∂q``).
* The extra-torque seam: a term added in ``_extra_torques`` alone reaches inverse and forward
  dynamics, single and batched, with and without mimic joints.

Tolerances: closed forms with a few dozen flops on O(1..100) numbers: 1e-12 relative (as in
``test_lecture_examples.py``). The central-difference gradient with step h = 1e-6 has a
truncation error ~h²·|P'''| ~ 1e-11 and a rounding error ~ε·|P|/h ~ 1e-9 for |P| ≤ 1e1 J:
1e-6 absolute leaves a 1000× margin, while a wrong sign or a missing mass is O(1).
"""

import math

import numpy as np
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.example_models import planar_2r_urdf
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload

EXACT = 1e-12

#: Four joints, one of each kind, plus a mimic follower and a joint that gets locked.
LIMITS_URDF = """<?xml version="1.0"?>
<robot name="limits">
  <link name="base_link"/>
  <joint name="spin" type="continuous">
    <parent link="base_link"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit effort="12.0" velocity="3.5"/>
  </joint>
  <link name="l1"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="elbow" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.25" upper="2.5" effort="40.0" velocity="2.0"/>
  </joint>
  <link name="l2"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="slide" type="prismatic">
    <parent link="l2"/><child link="l3"/><origin xyz="0.2 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="0.3" effort="0" velocity="0.5"/>
  </joint>
  <link name="l3"><inertial><mass value="0.5"/><origin xyz="0 0 0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="follower" type="prismatic">
    <parent link="l3"/><child link="l4"/><axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="0.1" effort="5.0" velocity="0.1"/>
    <mimic joint="slide" multiplier="0.5"/>
  </joint>
  <link name="l4"><inertial><mass value="0.2"/><origin xyz="0 0 0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="wrist" type="revolute">
    <parent link="l4"/><child link="l5"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="7.0" velocity="6.0"/>
  </joint>
  <link name="l5"><inertial><mass value="0.2"/><origin xyz="0 0 0.05"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
</robot>
"""


def _close(actual, expected, rtol=EXACT):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=rtol * (1.0 + np.max(np.abs(expected))))


# ------------------------------------------------------------------ model facts


def test_joint_limits_in_joint_order_continuous_unbounded_follower_and_locked_left_out():
    dyn = RobotDynamics(load_model(urdf_xml=LIMITS_URDF, locked_joints={'wrist': 0.0}))
    assert dyn.joint_names == ('spin', 'elbow', 'slide')
    limits = dyn.joint_limits
    np.testing.assert_array_equal(limits.position_lower, [-math.inf, -1.25, 0.0])
    np.testing.assert_array_equal(limits.position_upper, [math.inf, 2.5, 0.3])
    np.testing.assert_array_equal(limits.velocity, [3.5, 2.0, 0.5])
    np.testing.assert_array_equal(limits.effort, [12.0, 40.0, math.inf])  # effort="0": none
    assert dyn.effort_limits is limits.effort
    with pytest.raises(ValueError):
        limits.effort[0] = 1.0  # read-only: a caller cannot change the model's limits


def test_configuration_and_velocity_sizes():
    dyn = RobotDynamics(load_model(urdf_xml=LIMITS_URDF))
    # continuous spin: 2 configuration slots (cos, sin); the mimic follower is a Pinocchio joint
    assert (dyn.dof, dyn.nq, dyn.nv) == (4, 6, 5)
    kinova = RobotDynamics(load_model(robot='kinova'))  # three continuous joints
    assert (kinova.dof, kinova.nq, kinova.nv) == (6, 9, 6)
    continuous = [kinova.loaded.joint_types[name] == 'continuous'
                  for name in kinova.joint_names]
    assert sum(continuous) == 3
    assert np.isinf(kinova.joint_limits.position_lower[continuous]).all()
    assert np.isinf(kinova.joint_limits.position_upper[continuous]).all()


def test_has_frame():
    dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    for name in ('base_link', 'link1', 'joint2', 'tool', 'tool_joint'):
        assert dyn.has_frame(name), name
    for name in ('', 'Tool', 'no_such_link'):
        assert not dyn.has_frame(name), name
    assert all(dyn.has_frame(name) for name in dyn.frame_names())


def test_check_joint_vector():
    dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    checked = dyn.check_joint_vector((1, 2), 'positions')
    assert checked.dtype == np.float64 and checked.tolist() == [1.0, 2.0]
    for bad in ([1.0], [1.0, 2.0, 3.0], [[1.0, 2.0]], 1.0):
        with pytest.raises(DynamicsError, match='velocities must have 2 values'):
            dyn.check_joint_vector(bad, 'velocities')


# ------------------------------------------------------------------ potential energy


@pytest.mark.parametrize('height', [-1.5, 0.0, 0.25, 2.0])
def test_potential_energy_of_the_particle_on_a_vertical_line(height):
    """Notes Example 1: P = m g x (x the height of the particle, m)."""
    dyn = RobotDynamics(load_model(urdf_xml=uf.particle_on_vertical_line(2.0)))
    _close(dyn.potential_energy([height]), 2.0 * uf.G0 * height)


@pytest.mark.parametrize('seed', range(5))
def test_potential_energy_of_the_planar_2r(seed):
    """Notes Example 3: heights L1 sin θ1 and L1 sin θ1 + L2 sin(θ1 + θ2)."""
    rng = np.random.default_rng(seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    t1, t2 = rng.uniform(-math.pi, math.pi, 2)
    dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf(m1, m2, l1, l2)))
    expected = uf.G0 * (m1 * l1 * math.sin(t1)
                        + m2 * (l1 * math.sin(t1) + l2 * math.sin(t1 + t2)))
    _close(dyn.potential_energy([t1, t2]), expected)


@pytest.mark.parametrize('kwargs, payload_frame', [
    ({'robot': 'panda'}, 'panda_hand'),  # mimic fingers: the gradient folds onto the leader
    ({'robot': 'kinova'}, 'j2s6s200_link_6'),  # continuous joints
])
def test_gravity_torques_are_the_gradient_of_the_potential(kwargs, payload_frame):
    dyn = RobotDynamics(load_model(**kwargs))
    dyn.set_payload(Payload(1.5, (0.01, 0.02, 0.08), frame=payload_frame))
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.0, 1.0, dyn.dof)
    if 'panda' in kwargs.values():
        q[-1] = 0.02  # the finger inside its [0, 0.04] m range
    step = 1e-6
    gradient = np.array([
        (dyn.potential_energy(q + step * unit) - dyn.potential_energy(q - step * unit))
        / (2.0 * step) for unit in np.eye(dyn.dof)])
    np.testing.assert_allclose(gradient, dyn.gravity_torques(q), rtol=0.0, atol=1e-6)


# ------------------------------------------------------------------ the extra-torque seam


class WithOffsetTerm(RobotDynamics):
    """A new joint-torque term written in the one place: a constant offset per velocity slot."""

    def __init__(self, loaded, offset):
        super().__init__(loaded)
        self.offset = np.asarray(offset, dtype=float)

    def _extra_torques(self, q_full, v_full, tip_wrench=None):
        extra = super()._extra_torques(q_full, v_full, tip_wrench)
        term = np.broadcast_to(self.offset, np.shape(v_full))
        return term if extra is None else extra + term


@pytest.mark.parametrize('kwargs', [
    {'robot': 'panda'},  # mimic follower: the coupled paths
    {'robot': 'panda', 'locked_joints': {'panda_finger_joint1': 0.02}},  # the ABA fast paths
    {'robot': 'kinova'},  # continuous joints
])
@pytest.mark.parametrize('friction', [False, True])
def test_a_term_added_in_extra_torques_reaches_every_path(kwargs, friction):
    """ID gains Gᵀ·offset and FD(ID) still returns q̈: single, batch, with and without mimic.

    FD is compared with the q̈ it was driven by, at the FD tolerance of
    test_dynamics_identities (1e-12·cond(M) relative; cond(M) ≤ 1e4 here, so ≤ 1e-8).
    """
    loaded = load_model(**kwargs)
    plain = RobotDynamics(loaded)
    rng = np.random.default_rng(11)
    extended = WithOffsetTerm(loaded, rng.uniform(0.5, 2.0, plain.nv))
    if friction:
        for dyn in (plain, extended):
            for name in loaded.model.names[1:]:
                dyn.set_friction(name, viscous=0.3, coulomb=0.4)
    folded_offset = extended.offset @ plain.layout.coupling  # Gᵀ·offset, independent joints
    count = 4
    q = rng.uniform(-1.0, 1.0, (count, plain.dof))
    if 'panda' in kwargs.values() and plain.dof == 8:
        q[:, -1] = 0.02
    v, a = rng.uniform(-1.0, 1.0, (2, count, plain.dof))
    wrench = TipWrench(plain.frame_names()[-1], (1.0, -2.0, 3.0, 0.1, 0.2, -0.3))

    batch = extended.inverse_dynamics_batch(q, v, a)
    _close(batch - plain.inverse_dynamics_batch(q, v, a), np.tile(folded_offset, (count, 1)),
           1e-10)
    _close(extended.forward_dynamics_batch(q, v, batch), a, 1e-8)
    for k in range(count):
        single = extended.inverse_dynamics(q[k], v[k], a[k], wrench)
        _close(single - plain.inverse_dynamics(q[k], v[k], a[k], wrench), folded_offset, 1e-10)
        _close(extended.forward_dynamics(q[k], v[k], single, wrench), a[k], 1e-8)
