"""Read link inertials from a URDF and write a calibrated copy of it (no ROS, no Pinocchio).

:func:`calibrated_urdf` returns the input document with the same elements in the same order
(comments kept), where only

* ``<link><inertial>`` of the given links is replaced: ``<origin xyz="c" rpy="0 0 0"/>`` (the
  centre of mass in the link frame, m), ``<mass value="m"/>`` (kg) and the full inertia tensor
  about the centre of mass in the link axes (kg·m²), and
* ``<joint><dynamics damping="b" friction="f"/>`` of the given joints (N·m·s/rad and N·m; N·s/m
  and N for prismatic joints) is set, created when absent, other attributes kept.

Numbers are written with 12 significant digits (repr-exact enough for double round trips to
~1e-12 relative). The result loads with :func:`robot_dynamics_ros.core.model_loading.load_model`
and with Pinocchio's own parser.

Example (the planar 2R of :func:`~robot_dynamics_ros.core.example_models.planar_2r_urdf` with
link 2 recalibrated to 1.5 kg at 0.9 m and friction on joint 2; horizontal, its gravity torques
become ``g = [9.81·(1·1 + 1.5·1.9), 9.81·1.5·0.9]`` N·m)::

    >>> from robot_dynamics_ros.core.dynamics import RobotDynamics
    >>> link2 = (1.5, (0.9, 0.0, 0.0), np.zeros((3, 3)))  # kg, m, kg·m² (a point mass)
    >>> text = calibrated_urdf(planar_2r_urdf(), {"link2": link2}, {"joint2": (0.1, 0.2)})
    >>> mass, com, inertia = link_inertial(text, "link2")
    >>> mass, com.tolist()
    (1.5, [0.9, 0.0, 0.0])
    >>> loaded = load_model(urdf_xml=text)
    >>> loaded.urdf_damping["joint2"], loaded.urdf_friction["joint2"]
    (0.1, 0.2)
    >>> RobotDynamics(loaded).gravity_torques([0.0, 0.0]).round(6).tolist()
    [37.7685, 13.2435]
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET  # noqa: N817

import numpy as np


def _floats(text: str | None, count: int) -> np.ndarray:
    if not text:
        return np.zeros(count)
    values = np.array([float(x) for x in text.split()])
    if values.size != count:
        raise ValueError(f"expected {count} numbers, got {text!r}")
    return values


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation matrix of URDF roll-pitch-yaw angles (rad): ``Rz(y)·Ry(p)·Rx(r)``."""
    roll, pitch, yaw = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def link_inertial(urdf_xml: str, link: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, centre of mass m, inertia about it kg·m²) of ``link``, in the link frame.

    A link without ``<inertial>`` reads as mass 0 at the origin with zero inertia.

    :raises ValueError: no such link.
    """
    root = ET.fromstring(urdf_xml)
    element = next((item for item in root.findall("link") if item.get("name") == link), None)
    if element is None:
        raise ValueError(f"URDF has no link {link!r}")
    inertial = element.find("inertial")
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    origin = inertial.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3)
    rotation = rpy_matrix(_floats(origin.get("rpy") if origin is not None else None, 3))
    mass_element = inertial.find("mass")
    mass = float(mass_element.get("value", 0.0)) if mass_element is not None else 0.0
    tensor = inertial.find("inertia")
    get = (lambda key: float(tensor.get(key, 0.0))) if tensor is not None else (lambda key: 0.0)
    local = np.array([[get("ixx"), get("ixy"), get("ixz")],
                      [get("ixy"), get("iyy"), get("iyz")],
                      [get("ixz"), get("iyz"), get("izz")]])
    return mass, xyz, rotation @ local @ rotation.T


def _number(value: float) -> str:
    return f"{float(value):.12g}"


def calibrated_urdf(urdf_xml: str, inertials: dict, joint_dynamics: dict) -> str:
    """The URDF with new inertials and joint dynamics (see the module docstring).

    :param inertials: link name → (mass kg, com (3,) m, inertia about the com (3, 3) kg·m²),
        in the link frame.
    :param joint_dynamics: joint name → (damping, friction).
    :raises ValueError: a named link or joint is not in the URDF.
    """
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(urdf_xml, parser=parser)
    links = {item.get("name"): item for item in root.findall("link")}
    joints = {item.get("name"): item for item in root.findall("joint")}
    missing = sorted(set(inertials) - set(links)) + sorted(set(joint_dynamics) - set(joints))
    if missing:
        raise ValueError(f"not in the URDF: {', '.join(missing)}")
    for name, (mass, com, inertia) in inertials.items():
        link = links[name]
        inertial = link.find("inertial")
        if inertial is None:
            inertial = ET.SubElement(link, "inertial")
        for child in list(inertial):
            inertial.remove(child)
        inertial.text = inertial.text or None
        ET.SubElement(inertial, "origin", xyz=" ".join(_number(x) for x in com), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=_number(mass))
        tensor = np.asarray(inertia, dtype=float)
        ET.SubElement(inertial, "inertia", ixx=_number(tensor[0, 0]), ixy=_number(tensor[0, 1]),
                      ixz=_number(tensor[0, 2]), iyy=_number(tensor[1, 1]),
                      iyz=_number(tensor[1, 2]), izz=_number(tensor[2, 2]))
    for name, (damping, friction) in joint_dynamics.items():
        joint = joints[name]
        dynamics = joint.find("dynamics")
        if dynamics is None:
            dynamics = ET.SubElement(joint, "dynamics")
        dynamics.set("damping", _number(damping))
        dynamics.set("friction", _number(friction))
    ET.indent(root, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
