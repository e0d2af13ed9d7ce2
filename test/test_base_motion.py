"""The arm on a moving base (:mod:`robot_dynamics_ros.core.base_motion`) against independent maths.

Expected values come from (never from the code under test):

* the lecture notes' twist-wrench RNEA of :mod:`reference_dynamics` with a moving root:
  ``V_0 = (omega, v)`` and ``Vd_0 = (omega_dot, a - omega x v) + (0, -g_B)`` (written below in
  :func:`oracle_torques`, from the base's physical motion), with payloads added to the URDF as
  fixed links, armature as ``I_a qdd`` and friction as ``b qd + f_c sign(qd)`` in closed form;
* closed forms: a point mass on a polar (revolute + radial slider) arm in a rotating,
  accelerating frame, ``tau_slider = m (rdd - r (w + thd)^2 + a_radial)`` and
  ``tau_turn = m r^2 (wd + thdd) + 2 m r rd (w + thd) + m r a_tangential``; an IMU's reading
  ``f = a + wd x r + w x (w x r) - g`` written out component by component;
* :class:`RobotDynamics` with another gravity vector for the still and the non-rotating base
  (the identities the issue asks for: tilted = gravity rotated, accelerating = g - a).

Tolerance: ``1e-9 * (1 + max|expected|)`` as in test_reference_rnea: both sides are exact
algorithms in double precision (observed agreement <= ~5e-15 relative; ``pytest -s`` prints the
largest deviation per robot); a modelling error (a missing ``omega x v``,
a frame mixed up, a dropped centripetal term) is >= 1e-3 relative at the speeds used (|omega| up
to 2 rad/s on arms of ~1 m against g = 9.81). The still-base identity is tighter (1e-12): the same
gravity vector goes through the same Pinocchio recursion plus identity transforms.
"""

import math

import numpy as np
import pytest
import reference_dynamics as rd
from test_reference_rnea import Pair
import urdf_factory as uf

from robot_dynamics_ros.core.base_motion import (
    AngularAccelerationFilter,
    BaseMotion,
    BaseMotionError,
    ImuBaseMotion,
    ImuMount,
    MovingBaseDynamics,
    rotation_from_quaternion,
)
from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload

TOL = 1e-9
STILL_TOL = 1e-12
G_WORLD = np.array([0.0, 0.0, -9.81])
PANDA_LOCKED = {'panda_finger_joint1': 0.02}
#: Comparisons with a label record their largest relative deviation here (printed with -s).
MAX_DEVIATION: dict[str, float] = {}


def _close(actual, expected, rtol=TOL, label=None):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    scale = 1.0 + np.max(np.abs(expected))
    if label is not None:
        deviation = float(np.max(np.abs(actual - expected)) / scale)
        MAX_DEVIATION[label] = max(MAX_DEVIATION.get(label, 0.0), deviation)
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=rtol * scale)


def random_rotation(rng):
    quaternion = rng.normal(size=4)
    return rotation_from_quaternion(quaternion / np.linalg.norm(quaternion))


def random_base(rng, rotating=True):
    """A random base motion: orientation, omega (rad/s), omega_dot, a (m/s^2), v (m/s)."""
    return dict(
        rotation=random_rotation(rng),
        angular_velocity=rng.uniform(-2.0, 2.0, 3) if rotating else np.zeros(3),
        angular_acceleration=rng.uniform(-3.0, 3.0, 3) if rotating else np.zeros(3),
        linear_acceleration=rng.uniform(-5.0, 5.0, 3),
        linear_velocity=rng.uniform(-3.0, 3.0, 3),
    )


def oracle_torques(ref, q, qd, qdd, base, gravity_world=G_WORLD, tip_wrench=None,
                   tip_frame=None):
    """Reference RNEA with the base's motion as the root's (reference joint order).

    The notes' body twist of the root is ``(omega, v)``; its derivative's linear part is the
    derivative of the body-frame ``v``: ``p_ddot - omega x v`` (notes: ``p_ddot = v_dot_b +
    omega_b x v_b`` at the origin). Gravity is ``R_WB^T g_W`` in the root frame.
    """
    rotation = np.asarray(base['rotation'])
    omega = np.asarray(base['angular_velocity'])
    velocity = np.asarray(base['linear_velocity'])
    root_twist = np.concatenate([omega, velocity])
    root_acceleration = np.concatenate([
        base['angular_acceleration'],
        np.asarray(base['linear_acceleration']) - np.cross(omega, velocity)])
    return ref.inverse_dynamics(q, qd, qdd, gravity=rotation.T @ gravity_world,
                                tip_wrench=tip_wrench, tip_frame=tip_frame,
                                root_twist=root_twist, root_acceleration=root_acceleration)


