"""Load a robot model from a URDF string, a URDF file or an example-robot-data name.

Pure Python + Pinocchio: no rclpy import, so plain pytest can exercise it (the node layer only
hands parameters to :func:`load_model` and reports its :class:`ModelLoadError`).

Conventions: SI units, REP-103 frames. The model is fixed-base: the URDF's root link is the
world frame. Every movable joint must have one degree of freedom (revolute, continuous or
prismatic); ``planar`` and ``floating`` joints are refused with a clear error.

Example::

    >>> loaded = load_model(robot="ur5")
    >>> loaded.model.nv, loaded.independent_joint_names[0]
    (6, 'shoulder_pan_joint')
"""

from __future__ import annotations

from dataclasses import dataclass, field
import importlib.metadata
import math
import os
from pathlib import Path
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

#: example-robot-data names → URDF path relative to the package's ``robots/`` directory.
EXAMPLE_ROBOTS: dict[str, str] = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
    "kinova": "kinova_description/robots/kinova.urdf",
    "z1": "z1_description/urdf/z1.urdf",
    "talos_reduced": "talos_data/robots/talos_reduced.urdf",
    "talos_left_arm": "talos_data/robots/talos_left_arm.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
    "double_pendulum_continuous": (
        "double_pendulum_description/urdf/double_pendulum_continuous.urdf"
    ),
    "tiago": "tiago_description/robots/tiago.urdf",
    "baxter": "baxter_description/urdf/baxter.urdf",
}

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")


class ModelLoadError(ValueError):
    """A robot model could not be loaded; the message says why and what to do."""


@dataclass(frozen=True)
class MimicJoint:
    """A URDF ``<mimic>`` joint: ``q_follower = multiplier * q_leader + offset``.

    Units follow the joints: rad for revolute/continuous, m for prismatic.
    """

    name: str
    leader: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class JointLimits:
    """URDF ``<limit>`` of one joint (rad or m, rad/s or m/s, N·m or N); inf when absent."""

    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    effort: float = math.inf


@dataclass
class LoadedModel:
    """A Pinocchio model together with what the URDF says beyond Pinocchio's model.

    ``model`` is fixed-base, built with mimic joints as ordinary independent joints (their
    coupling is applied by :class:`robot_dynamics_ros.core.joint_mapping.JointLayout`), locked
    joints already removed. ``independent_joint_names`` lists the joints a user commands, in
    Pinocchio's (URDF depth-first) order: every movable joint that is neither locked nor a
    mimic follower.
    """

    name: str
    urdf_xml: str
    source: str
    model: pin.Model
    joint_types: dict[str, str]
    mimic_joints: tuple[MimicJoint, ...]
    locked_joints: dict[str, float]
    limits: dict[str, JointLimits]
    urdf_damping: dict[str, float]
    urdf_friction: dict[str, float]
    warnings: list[str] = field(default_factory=list)
    #: Every joint removed by locking, with its position: ``locked_joints`` plus the mimic
    #: followers of locked leaders (locked with them at ``multiplier·q + offset``).
    removed_joints: dict[str, float] = field(default_factory=dict)

    @property
    def movable_joint_names(self) -> tuple[str, ...]:
        """All 1-DoF joints of ``model`` (mimic followers included), in Pinocchio order."""
        return tuple(self.model.names[1:])

    @property
    def independent_joint_names(self) -> tuple[str, ...]:
        """Joints with their own coordinate: movable, not locked, not mimic followers."""
        followers = {mimic.name for mimic in self.mimic_joints}
        return tuple(name for name in self.movable_joint_names if name not in followers)


def example_robot_data_dir() -> Path:
    """Return the ``robots/`` directory of example-robot-data.

    On a ROS install the package is found through the ament index (``AMENT_PREFIX_PATH``);
    otherwise in the pip distribution's ``cmeel.prefix/share/example-robot-data``.

    :raises ModelLoadError: when neither is installed.
    """
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        marker = Path(prefix, "share/ament_index/resource_index/packages/example-robot-data")
        robots = Path(prefix, "share/example-robot-data/robots")
        if marker.exists() and robots.is_dir():
            return robots
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        distribution = None
    if distribution is not None:
        for entry in distribution.files or ():
            parts = entry.parts
            if "example-robot-data" in parts and "robots" in parts:
                index = parts.index("robots")
                robots = Path(distribution.locate_file(Path(*parts[: index + 1])))
                if robots.is_dir():
                    return robots
    raise ModelLoadError(
        "example-robot-data is not installed: install the ROS package "
        "(ros-jazzy-example-robot-data) or `pip install example-robot-data`"
    )


