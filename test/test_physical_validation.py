"""Physically invalid URDFs are refused by the model loader, naming the link or joint (issue 11).

The loader (:func:`robot_dynamics_ros.core.model_loading.load_model`) applies to every link that
moves the same rigid-body check as a payload (:func:`robot_dynamics_ros.core.payload.
rigid_body_problem`): finite, non-negative mass; finite inertia whose principal moments are
non-negative (positive semi-definite, so the spatial inertia and hence ``M(q)`` cannot be
indefinite). Its tolerance is ``INERTIA_RELATIVE_TOLERANCE`` of the largest principal moment plus
``INERTIA_ABSOLUTE_TOLERANCE``; every URDF of example-robot-data that loaded before this check
still loads except the one whose inertia is indefinite far beyond rounding (see
:data:`REFUSED_REAL_URDFS`).

Bad URDFs are the lecture notes' planar 2R chain (:func:`urdf_factory.planar_2r_point_masses`)
with one link's ``<inertial>`` or one joint's ``<dynamics>``/``<limit>`` replaced.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from rclpy.parameter import Parameter
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import (
    ModelLoadError,
    example_robot_data_dir,
    load_model,
)
from robot_dynamics_ros.core.payload import (
    INERTIA_ABSOLUTE_TOLERANCE,
    INERTIA_RELATIVE_TOLERANCE,
    principal_moment_margins,
)

#: A box 0.1 x 0.2 x 0.3 m of 2 kg about its centre: m(b² + c²)/12 etc., kg·m².
BOX = (2.0 * (0.04 + 0.09) / 12, 0.0, 0.0, 2.0 * (0.01 + 0.09) / 12, 0.0,
       2.0 * (0.01 + 0.04) / 12)


def chain(link2_inertial: str | None = None, joint2_extra: str = "",
          link1_inertial: str | None = None, limit: str | None = None) -> str:
    """Planar 2R (1 kg and 1 kg, 1 m links) with link1/link2 inertials and joint2 tags replaced.

    ``joint2_extra`` is inserted into ``joint2`` (e.g. a ``<dynamics>`` tag); ``limit``
    replaces joint2's ``<limit>`` tag.
    """
    urdf = uf.planar_2r_point_masses(1.0, 1.0, 1.0, 1.0)
    default_limit = '<limit lower="-10.0" upper="10.0" effort="1000.0" velocity="100.0"/>'
    link1_default = f'<link name="link1">{uf.inertial_xml(1.0, (1.0, 0.0, 0.0))}</link>'
    link2_default = f'<link name="link2">{uf.inertial_xml(1.0, (1.0, 0.0, 0.0))}</link>'
    assert urdf.count(link1_default) == 1 and urdf.count(link2_default) == 1
    if link1_inertial is not None:
        urdf = urdf.replace(link1_default, f'<link name="link1">{link1_inertial}</link>')
    if link2_inertial is not None:
        urdf = urdf.replace(link2_default, f'<link name="link2">{link2_inertial}</link>')
    head, joint2 = urdf.split('<joint name="joint2" type="revolute">')
    joint2, tail = joint2.split("</joint>", 1)
    if limit is not None:
        joint2 = joint2.replace(default_limit, limit)
    return f'{head}<joint name="joint2" type="revolute">{joint2}{joint2_extra}</joint>{tail}'


def raw_inertial(mass: str, inertia: dict[str, str] | None = None) -> str:
    """An ``<inertial>`` with attribute texts as given (e.g. ``"nan"``)."""
    values = {"ixx": "0.01", "ixy": "0", "ixz": "0", "iyy": "0.01", "iyz": "0", "izz": "0.01"}
    values.update(inertia or {})
    attributes = " ".join(f'{key}="{value}"' for key, value in values.items())
    return (f'<inertial><origin xyz="1 0 0" rpy="0 0 0"/><mass value="{mass}"/>'
            f'<inertia {attributes}/></inertial>')


def test_the_valid_chain_loads_without_warnings():
    loaded = load_model(urdf_xml=chain(uf.inertial_xml(2.0, (0.5, 0.0, 0.0), inertia=BOX)))
    assert loaded.warnings == []


def test_negative_link_mass_is_refused_naming_the_link():
    with pytest.raises(ModelLoadError, match=r"link 'link2'.*mass.*-1\.5"):
        load_model(urdf_xml=chain(uf.inertial_xml(-1.5, (1.0, 0.0, 0.0))))


@pytest.mark.parametrize("mass, inertia", [
    ("nan", None),
    ("inf", None),
    ("1.0", {"ixx": "nan"}),
    ("1.0", {"iyz": "-inf"}),
])
def test_non_finite_mass_or_inertia_is_refused_naming_the_link(mass, inertia):
    """Pinocchio's parser drops such an <inertial> (stderr only): the loader must refuse it."""
    with pytest.raises(ModelLoadError, match=r"link 'link2'.*(mass must be finite|non-finite)"):
        load_model(urdf_xml=chain(raw_inertial(mass, inertia)))