_LOADED = {}


def _loaded(name):
    if name not in _LOADED:
        if name == 'panda_locked':
            _LOADED[name] = load_model(robot='panda', locked_joints=PANDA_LOCKED)
        elif name == 'random_chain':
            urdf = uf.serial_chain(np.random.default_rng(7),
                                   ('revolute', 'continuous', 'prismatic', 'revolute'),
                                   mimic=True, branch=True, shuffle_names=True)
            _LOADED[name] = load_model(urdf_xml=urdf)
        else:
            _LOADED[name] = load_model(robot=name)
    return _LOADED[name]


#: name -> (model key, locked joints for the reference, a link frame for tip wrenches)
ROBOTS = {
    'panda_locked': ('panda_locked', PANDA_LOCKED, 'panda_hand'),
    'panda_mimic': ('panda', None, 'panda_hand'),
    'ur5': ('ur5', None, 'tool0'),
    'random_chain': ('random_chain', None, 'tool'),
}


@pytest.fixture(scope='module', autouse=True)
def _report_deviations():
    yield
    print('\nmax deviation, relative to 1 + max|expected|:')
    for label, deviation in sorted(MAX_DEVIATION.items()):
        print(f'  {label}: {deviation:.2e}')


def _pair(robot):
    key, locked, tip = ROBOTS[robot]
    pair = Pair(_loaded(key), locked=locked)  # friction zeroed: the notes' model has none
    return pair, MovingBaseDynamics(pair.dyn), tip