def available_robots() -> list[str]:
    """Names accepted by ``load_model(robot=...)`` whose URDF is installed here."""
    try:
        robots_dir = example_robot_data_dir()
    except ModelLoadError:
        return []
    return sorted(name for name, rel in EXAMPLE_ROBOTS.items() if (robots_dir / rel).is_file())


def find_example_robot_urdf(name: str) -> Path:
    """Return the URDF path of the example-robot-data robot ``name`` (e.g. ``"panda"``).

    :raises ModelLoadError: for an unknown name, listing the available ones.
    """
    if name not in EXAMPLE_ROBOTS:
        raise ModelLoadError(
            f"unknown robot name {name!r}; available: {', '.join(available_robots())}"
        )
    path = example_robot_data_dir() / EXAMPLE_ROBOTS[name]
    if not path.is_file():
        raise ModelLoadError(f"robot {name!r} is not installed here (looked for {path})")
    return path


def load_model(
    urdf_xml: str | None = None,
    urdf_path: str | os.PathLike | None = None,
    robot: str | None = None,
    locked_joints: dict[str, float] | None = None,
) -> LoadedModel:
    """Load a fixed-base robot model; the first of ``urdf_xml``, ``urdf_path``, ``robot`` set wins.

    :param urdf_xml: URDF document as a string.
    :param urdf_path: path of a URDF file.
    :param robot: example-robot-data name, see :data:`EXAMPLE_ROBOTS`.
    :param locked_joints: joint name → position (rad or m) to hold fixed; the joints are removed
        from the model (Pinocchio ``buildReducedModel``). Followers of a locked mimic leader are
        locked with it.
    :return: the :class:`LoadedModel`.
    :raises ModelLoadError: missing file, malformed XML, unknown robot name, unsupported joint
        type, unknown locked joint.
    """
    if urdf_xml:
        source = "robot_description string"
    elif urdf_path:
        path = Path(urdf_path).expanduser()
        if not path.is_file():
            raise ModelLoadError(f"URDF file not found: {path}")
        try:
            urdf_xml = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise ModelLoadError(f"cannot read URDF file {path}: {error}") from error
        source = str(path)
    elif robot:
        path = find_example_robot_urdf(robot)
        urdf_xml = path.read_text(encoding="utf-8")
        source = f"example-robot-data:{robot} ({path})"
    else:
        raise ModelLoadError(
            "no robot model given: set a URDF string, a URDF path or a robot name"
        )
    return _load_from_xml(urdf_xml, source, dict(locked_joints or {}))


def _float_attr(element: ET.Element | None, name: str, default: float) -> float:
    if element is None or element.get(name) is None:
        return default
    try:
        return float(element.get(name))
    except ValueError as error:
        raise ModelLoadError(
            f"attribute {name}={element.get(name)!r} of <{element.tag}> is not a number"
        ) from error


