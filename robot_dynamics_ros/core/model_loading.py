"""Load a robot model from a URDF string, a URDF file or an example-robot-data name.

Pure Python + Pinocchio: no rclpy import, so plain pytest can exercise it (the node layer only
hands parameters to :func:`load_model` and reports its :class:`ModelLoadError`).

Conventions: SI units, REP-103 frames. The model is fixed-base: the URDF's root link is the
world frame. Every movable joint must have one degree of freedom (revolute, continuous or
prismatic); ``planar`` and ``floating`` joints are refused with a clear error.

Physically invalid URDFs are refused (:class:`ModelLoadError` naming the link or joint): a
negative or non-finite mass or inertia on any link; on a link that moves (one with a movable
joint between it and the root) an inertia that is not positive semi-definite (see
:func:`robot_dynamics_ros.core.payload.rigid_body_problem`, the same check as for payloads);
or breaks the triangle inequality of principal moments (no rigid body has such an inertia:
a placeholder or a typo, e.g. the PR2's sensor_mount_link; fix the URDF); no mass on any
moving link; negative or NaN damping, friction, effort or velocity limits. Links rigidly fixed
to the root are attached to the world by Pinocchio and never enter a torque, so their inertia
is not checked beyond finiteness and sign. Loaded with a warning instead: a movable joint that
moves no mass, and ``effort="0"``, which example-robot-data writes (always with
``velocity="0"``) for "not specified" and which is taken as no limit.

Size: at most :data:`MAX_JOINTS` movable joints, :data:`MAX_URDF_BYTES` of URDF text and
:data:`MAX_LINK_DEPTH` links from the root to the deepest one, all refused before anything big
is built (the text before it is read or parsed, the depth before Pinocchio sees the URDF).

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
import stat
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from robot_dynamics_ros.core.listing import listed
from robot_dynamics_ros.core.payload import rigid_body_problem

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

#: Most movable joints a URDF may have. Memory of a model grows with the cube of its joint
#: count: every ``pinocchio.Data`` (one per :class:`~robot_dynamics_ros.core.dynamics.
#: RobotDynamics`, one per batch thread) holds four nv×nv×nv tensors of second-order RNEA
#: derivatives, 32·nv³ bytes: 103 MiB at 150, 864 MiB at 300, 30 GiB at 1000 joints
#: (``bench/model_size.py``). 150 is 1.5 times the largest robot of example-robot-data (TIAGo
#: dual, 101 movable joints). Counted on the URDF, before locking.
MAX_JOINTS = 150
#: Longest URDF text accepted (bytes of a file, characters of a string): 80 times the largest
#: URDF of example-robot-data (tiago_dual.urdf, 206 KiB); a 150-joint chain is ~110 KiB.
MAX_URDF_BYTES = 16 * 2**20
#: Most links on one path from the root (the root is depth 0). Pinocchio's URDF parser
#: recurses once per link: a chain of ~4000 fixed links (520 KiB, one movable joint, inside
#: both limits above) crashed the process with SIGSEGV on its stack (found by a hostile
#: review: any peer publishing it on robot_description killed the node). Real robots are a
#: few tens of links deep (TIAGo and TIAGo dual: 21, the deepest of example-robot-data);
#: 1000 leaves room, and a margin of 4 to the crash.
MAX_LINK_DEPTH = 1000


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
    """URDF ``<limit>`` of one joint (rad or m, rad/s or m/s, N·m or N).

    inf when absent; also for ``effort="0"`` / ``velocity="0"``, which example-robot-data
    writes for "not specified" (the loader adds a warning for the effort).
    """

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
    :raises ModelLoadError: missing file, a directory or device instead of a file, a URDF
        bigger than :data:`MAX_URDF_BYTES` or with more than :data:`MAX_JOINTS` movable joints,
        malformed XML, unknown robot name, unsupported joint type, unknown locked joint, a
        physically invalid link or joint (see the module docstring).
    """
    if urdf_xml:
        source = "robot_description string"
        if len(urdf_xml) > MAX_URDF_BYTES:
            raise ModelLoadError(
                f"URDF text too big ({source}): {len(urdf_xml)} characters, more than "
                f"MAX_URDF_BYTES = {MAX_URDF_BYTES}"
            )
    elif urdf_path:
        try:
            path = Path(urdf_path).expanduser()
        except RuntimeError as error:  # ~user of an unknown user
            raise ModelLoadError(f"cannot expand URDF path {urdf_path}: {error}") from error
        urdf_xml = read_urdf_file(path)
        source = str(path)
    elif robot:
        path = find_example_robot_urdf(robot)
        urdf_xml = read_urdf_file(path)
        source = f"example-robot-data:{robot} ({path})"
    else:
        raise ModelLoadError(
            "no robot model given: set a URDF string, a URDF path or a robot name"
        )
    return _load_from_xml(urdf_xml, source, dict(locked_joints or {}))