# ------------------------------------------------------------------ identities of the issue


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_still_level_base_is_robot_dynamics(robot):
    """No base motion: exactly RobotDynamics, friction, payload and tip wrench included."""
    key, _, tip = ROBOTS[robot]
    dynamics = RobotDynamics(_loaded(key))
    dynamics.set_payload(Payload(1.5, (0.01, 0.02, 0.1), (0.01, 0.0, 0.0, 0.02, 0.0, 0.01), tip))
    for joint in dynamics.model.names[1:]:
        dynamics.set_friction(joint, 0.3, 0.7)
    moving = MovingBaseDynamics(dynamics)
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, qd, qdd = (rng.uniform(-1.0, 1.0, dynamics.dof) for _ in range(3))
        wrench = TipWrench(tip, tuple(rng.normal(size=6) * 10.0))
        _close(moving.inverse_dynamics(q, qd, qdd, BaseMotion(), wrench),
               dynamics.inverse_dynamics(q, qd, qdd, wrench), rtol=STILL_TOL,
               label='still base vs RobotDynamics')
        _close(moving.gravity_torques(q, BaseMotion()), dynamics.gravity_torques(q),
               rtol=STILL_TOL)


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_tilted_still_base_equals_gravity_rotated(robot):
    """A still base tilted by R_WB: the gravity parameter rotated into the base, R^T g."""
    pair, moving, _ = _pair(robot)
    rng = np.random.default_rng(2)
    for _ in range(3):
        rotation = random_rotation(rng)
        rotated = RobotDynamics(pair.loaded, gravity=rotation.T @ G_WORLD)
        for name in rotated.model.names[1:]:
            rotated.set_friction(name, 0.0, 0.0)
        q, qd, qdd = pair.state(rng)
        qp, qdp, qddp = pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)
        actual = moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(rotation=rotation))
        _close(actual, rotated.inverse_dynamics(qp, qdp, qddp), rtol=STILL_TOL,
               label='tilted base vs RobotDynamics(R^T g)')
        expected = pair.to_pkg(pair.ref.inverse_dynamics(q, qd, qdd, gravity=rotation.T @ G_WORLD))
        _close(actual, expected, label=robot)
        _close(moving.gravity_torques(qp, BaseMotion(rotation=rotation)),
               pair.to_pkg(pair.ref.gravity_torques(q, gravity=rotation.T @ G_WORLD)),
               label=robot)


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_accelerating_base_equals_gravity_minus_acceleration(robot):
    """A non-rotating base accelerating at a (in {B}) feels gravity R^T g - a."""
    pair, moving, _ = _pair(robot)
    rng = np.random.default_rng(3)
    for _ in range(3):
        base = random_base(rng, rotating=False)
        effective = base['rotation'].T @ G_WORLD - base['linear_acceleration']
        equivalent = RobotDynamics(pair.loaded, gravity=effective)
        for name in equivalent.model.names[1:]:
            equivalent.set_friction(name, 0.0, 0.0)
        q, qd, qdd = pair.state(rng)
        qp, qdp, qddp = pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)
        actual = moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(**base))
        _close(actual, equivalent.inverse_dynamics(qp, qdp, qddp))
        _close(actual, pair.to_pkg(oracle_torques(pair.ref, q, qd, qdd, base)), label=robot)


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_rotating_base_matches_oracle(robot):
    """Constant omega, then omega with omega_dot, plus a and v: the reference RNEA's terms."""
    pair, moving, tip = _pair(robot)
    rng = np.random.default_rng(4)
    for case in range(6):
        base = random_base(rng)
        if case % 2 == 0:
            base['angular_acceleration'] = np.zeros(3)  # constant rotation rate
        q, qd, qdd = pair.state(rng)
        qp, qdp, qddp = pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)
        expected = pair.to_pkg(oracle_torques(pair.ref, q, qd, qdd, base))
        actual = moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(**base))
        _close(actual, expected, label=robot)
        # The rotation terms are not negligible here: dropping them misses by far more than TOL.
        still = dict(base, angular_velocity=np.zeros(3), angular_acceleration=np.zeros(3))
        without_rotation = pair.to_pkg(oracle_torques(pair.ref, q, qd, qdd, still))
        assert np.max(np.abs(without_rotation - expected)) > 1e-3 * (1 + np.abs(expected).max())
        wrench = rng.normal(size=6) * 20.0
        expected = pair.to_pkg(oracle_torques(pair.ref, q, qd, qdd, base, tip_wrench=wrench,
                                              tip_frame=tip))
        actual = moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(**base),
                                         TipWrench(tip, tuple(wrench)))
        _close(actual, expected, label=robot)
        zeros = np.zeros(pair.ref.dof)
        _close(moving.gravity_torques(qp, BaseMotion(**base)),
               pair.to_pkg(oracle_torques(pair.ref, q, zeros, zeros, base)), label=robot)


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_galilean_invariance(robot):
    """The base's linear velocity does not change the torques (same a, omega, omega_dot)."""
    pair, moving, _ = _pair(robot)
    rng = np.random.default_rng(5)
    for _ in range(3):
        base = random_base(rng)
        q, qd, qdd = pair.state(rng)
        qp, qdp, qddp = pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)
        resting = dict(base, linear_velocity=np.zeros(3))
        fast = dict(base, linear_velocity=rng.uniform(-30.0, 30.0, 3))
        expected = moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(**resting))
        _close(moving.inverse_dynamics(qp, qdp, qddp, BaseMotion(**fast)), expected)
        # the independent recursion says the same: v enters V_0 and, as - omega x v, Vd_0
        _close(oracle_torques(pair.ref, q, qd, qdd, fast),
               oracle_torques(pair.ref, q, qd, qdd, resting))


# ------------------------------------------------------------------ payload, armature, friction


def _with_payload_link(urdf, payload, weight=1.0):
    """The URDF with the payload as a fixed link on its frame (the oracle's way to carry it)."""
    link = uf.link_xml('test_payload', uf.inertial_xml(
        weight * payload.mass, payload.com, (0.0, 0.0, 0.0),
        tuple(weight * np.asarray(payload.inertia))))
    joint = uf.joint_xml('test_payload_joint', 'fixed', payload.frame, 'test_payload')
    return urdf.replace('</robot>', f'{link}{joint}</robot>')