def _load_from_xml(urdf_xml: str, source: str, locked: dict[str, float]) -> LoadedModel:
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as error:
        raise ModelLoadError(f"malformed URDF XML ({source}): {error}") from error
    if root.tag != "robot":
        raise ModelLoadError(f"not a URDF ({source}): root element is <{root.tag}>, not <robot>")
    robot_name = root.get("name", "robot")
    warnings: list[str] = []

    joint_types: dict[str, str] = {}
    mimic_joints: list[MimicJoint] = []
    limits: dict[str, JointLimits] = {}
    damping: dict[str, float] = {}
    friction: dict[str, float] = {}
    child_links: set[str] = set()
    for joint in root.findall("joint"):
        name, joint_type = joint.get("name"), joint.get("type")
        if not name or not joint_type:
            raise ModelLoadError(f"a <joint> without name or type in {source}")
        if joint_type not in SUPPORTED_JOINT_TYPES:
            raise ModelLoadError(
                f"joint {name!r} has unsupported type {joint_type!r} (supported: "
                f"{', '.join(SUPPORTED_JOINT_TYPES)}; the model is fixed-base)"
            )
        joint_types[name] = joint_type
        child = joint.find("child")
        if child is not None:
            child_links.add(child.get("link", ""))
        if joint_type == "fixed":
            continue
        limit = joint.find("limit")
        lower = _float_attr(limit, "lower", -math.inf)
        upper = _float_attr(limit, "upper", math.inf)
        if joint_type == "continuous":
            lower, upper = -math.inf, math.inf
        limits[name] = JointLimits(
            lower,
            upper,
            _float_attr(limit, "velocity", math.inf) or math.inf,
            _float_attr(limit, "effort", math.inf) or math.inf,
        )
        dynamics = joint.find("dynamics")
        damping[name] = _float_attr(dynamics, "damping", 0.0)
        friction[name] = _float_attr(dynamics, "friction", 0.0)
        mimic = joint.find("mimic")
        if mimic is not None:
            mimic_joints.append(
                MimicJoint(
                    name,
                    mimic.get("joint", ""),
                    _float_attr(mimic, "multiplier", 1.0),
                    _float_attr(mimic, "offset", 0.0),
                )
            )
    movable = [name for name, kind in joint_types.items() if kind != "fixed"]
    for mimic in mimic_joints:
        if mimic.leader not in movable:
            raise ModelLoadError(
                f"mimic joint {mimic.name!r} follows {mimic.leader!r}, "
                "which is not a movable joint"
            )
        if mimic.leader in {other.name for other in mimic_joints}:
            raise ModelLoadError(f"mimic joint {mimic.name!r} follows another mimic joint")
    for link in root.findall("link"):
        link_name = link.get("name", "")
        inertial = link.find("inertial")
        mass = _float_attr(inertial.find("mass") if inertial is not None else None, "value", 0.0)
        if link_name in child_links and (inertial is None or mass <= 0.0):
            warnings.append(f"link {link_name!r} has no inertia (massless)")

    try:
        model = pin.buildModelFromXML(urdf_xml)
    except Exception as error:  # Pinocchio raises ValueError/RuntimeError with its own text.
        raise ModelLoadError(f"Pinocchio cannot build the model ({source}): {error}") from error
    for joint_id in range(1, model.njoints):
        if model.joints[joint_id].nv != 1:
            raise ModelLoadError(
                f"joint {model.names[joint_id]!r} has {model.joints[joint_id].nv} DoF; "
                "only 1-DoF joints are supported"
            )

    removed: dict[str, float] = {}
    if locked:
        model, removed = _lock_joints(model, locked, mimic_joints)
        mimic_joints = [mimic for mimic in mimic_joints if mimic.name in model.names]
    return LoadedModel(
        name=robot_name,
        urdf_xml=urdf_xml,
        source=source,
        model=model,
        joint_types=joint_types,
        mimic_joints=tuple(mimic_joints),
        locked_joints=locked,
        limits=limits,
        urdf_damping=damping,
        urdf_friction=friction,
        warnings=warnings,
        removed_joints=removed,
    )


def _lock_joints(
    model: pin.Model, locked: dict[str, float], mimic_joints: list[MimicJoint]
) -> tuple[pin.Model, dict[str, float]]:
    unknown = sorted(name for name in locked if not model.existJointName(name))
    if unknown:
        raise ModelLoadError(f"locked_joints names unknown to the model: {', '.join(unknown)}")
    for name, value in locked.items():
        if not math.isfinite(value):
            raise ModelLoadError(f"locked joint {name!r} has a non-finite position {value}")
    positions = dict(locked)
    for mimic in mimic_joints:
        if mimic.leader in positions and mimic.name not in positions:
            positions[mimic.name] = mimic.multiplier * positions[mimic.leader] + mimic.offset
        if mimic.name in positions and mimic.leader not in positions:
            raise ModelLoadError(
                f"cannot lock mimic joint {mimic.name!r} alone: lock its leader {mimic.leader!r}"
            )
    reference = pin.neutral(model)
    for name, value in positions.items():
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 2:
            reference[joint.idx_q : joint.idx_q + 2] = (math.cos(value), math.sin(value))
        else:
            reference[joint.idx_q] = value
    joint_ids = sorted(model.getJointId(name) for name in positions)
    return pin.buildReducedModel(model, joint_ids, np.asarray(reference)), positions