@pytest.mark.parametrize("inertia, rpy", [
    ((-0.01, 0.0, 0.0, 0.02, 0.0, 0.02), (0.0, 0.0, 0.0)),  # a negative moment
    ((0.01, 0.02, 0.0, 0.01, 0.0, 0.01), (0.0, 0.0, 0.0)),  # eigenvalues 0.03, −0.01, 0.01
    ((-0.01, 0.0, 0.0, 0.02, 0.0, 0.02), (0.4, 0.5, 0.6)),  # the same in a rotated frame
])
def test_inertia_not_positive_semi_definite_is_refused(inertia, rpy):
    with pytest.raises(ModelLoadError, match=r"link 'link2'.*not positive semi-definite"):
        load_model(urdf_xml=chain(uf.inertial_xml(1.0, (1.0, 0.0, 0.0), rpy, inertia)))


def test_rounding_level_negative_moment_is_accepted():
    """A rod (moments 0, I, I) written with a −1e-6·I rounding error still loads."""
    moment = 0.01
    rod = (-1e-6 * moment, 0.0, 0.0, moment, 0.0, moment)
    loaded = load_model(urdf_xml=chain(uf.inertial_xml(1.0, (1.0, 0.0, 0.0), inertia=rod)))
    assert loaded.warnings == []


def test_triangle_inequality_violation_is_refused_naming_the_link():
    """Moments 0.1, 0.1, 0.5 (0.1 + 0.1 < 0.5): no rigid body has them (issue 11 item 3).

    Real vendor URDFs carry such placeholders (pr2 sensor_mount_link diag(1e-3, 1e-3, 1e-2),
    :data:`REFUSED_REAL_URDFS`): refused like a payload with those moments, with the link
    named so that the URDF can be fixed.
    """
    inertia = (0.1, 0.0, 0.0, 0.1, 0.0, 0.5)
    with pytest.raises(ModelLoadError, match=r"link 'link2'.*triangle inequality"):
        load_model(urdf_xml=chain(uf.inertial_xml(1.0, (1.0, 0.0, 0.0), inertia=inertia)))


def test_triangle_inequality_within_rounding_loads():
    """A thin rod's moments (ε, I, I) sit on the boundary λ1 + λ2 = λ3; rounding may cross it."""
    moment = 0.01
    rod = (1e-7 * moment, 0.0, 0.0, moment, 0.0, moment * (1.0 + 2e-5))
    loaded = load_model(urdf_xml=chain(uf.inertial_xml(1.0, (1.0, 0.0, 0.0), inertia=rod)))
    assert loaded.warnings == []