def test_payload_armature_friction_on_a_moving_base():
    """UR5: blended payloads, armature and friction set after construction are all applied."""
    loaded = _loaded('ur5')
    dynamics = RobotDynamics(loaded)
    moving = MovingBaseDynamics(dynamics)
    rng = np.random.default_rng(6)
    base = random_base(rng)
    q, qd, qdd = (rng.uniform(-1.5, 1.5, 6) for _ in range(3))
    moving.inverse_dynamics(q, qd, qdd, BaseMotion(**base))  # before the changes below
    tool = Payload(2.0, (0.02, -0.01, 0.08), (0.02, 0.001, 0.0, 0.03, 0.002, 0.015), 'tool0')
    dynamics.set_payloads(((tool, 0.25),))
    viscous, coulomb = rng.uniform(0.1, 2.0, 6), rng.uniform(0.1, 3.0, 6)
    armature = rng.uniform(0.01, 0.5, 6)
    for index, name in enumerate(dynamics.joint_names):
        dynamics.set_friction(name, viscous[index], coulomb[index])
        dynamics.set_armature(name, armature[index])
    ref = rd.ReferenceRobot.from_urdf(_with_payload_link(loaded.urdf_xml, tool, 0.25))
    assert ref.joint_names == list(dynamics.joint_names)
    wrench = rng.normal(size=6) * 10.0
    expected = (oracle_torques(ref, q, qd, qdd, base, tip_wrench=wrench, tip_frame='tool0')
                + armature * qdd + viscous * qd + coulomb * np.sign(qd))
    actual = moving.inverse_dynamics(q, qd, qdd, BaseMotion(**base),
                                     TipWrench('tool0', tuple(wrench)))
    _close(actual, expected, label='ur5')
    dynamics.set_payload(None)  # removing it applies too
    ref = rd.ReferenceRobot.from_urdf(loaded.urdf_xml)
    _close(moving.gravity_torques(q, BaseMotion(**base)),
           oracle_torques(ref, q, np.zeros(6), np.zeros(6), base), label='ur5')


# ------------------------------------------------------------------ closed forms


def polar_arm(mass):
    """Revolute 'turn' about z at the base origin, then a radial slider 'slide' along x."""
    return uf.robot_xml('polar', [
        uf.link_xml('base_link'),
        uf.joint_xml('turn', 'continuous', 'base_link', 'arm', axis=(0.0, 0.0, 1.0)),
        uf.link_xml('arm'),
        uf.joint_xml('slide', 'prismatic', 'arm', 'slider', axis=(1.0, 0.0, 0.0)),
        uf.link_xml('slider', uf.inertial_xml(mass)),
        uf.joint_xml('imu_joint', 'fixed', 'base_link', 'imu_link', xyz=(0.3, -0.2, 0.1),
                     rpy=(0.4, -0.7, 2.0)),
        uf.link_xml('imu_link'),
    ])


def polar_closed_form(mass, theta, r, theta_d, r_d, theta_dd, r_dd, omega_z, omega_z_dot,
                      acceleration):
    """(tau_turn, tau_slide) of a point mass in polar coordinates on a base spinning about z.

    The base origin accelerates at ``acceleration`` (base axes, gravity folded in as -g_B);
    only its x, y components act on the joints.
    """
    rate = omega_z + theta_d
    radial = math.cos(theta) * acceleration[0] + math.sin(theta) * acceleration[1]
    tangential = -math.sin(theta) * acceleration[0] + math.cos(theta) * acceleration[1]
    tau_turn = (mass * r * r * (omega_z_dot + theta_dd) + 2.0 * mass * r * r_d * rate
                + mass * r * tangential)
    tau_slide = mass * (r_dd - r * rate * rate + radial)
    return tau_turn, tau_slide