def read_urdf_file(path: Path) -> str:
    """Return the text of the URDF file ``path``, checked to be a regular file of sane size.

    :raises ModelLoadError: the path does not exist, is a directory, is not a regular file (a
        device such as ``/dev/zero``, a FIFO, a socket), is bigger than
        :data:`MAX_URDF_BYTES` (checked before reading), or is not readable UTF-8.
    """
    try:
        status = path.stat()
    except FileNotFoundError:
        raise ModelLoadError(f"URDF file not found: {path}") from None
    except OSError as error:
        raise ModelLoadError(f"cannot read URDF file {path}: {error}") from error
    if stat.S_ISDIR(status.st_mode):
        raise ModelLoadError(f"URDF path {path} is a directory, not a URDF file")
    if not stat.S_ISREG(status.st_mode):
        raise ModelLoadError(
            f"URDF path {path} is not a regular file (a device, FIFO or socket)"
        )
    if status.st_size > MAX_URDF_BYTES:
        raise ModelLoadError(
            f"URDF file {path} is too big: {status.st_size} bytes, more than "
            f"MAX_URDF_BYTES = {MAX_URDF_BYTES}"
        )
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_URDF_BYTES + 1)  # the file may have grown since stat
        if len(data) > MAX_URDF_BYTES:
            raise ModelLoadError(
                f"URDF file {path} is too big: more than MAX_URDF_BYTES = {MAX_URDF_BYTES}"
            )
        return data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ModelLoadError(f"cannot read URDF file {path}: {error}") from error


def _float_attr(element: ET.Element | None, name: str, default: float) -> float:
    if element is None or element.get(name) is None:
        return default
    try:
        return float(element.get(name))
    except ValueError as error:
        raise ModelLoadError(
            f"attribute {name}={element.get(name)!r} of <{element.tag}> is not a number"
        ) from error


def _non_negative_attr(element: ET.Element | None, name: str, default: float, owner: str,
                       unit: str, allow_inf: bool = False) -> float:
    """A numeric attribute that must be >= 0 (and finite unless ``allow_inf``: limits)."""
    value = _float_attr(element, name, default)
    if math.isnan(value) or value < 0.0 or (math.isinf(value) and not allow_inf):
        bound = ">= 0" if allow_inf else "finite and >= 0"
        raise ModelLoadError(f"{owner}: {name} must be {bound} {unit}, got {value}")
    return value


