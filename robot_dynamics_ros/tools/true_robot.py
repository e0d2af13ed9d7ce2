"""A "true" robot for calibration demos and tests: the nominal URDF with perturbed dynamics.

:func:`perturbed_urdf` scales every link mass by ``1 + δ`` (δ uniform in ±``mass_error``),
shifts its centre of mass by up to ``com_error`` metres per axis, scales its inertia about the
centre of mass by a factor in ``1 ± inertia_error`` and rotates it by up to 0.2 rad (both keep
the tensor positive definite and within the triangle inequality), and sets joint friction:
viscous ``viscous_fraction`` and Coulomb ``coulomb_fraction`` of the joint's effort limit (N·m
per rad/s, N·m), each times a factor uniform in [0.5, 1.5]. Massless links stay massless.
Deterministic in ``seed``. No ROS.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET  # noqa: N817

import numpy as np

from robot_dynamics_ros.core.urdf_writer import calibrated_urdf, link_inertial, rpy_matrix


def perturbed_urdf(urdf_xml: str, seed: int = 0, mass_error: float = 0.15,
                   com_error: float = 0.02, inertia_error: float = 0.3,
                   viscous_fraction: float = 0.02, coulomb_fraction: float = 0.03,
                   default_effort: float = 50.0) -> str:
    """The perturbed URDF (see the module docstring)."""
    rng = np.random.default_rng(seed)
    root = ET.fromstring(urdf_xml)
    inertials = {}
    for link in root.findall("link"):
        name = link.get("name")
        mass, com, inertia = link_inertial(urdf_xml, name)
        if mass <= 0.0:
            continue
        rotation = rpy_matrix(rng.uniform(-0.2, 0.2, 3))
        scale = 1.0 + rng.uniform(-inertia_error, inertia_error)
        inertials[name] = (mass * (1.0 + rng.uniform(-mass_error, mass_error)),
                           com + rng.uniform(-com_error, com_error, 3),
                           scale * rotation @ inertia @ rotation.T)
    friction = {}
    for joint in root.findall("joint"):
        if joint.get("type") == "fixed" or joint.find("mimic") is not None:
            continue
        limit = joint.find("limit")
        effort = float(limit.get("effort", 0.0)) if limit is not None else 0.0
        effort = effort if effort > 0.0 and math.isfinite(effort) else default_effort
        friction[joint.get("name")] = (viscous_fraction * effort * rng.uniform(0.5, 1.5),
                                       coulomb_fraction * effort * rng.uniform(0.5, 1.5))
    return calibrated_urdf(urdf_xml, inertials, friction)