def test_point_mass_on_a_spinning_base_centripetal_and_coriolis():
    """Slider: m omega^2 r; turn joint: m r^2 omega_dot and 2 m r rd omega (Coriolis)."""
    mass = 2.5
    moving = MovingBaseDynamics(RobotDynamics(load_model(urdf_xml=polar_arm(mass))))
    assert moving.joint_names == ('turn', 'slide')
    # held still at r = 0.8 m on a base spinning at 3 rad/s: the slider pulls m w^2 r inward
    tau = moving.gravity_torques([0.0, 0.8], BaseMotion(angular_velocity=(0.0, 0.0, 3.0)))
    _close(tau, [0.0, -mass * 3.0 ** 2 * 0.8])
    rng = np.random.default_rng(8)
    for _ in range(5):
        theta, r = rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 1.0)
        theta_d, r_d, theta_dd, r_dd = rng.uniform(-2.0, 2.0, 4)
        omega_z, omega_z_dot = rng.uniform(-3.0, 3.0, 2)
        acceleration = np.append(rng.uniform(-4.0, 4.0, 2), rng.uniform(-4.0, 4.0))
        base = BaseMotion(angular_velocity=(0.0, 0.0, omega_z),
                          angular_acceleration=(0.0, 0.0, omega_z_dot),
                          linear_acceleration=acceleration,
                          linear_velocity=rng.uniform(-2.0, 2.0, 3))
        actual = moving.inverse_dynamics([theta, r], [theta_d, r_d], [theta_dd, r_dd], base)
        _close(actual, polar_closed_form(mass, theta, r, theta_d, r_d, theta_dd, r_dd,
                                         omega_z, omega_z_dot, acceleration),
               label='polar arm closed form')


def _imu_reading(mount_rotation, mount_position, rotation_world_base, omega_z, omega_z_dot,
                 base_acceleration):
    """What an IMU on a base spinning about its z reads, written out component by component.

    ``w x (w x r) = -w^2 (rx, ry, 0)``, ``wd x r = wd (-ry, rx, 0)``; the IMU point's
    acceleration is the base origin's plus both, the reading is ``R_BI^T (a_I - g_B)``.
    """
    rx, ry, _ = mount_position
    imu_acceleration = np.asarray(base_acceleration) + np.array([
        -omega_z ** 2 * rx - omega_z_dot * ry,
        -omega_z ** 2 * ry + omega_z_dot * rx,
        0.0])
    specific_force = mount_rotation.T @ (imu_acceleration - rotation_world_base.T @ G_WORLD)
    angular_velocity = mount_rotation.T @ np.array([0.0, 0.0, omega_z])
    angular_acceleration = mount_rotation.T @ np.array([0.0, 0.0, omega_z_dot])
    return specific_force, angular_velocity, angular_acceleration


def _quaternion_xyzw(rotation):
    """Quaternion (x, y, z, w) of a rotation matrix (Shepperd: from its largest component)."""
    r = np.asarray(rotation)
    trace = np.trace(r)
    candidates = [trace, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        w = 0.5 * math.sqrt(1.0 + trace)
        return np.array([(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                         (r[1, 0] - r[0, 1]) / (4 * w), w])
    i, j, m = (k - 1, k % 3, (k + 1) % 3)
    quaternion = np.zeros(4)
    quaternion[i] = 0.5 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[m, m])
    quaternion[j] = (r[j, i] + r[i, j]) / (4 * quaternion[i])
    quaternion[m] = (r[m, i] + r[i, m]) / (4 * quaternion[i])
    quaternion[3] = (r[m, j] - r[j, m]) / (4 * quaternion[i])
    return quaternion


def test_imu_mount_comes_from_the_urdf():
    moving = MovingBaseDynamics(RobotDynamics(load_model(urdf_xml=polar_arm(1.0))))
    mount = moving.imu_mount('imu_link')
    np.testing.assert_allclose(mount.rotation, rd.rpy_matrix((0.4, -0.7, 2.0)), atol=1e-15)
    np.testing.assert_allclose(mount.position, [0.3, -0.2, 0.1], atol=1e-15)
    with pytest.raises(BaseMotionError, match="moves with joint 'slide'.*imu_link"):
        moving.imu_mount('slider')
    with pytest.raises(BaseMotionError, match="'no_imu' is not a frame.*base_link"):
        moving.imu_mount('no_imu')


def test_imu_lever_arm_and_frame_rotation():
    """An IMU off the axis of a spinning, accelerating, tilted base gives the base motion back.

    The torques then equal the polar closed form.
    """
    mass = 1.7
    moving = MovingBaseDynamics(RobotDynamics(load_model(urdf_xml=polar_arm(mass))))
    mount = moving.imu_mount('imu_link')
    rng = np.random.default_rng(9)
    for _ in range(5):
        tilt = rd.rpy_matrix(rng.uniform(-0.5, 0.5, 3))
        omega_z, omega_z_dot = rng.uniform(-3.0, 3.0, 2)
        acceleration = rng.uniform(-4.0, 4.0, 3)
        force, gyro, gyro_dot = _imu_reading(mount.rotation, mount.position, tilt, omega_z,
                                             omega_z_dot, acceleration)
        orientation = _quaternion_xyzw(tilt @ mount.rotation)  # R_WI = R_WB R_BI
        base = BaseMotion.from_imu(mount, orientation, gyro, force, gyro_dot, G_WORLD)
        _close(base.rotation, tilt)
        _close(base.angular_velocity, [0.0, 0.0, omega_z])
        _close(base.angular_acceleration, [0.0, 0.0, omega_z_dot])
        _close(base.linear_acceleration, acceleration)
        theta, r = rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 1.0)
        # the tilt puts gravity into the arm's plane: it acts like a base acceleration of -g_B
        expected = polar_closed_form(mass, theta, r, 0.0, 0.0, 0.0, 0.0, omega_z, omega_z_dot,
                                     acceleration - tilt.T @ G_WORLD)
        _close(moving.gravity_torques([theta, r], base), expected, label='IMU closed form')
        # Without an orientation the torques are the same: only f = a - g enters.
        blind = BaseMotion.from_imu(mount, None, gyro, force, gyro_dot, G_WORLD)
        _close(moving.gravity_torques([theta, r], blind), expected)