def link_inertials(root: ET.Element) -> dict[str, tuple[float, tuple[float, ...]] | None]:
    """Per link of a parsed URDF: mass (kg) and ``(ixx, ixy, ixz, iyy, iyz, izz)`` (kg·m²).

    The inertia is about the centre of mass in the ``<inertial>`` frame; None for a link
    without ``<inertial>``.
    """
    inertials: dict[str, tuple[float, tuple[float, ...]] | None] = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            inertials[link.get("name", "")] = None
            continue
        inertia = inertial.find("inertia")
        inertials[link.get("name", "")] = (
            _float_attr(inertial.find("mass"), "value", 0.0),
            tuple(_float_attr(inertia, key, 0.0)
                  for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")),
        )
    return inertials


@dataclass
class LinkTree:
    """The links of a URDF in breadth-first order from the root(s).

    ``moving[link]``: a movable joint lies between the link and the root; ``entering[link]``:
    (name, type) of its parent joint; ``parent_of[link]``: its parent link.
    """

    order: list[str]
    moving: dict[str, bool]
    entering: dict[str, tuple[str, str]]
    parent_of: dict[str, str]
    #: link → [(joint name, joint type, child link)]
    children: dict[str, list[tuple[str, str, str]]]
    #: Links on the longest path from a root, less one (a lone root: 0).
    depth: int = 0


def link_tree(root: ET.Element) -> LinkTree:
    """Walk the link tree of a parsed URDF from its root link(s)."""
    children: dict[str, list[tuple[str, str, str]]] = {}
    child_links: set[str] = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            child_links.add(child.get("link", ""))
            children.setdefault(parent.get("link", ""), []).append(
                (joint.get("name", ""), joint.get("type", ""), child.get("link", "")))
    links = [link.get("name", "") for link in root.findall("link")]
    tree = LinkTree([name for name in links if name not in child_links], {}, {}, {}, children)
    tree.moving = {name: False for name in tree.order}
    depth_of = dict.fromkeys(tree.order, 0)
    for link_name in tree.order:  # grows while iterated: a breadth-first walk
        for joint_name, joint_type, child in children.get(link_name, ()):
            if child in tree.moving:
                continue  # a second parent or a cycle: Pinocchio refuses it later
            tree.moving[child] = tree.moving[link_name] or joint_type != "fixed"
            tree.entering[child] = (joint_name, joint_type)
            tree.parent_of[child] = link_name
            depth_of[child] = depth_of[link_name] + 1
            tree.order.append(child)
    tree.depth = max(depth_of.values(), default=0)
    return tree


def _check_links(root: ET.Element, has_movable: bool, source: str) -> list[str]:
    """Refuse physically invalid links; return the warnings about the others.

    A link *moves* when a movable joint lies between it and the root. Refused: a negative or
    non-finite mass or inertia on any link, an inertia that is not positive semi-definite on a
    moving link or one that breaks the triangle inequality, no mass on any moving link. Warned
    about: a movable joint whose child subtree carries no mass (its row and column of ``M(q)``
    are zero). Links without ``<inertial>`` under fixed joints (tool0,
    flange, optical frames) are plain frames: no warning.
    """
    inertials = link_inertials(root)
    for link_name, inertial in inertials.items():
        if inertial is None:
            continue
        problem = rigid_body_problem(inertial[0], inertial[1])
        if problem is not None and problem[0] in ("mass", "non_finite_inertia"):
            raise ModelLoadError(f"link {link_name!r} ({source}): {problem[1]}")
    tree = link_tree(root)
    if tree.depth > MAX_LINK_DEPTH:
        raise ModelLoadError(
            f"URDF ({source}) is {tree.depth} links deep, more than MAX_LINK_DEPTH = "
            f"{MAX_LINK_DEPTH} (Pinocchio's parser recurses once per link)")
    order, moving, entering, parent_of = tree.order, tree.moving, tree.entering, tree.parent_of
    warnings: list[str] = []
    for link_name in order:
        inertial = inertials.get(link_name)
        if not moving[link_name] or inertial is None:
            continue
        problem = rigid_body_problem(inertial[0], inertial[1])
        if problem is None:
            continue
        raise ModelLoadError(f"link {link_name!r} ({source}): {problem[1]}")
    own_mass = {name: (inertials.get(name) or (0.0,))[0] for name in order}
    if has_movable and not any(own_mass[name] > 0.0 for name in order if moving[name]):
        raise ModelLoadError(
            f"no link moved by a joint has mass ({source}): every torque would be zero; "
            "give the moving links an <inertial>"
        )
    subtree_mass = dict(own_mass)
    for link_name in reversed(order):  # children before parents
        if link_name in parent_of:
            subtree_mass[parent_of[link_name]] += subtree_mass[link_name]
    for link_name in order:
        joint = entering.get(link_name)
        if joint is not None and joint[1] != "fixed" and subtree_mass[link_name] <= 0.0:
            warnings.append(
                f"joint {joint[0]!r} moves no mass: link {link_name!r} and the links below it "
                "have no inertia (massless; forward dynamics will refuse this model)"
            )
    return warnings


def _load_from_xml(urdf_xml: str, source: str, locked: dict[str, float]) -> LoadedModel:
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError as error:
        raise ModelLoadError(f"malformed URDF XML ({source}): {error}") from error
    if root.tag != "robot":
        raise ModelLoadError(f"not a URDF ({source}): root element is <{root.tag}>, not <robot>")
    robot_name = root.get("name", "robot")
    warnings: list[str] = []

    joints = root.findall("joint")
    movable_count = sum(1 for joint in joints if joint.get("type") != "fixed")
    if movable_count > MAX_JOINTS:
        raise ModelLoadError(
            f"URDF ({source}) has {movable_count} movable joints, more than MAX_JOINTS = "
            f"{MAX_JOINTS} (memory grows with the cube of the joint count)"
        )

    joint_types: dict[str, str] = {}
    mimic_joints: list[MimicJoint] = []
    limits: dict[str, JointLimits] = {}
    damping: dict[str, float] = {}
    friction: dict[str, float] = {}
    effort_unspecified: list[str] = []
    for joint in joints:
        name, joint_type = joint.get("name"), joint.get("type")
        if not name or not joint_type:
            raise ModelLoadError(f"a <joint> without name or type in {source}")
        if joint_type not in SUPPORTED_JOINT_TYPES:
            raise ModelLoadError(
                f"joint {name!r} has unsupported type {joint_type!r} (supported: "
                f"{', '.join(SUPPORTED_JOINT_TYPES)}; the model is fixed-base)"
            )
        joint_types[name] = joint_type
        if joint_type == "fixed":
            continue
        limit = joint.find("limit")
        lower = _float_attr(limit, "lower", -math.inf)
        upper = _float_attr(limit, "upper", math.inf)
        if joint_type == "continuous":
            lower, upper = -math.inf, math.inf
        effort = _non_negative_attr(limit, "effort", math.inf, f"joint {name!r}", "N·m or N",
                                    allow_inf=True)
        velocity = _non_negative_attr(limit, "velocity", math.inf, f"joint {name!r}",
                                      "rad/s or m/s", allow_inf=True)
        if limit is not None and effort == 0.0:
            effort_unspecified.append(name)
        # 0 is example-robot-data's "not specified" (always effort="0" velocity="0"): no limit.
        limits[name] = JointLimits(lower, upper, velocity or math.inf, effort or math.inf)
        dynamics = joint.find("dynamics")
        damping[name] = _non_negative_attr(dynamics, "damping", 0.0, f"joint {name!r}",
                                           "N·m·s/rad or N·s/m")
        friction[name] = _non_negative_attr(dynamics, "friction", 0.0, f"joint {name!r}",
                                            "N·m or N")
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
    if effort_unspecified:
        warnings.append(
            f"effort=\"0\" in the URDF for {', '.join(effort_unspecified)}: taken as "
            "\"not specified\", these torques are not clamped"
        )
    warnings += _check_links(root, bool(movable), source)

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
        raise ModelLoadError(f"locked_joints names unknown to the model: {listed(unknown)}")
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