def test_every_moving_link_massless_is_refused():
    """Only the fixed root has mass: every torque would be zero while diagnostics say OK."""
    massless = chain(link1_inertial="", link2_inertial="")
    massless = massless.replace('<link name="base_link"></link>',
                                f'<link name="base_link">{uf.inertial_xml(5.0)}</link>')
    with pytest.raises(ModelLoadError, match="no link moved by a joint has mass"):
        load_model(urdf_xml=massless)
    zero_masses = chain(uf.inertial_xml(0.0), link1_inertial=uf.inertial_xml(0.0))
    with pytest.raises(ModelLoadError, match="no link moved by a joint has mass"):
        load_model(urdf_xml=zero_masses)


@pytest.mark.parametrize("attribute", ["damping", "friction"])
@pytest.mark.parametrize("value", ["-0.5", "nan", "inf"])
def test_negative_or_non_finite_damping_or_friction_is_refused_naming_the_joint(attribute,
                                                                               value):
    urdf = chain(joint2_extra=f'<dynamics {attribute}="{value}"/>')
    with pytest.raises(ModelLoadError, match=rf"joint 'joint2'.*{attribute}.*{value}"):
        load_model(urdf_xml=urdf)


@pytest.mark.parametrize("attribute", ["effort", "velocity"])
def test_negative_limits_are_refused_naming_the_joint(attribute):
    values = {"effort": "1000.0", "velocity": "100.0"}
    values[attribute] = "-3"
    limit = (f'<limit lower="-10.0" upper="10.0" effort="{values["effort"]}" '
             f'velocity="{values["velocity"]}"/>')
    with pytest.raises(ModelLoadError, match=rf"joint 'joint2'.*{attribute}.*-3"):
        load_model(urdf_xml=chain(limit=limit))


def test_zero_effort_limit_means_unspecified_and_is_reported():
    """effort="0" (with velocity="0") is what example-robot-data writes for "not given".

    The double pendulum, iris rotors and Romeo's hands all have ``effort="0" velocity="0"``;
    a literal 0 N·m would clamp every command of the double pendulum to zero. The loader keeps
    "no limit" but says so, naming the joints.
    """
    loaded = load_model(urdf_xml=chain(
        limit='<limit lower="-10.0" upper="10.0" effort="0" velocity="0"/>'))
    assert loaded.limits["joint2"].effort == math.inf
    assert loaded.limits["joint2"].velocity == math.inf
    assert loaded.limits["joint1"].effort == 1000.0
    (warning,) = loaded.warnings
    assert "joint2" in warning and "joint1" not in warning and "effort" in warning
    pendulum = load_model(robot="double_pendulum")
    assert any("joint1, joint2" in warning for warning in pendulum.warnings)


# ------------------------------------------------------------------ massless-link warning

def test_frame_links_are_not_warned_about():
    """tool0, flange, base, ee_link: links without inertial on fixed joints carry no dynamics."""
    for robot in ("ur5", "panda", "xarm7", "kinova", "talos_reduced"):
        loaded = load_model(robot=robot)
        assert not [w for w in loaded.warnings if "mass" in w], (robot, loaded.warnings)


def test_a_moving_link_whose_subtree_has_no_mass_is_warned_about():
    """joint2 moves link2 (no inertial) and the massless tool: its column of M(q) is zero."""
    loaded = load_model(urdf_xml=chain(link2_inertial=""))
    assert len(loaded.warnings) == 1
    assert "'link2'" in loaded.warnings[0] and "joint2" in loaded.warnings[0]


def test_a_massless_link_carrying_mass_further_down_is_not_warned_about():
    """A massless link between two joints (e.g. of a universal joint) is fine if mass follows."""
    loaded = load_model(urdf_xml=chain(link1_inertial=""))
    assert loaded.warnings == []


# ------------------------------------------------------------------ real URDFs