def test_still_level_imu_reads_plus_g_and_gives_the_fixed_base_torques():
    dynamics = RobotDynamics(_loaded('panda_locked'))
    moving = MovingBaseDynamics(dynamics)
    mount = ImuMount('base_imu')  # at the base origin, base axes
    base = BaseMotion.from_imu(mount, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
    np.testing.assert_array_equal(base.linear_acceleration, np.zeros(3))
    q = np.random.default_rng(10).uniform(-1.0, 1.0, dynamics.dof)
    _close(moving.gravity_torques(q, base), dynamics.gravity_torques(q), rtol=STILL_TOL)


def test_imu_orientation_does_not_change_torques_on_panda():
    """The recursion sees a - R^T g = R_BI f - lever-arm terms: any orientation, same torques."""
    pair, moving, _ = _pair('panda_locked')
    mount = ImuMount('imu', random_rotation(np.random.default_rng(11)), (0.1, 0.05, 0.02))
    rng = np.random.default_rng(12)
    q, qd, qdd = pair.state(rng)
    qp, qdp, qddp = pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)
    gyro, force, gyro_dot = rng.uniform(-1.0, 1.0, 3), rng.uniform(-12.0, 12.0, 3), \
        rng.uniform(-2.0, 2.0, 3)
    torques = [moving.inverse_dynamics(qp, qdp, qddp, BaseMotion.from_imu(
        mount, orientation, gyro, force, gyro_dot)) for orientation in
        (None, (0.0, 0.0, 0.0, 1.0), _quaternion_xyzw(rd.rpy_matrix((0.3, -0.4, 1.0))))]
    _close(torques[1], torques[0])
    _close(torques[2], torques[0])


@pytest.mark.parametrize('direction', [(0.3, -0.5, -0.8), (0.0, 0.0, 1.0), (0.0, 0.0, -2.0),
                                       (1.0, 0.0, 0.0)])
def test_gravity_direction_gives_a_still_base_with_that_gravity(direction):
    """A plain gravity vector in a model frame: |g_W| along it, in the base frame R_BF d/|d|.

    (0, 0, +1) is the upside-down (ceiling) mount, the opposite-vectors case of the rotation.
    """
    dynamics = RobotDynamics(_loaded('ur5'))
    moving = MovingBaseDynamics(dynamics)
    mount = ImuMount('sensor', rd.rpy_matrix((0.2, 0.5, -1.0)), (0.1, 0.0, 0.3))
    base = BaseMotion.from_gravity_direction(mount, direction)
    expected_gravity = 9.81 * mount.rotation @ np.asarray(direction) / np.linalg.norm(direction)
    _close(base.gravity_in_base(), expected_gravity, rtol=1e-14)
    _close(base.rotation.T @ base.rotation, np.eye(3), rtol=1e-14)
    rotated = RobotDynamics(_loaded('ur5'), gravity=expected_gravity)
    q = np.random.default_rng(13).uniform(-2.0, 2.0, 6)
    _close(moving.gravity_torques(q, base), rotated.gravity_torques(q))
    with pytest.raises(BaseMotionError, match='no direction'):
        BaseMotion.from_gravity_direction(mount, (0.0, 0.0, 0.0))


def test_imu_base_motion_filters_times_out_and_refuses_bad_readings():
    mount = ImuMount('imu', rd.rpy_matrix((0.0, 0.0, math.pi / 2)))  # IMU x = base y
    tracker = ImuBaseMotion(mount, G_WORLD, filter_time_constant=0.0, timeout=0.1)
    assert tracker.base_motion(0.0) is None and tracker.age(0.0) == math.inf
    level = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))  # R_WI = R_BI: level base
    tracker.update(1.00, level, (0.0, 0.0, 1.0), (0.0, 0.0, 9.81))
    motion = tracker.update(1.01, level, (0.0, 0.0, 1.5), (0.0, 0.0, 9.81))
    _close(motion.angular_acceleration, [0.0, 0.0, 50.0])  # (1.5 - 1.0) / 0.01 s, raw
    _close(motion.rotation, np.eye(3))
    assert tracker.base_motion(1.05) is motion
    assert tracker.base_motion(1.2) is None  # older than 0.1 s: stale, the caller falls back
    with pytest.raises(BaseMotionError, match='older than the last'):
        tracker.update(1.0, level, (0.0, 0.0, 1.0), (0.0, 0.0, 9.81))
    with pytest.raises(BaseMotionError, match='angular_velocity'):
        tracker.update(1.02, level, (0.0, math.nan, 1.0), (0.0, 0.0, 9.81))
    with pytest.raises(BaseMotionError, match='unit quaternion'):
        tracker.update(1.02, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 9.81))
    assert tracker.base_motion(1.05) is motion  # bad readings left no trace
    # the next good reading continues from the last good one: (2.0 - 1.5) / 0.02 s
    _close(tracker.update(1.03, level, (0.0, 0.0, 2.0), (0.0, 0.0, 9.81)).angular_acceleration,
           [0.0, 0.0, 25.0])
    # after a gap longer than the timeout the derivative restarts instead of spanning it
    _close(tracker.update(2.0, level, (0.0, 0.0, 9.0), (0.0, 0.0, 9.81)).angular_acceleration,
           [0.0, 0.0, 0.0])


# ------------------------------------------------------------------ angular acceleration filter


def test_angular_acceleration_filter_converges_on_a_ramp():
    time_constant, rate = 0.02, np.array([0.5, -1.0, 2.0])  # s, rad/s^2
    estimator = AngularAccelerationFilter(time_constant)
    for k in range(400):  # 2 s at 200 Hz: 100 time constants
        estimate = estimator.update(k * 0.005, rate * k * 0.005)
    # a first-order low-pass of a constant converges geometrically; 100 T later it is exact
    np.testing.assert_allclose(estimate, rate, rtol=1e-9)
    raw = AngularAccelerationFilter(0.0)
    raw.update(0.0, (0.0, 0.0, 1.0))
    np.testing.assert_allclose(raw.update(0.01, (0.0, 0.0, 1.2)), [0.0, 0.0, 20.0])