#: Real URDFs that did not load before the physical checks, and the one they refuse now.
NOT_LOADING_BEFORE = {
    "alex_description/urdf/alex_psyonic_hands.urdf": "follows",  # mimic of a mimic joint
    "ur_description/urdf/ur3.urdf": "Pinocchio cannot build",  # <robot> without a name
}
#: L/RHipPitch_link: principal moments (−0.0027, 0.040, 0.054) kg·m² on a 4.7 kg link.
REFUSED_REAL_URDFS = {
    # a negative principal moment (−0.0027 kg·m² on 4.7 kg hip links) and triangle violations
    "romeo_description/urdf/romeo_laas_small.urdf": "link 'LShoulderYaw_link'.*triangle",
    # moments that no rigid body has (λ1 + λ2 < λ3 by 20–100 % of λ3): placeholders
    "allegro_hand_description/urdf/allegro_left_hand.urdf": "link 'link_11.0'.*triangle",
    "allegro_hand_description/urdf/allegro_right_hand.urdf": "link 'link_3.0'.*triangle",
    "hyq_description/robots/hyq_no_sensors.urdf": "link 'lf_foot'.*triangle",
    "pr2_description/urdf/pr2.urdf": "link 'sensor_mount_link'.*triangle",
    "romeo_description/urdf/romeo_small.urdf": "link 'RShoulderYawLink'.*triangle",
}
REAL_URDFS = sorted(
    os.path.relpath(path, example_robot_data_dir())
    for path in example_robot_data_dir().glob("**/*.urdf")
)


def test_the_real_urdf_set_is_the_one_surveyed():
    assert len(REAL_URDFS) == 69
    assert set(NOT_LOADING_BEFORE) | set(REFUSED_REAL_URDFS) <= set(REAL_URDFS)


@pytest.mark.parametrize("relative", REAL_URDFS)
def test_real_urdfs_still_load(relative):
    """Every example-robot-data URDF that loaded before still loads (and gives finite g).

    Except the physically impossible ones of :data:`REFUSED_REAL_URDFS`, refused by name.
    """
    path = Path(example_robot_data_dir(), relative)
    expected_error = NOT_LOADING_BEFORE.get(relative) or REFUSED_REAL_URDFS.get(relative)
    if expected_error is not None:
        with pytest.raises(ModelLoadError, match=expected_error):
            load_model(urdf_path=path)
        return
    loaded = load_model(urdf_path=path)
    dynamics = RobotDynamics(loaded)
    assert np.isfinite(dynamics.gravity_torques(np.zeros(dynamics.dof))).all()


def test_tolerance_separates_the_real_urdfs_from_the_refused_one():
    """The smallest PSD margin λ1/λ3 of a loading URDF's moving link is far above −tolerance.

    Margins are measured on the URDF text: min over moving links of λ_min / λ_max (moments in
    kg·m²). The rounding-level values (ICub's 1e-20 kg·m² "zeros", HyQ's −7e-17 relative) are
    far inside the tolerance; Romeo LAAS's −0.052 far outside.
    """
    romeo = ET.parse(Path(example_robot_data_dir(),
                          "romeo_description/urdf/romeo_laas_small.urdf")).getroot()
    for link in romeo.iter("link"):
        if link.get("name") == "RHipPitch_link":
            values = [float(link.find("inertial/inertia").get(key))
                      for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")]
            psd_margin, _ = principal_moment_margins(values)
            assert psd_margin == pytest.approx(-0.0519, abs=1e-4)
            assert psd_margin < -100 * INERTIA_RELATIVE_TOLERANCE
    assert INERTIA_ABSOLUTE_TOLERANCE <= 1e-12  # 1 g at 0.03 mm: no real link is that small


# ------------------------------------------------------------------ the node keeps serving

def test_a_physically_invalid_robot_description_keeps_the_old_model(ros_context):
    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    node = DynamicsNode(context=ros_context,
                        parameter_overrides=[Parameter("robot", value="ur5")])
    try:
        before = node.serving_model
        assert before is not None and before.dynamics.dof == 6
        bad = chain(uf.inertial_xml(-1.5, (1.0, 0.0, 0.0)))
        result = node.set_parameters([Parameter("robot_description", value=bad)])[0]
        assert not result.successful
        assert "link 'link2'" in result.reason and "mass" in result.reason
        assert node.serving_model is before
    finally:
        node.destroy_node()