def test_angular_acceleration_filter_step_response_and_time_rules():
    estimator = AngularAccelerationFilter(0.1)
    assert np.array_equal(estimator.update(1.0, (0.0, 0.0, 0.0)), np.zeros(3))  # first sample
    # one step of 0.1 s with a raw difference of 10 rad/s^2: alpha = 0.1 / (0.1 + 0.1)
    np.testing.assert_allclose(estimator.update(1.1, (0.0, 0.0, 1.0)), [0.0, 0.0, 5.0])
    # time not advancing keeps the estimate and the reference sample
    np.testing.assert_allclose(estimator.update(1.1, (9.0, 9.0, 9.0)), [0.0, 0.0, 5.0])
    np.testing.assert_allclose(estimator.update(1.0, (9.0, 9.0, 9.0)), [0.0, 0.0, 5.0])
    gapped = AngularAccelerationFilter(0.0, max_gap=0.5)
    gapped.update(0.0, (0.0, 0.0, 0.0))
    gapped.update(0.1, (0.0, 0.0, 1.0))
    # after a 2 s gap the difference is no derivative: restart from 0
    assert np.array_equal(gapped.update(2.1, (0.0, 0.0, 50.0)), np.zeros(3))
    np.testing.assert_allclose(gapped.update(2.2, (0.0, 0.0, 51.0)), [0.0, 0.0, 10.0])
    with pytest.raises(BaseMotionError):
        AngularAccelerationFilter(-1.0)
    with pytest.raises(BaseMotionError):
        AngularAccelerationFilter(0.1, max_gap=0.0)


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize('kwargs, match', [
    (dict(rotation=np.diag([1.0, 1.0, -1.0])), 'not a rotation'),
    (dict(rotation=np.full((3, 3), 0.5)), 'not a rotation'),
    (dict(rotation=(0.0, 0.0, 0.0, 0.0)), 'not a unit quaternion'),
    (dict(rotation=(0.0, 0.0, math.nan, 1.0)), 'finite'),
    (dict(angular_velocity=(1.0, 2.0)), 'angular_velocity must be 3 finite'),
    (dict(linear_acceleration=(0.0, math.inf, 0.0)), 'linear_acceleration must be 3 finite'),
])
def test_bad_base_motion_is_refused(kwargs, match):
    with pytest.raises(BaseMotionError, match=match):
        BaseMotion(**kwargs)


def test_quaternion_order_is_xyzw_and_nearly_unit_is_normalised():
    nearly_unit = (1.0 + 5e-4) * np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    quarter_turn_z = rotation_from_quaternion(nearly_unit)
    np.testing.assert_allclose(quarter_turn_z @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_bad_joint_vectors_and_tip_wrench_are_refused():
    moving = MovingBaseDynamics(RobotDynamics(_loaded('ur5')))
    with pytest.raises(DynamicsError, match='positions must have 6'):
        moving.gravity_torques(np.zeros(5), BaseMotion())
    with pytest.raises(DynamicsError, match='not a frame'):
        moving.inverse_dynamics(np.zeros(6), np.zeros(6), np.zeros(6), BaseMotion(),
                                TipWrench('base_motion_root', (0.0,) * 6))
    with pytest.raises(DynamicsError, match='6 finite'):
        moving.inverse_dynamics(np.zeros(6), np.zeros(6), np.zeros(6), BaseMotion(),
                                TipWrench('tool0', (math.nan,) * 6))


def test_revision_counts_the_changes_a_model_copy_must_take_over():
    """set_payloads / set_armature / set_gravity bump RobotDynamics.revision; friction does not.

    MovingBaseDynamics copies inertias, armature and gravity only when the revision moved: a
    gravity set after construction is followed (compared with a RobotDynamics built with it).
    """
    loaded = _loaded('ur5')
    dynamics = RobotDynamics(loaded)
    moving = MovingBaseDynamics(dynamics)
    q = np.array([0.3, -1.1, 0.9, -0.4, 1.2, 0.1])
    moving.gravity_torques(q, BaseMotion())
    start = dynamics.revision
    dynamics.set_payload(Payload(1.0, (0.0, 0.0, 0.05), (0.0,) * 6, 'tool0'))
    dynamics.set_armature(dynamics.joint_names[0], 0.2)
    dynamics.set_friction(dynamics.joint_names[0], 0.5, 0.5)
    assert dynamics.revision == start + 2
    moon = (0.0, 0.0, -1.62)
    dynamics.set_gravity(moon)
    assert dynamics.revision == start + 3
    expected = RobotDynamics(loaded, gravity=moon)
    expected.set_payload(Payload(1.0, (0.0, 0.0, 0.05), (0.0,) * 6, 'tool0'))
    _close(moving.gravity_torques(q, BaseMotion()), expected.gravity_torques(q),
           rtol=STILL_TOL)
