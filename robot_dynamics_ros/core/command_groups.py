"""Command groups: one torque vector per controller, in each controller's joint order (no ROS).

A robot with several effort controllers (e.g. one ``JointGroupEffortController`` per arm of a
dual-arm robot) needs the model's torques split into one ``Float64MultiArray`` per controller,
each in exactly that controller's ``joints`` order. The parameters name the groups::

    command_groups:
      left_arm: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
      right_arm: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]

(ROS flattens that to ``command_groups.left_arm`` etc.). :class:`CommandGroups` checks the
groups against the model once and precomputes an index array per group, so splitting a torque
vector is one numpy gather per group on the message path.

Example::

    >>> groups = CommandGroups({"arm": ["j2", "j1"]}, joint_names=("j1", "j2", "j3"))
    >>> groups.split(np.array([10.0, 20.0, 30.0]))["arm"]
    array([20., 10.])
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
import re

import numpy as np

from robot_dynamics_ros.core.listing import listed, shown
from robot_dynamics_ros.core.model_loading import LoadedModel
from robot_dynamics_ros.core.tool_presets import flatten_parameters

#: A group name becomes a topic name token (``~/gravity/command/<group>``).
GROUP_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


class CommandGroupError(ValueError):
    """The command groups do not fit the model; the message names every bad group and joint."""


@dataclass(frozen=True)
class CommandGroup:
    """One group: its joints in command order and their indices in the model's joint vector."""

    name: str
    joint_names: tuple[str, ...]
    #: ``indices[k]`` is the position of ``joint_names[k]`` in the independent joint vector.
    indices: np.ndarray


def parse_command_groups(parameters: Mapping[str, object],
                         prefix: str = "command_groups") -> dict[str, tuple[str, ...]]:
    """Group name → joint names from flattened (``command_groups.left_arm``) or nested names.

    Other parameters are ignored. Keys deeper than ``<prefix>.<group>`` are refused.

    :raises CommandGroupError: a key ``<prefix>.<group>.<more>``, or a value that is not a list
        of joint names.
    """
    groups: dict[str, tuple[str, ...]] = {}
    for key, value in flatten_parameters(parameters).items():
        if not key.startswith(prefix + "."):
            continue
        name = key[len(prefix) + 1:]
        if "." in name:
            raise CommandGroupError(f"parameter {key!r} is not {prefix}.<group>")
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable) or not all(
            isinstance(joint, str) for joint in value
        ):
            raise CommandGroupError(f"{key} must be a list of joint names, got {shown(value)}")
        groups[name] = tuple(value)
    return groups


class CommandGroups:
    """Checked command groups of one model, with an index array per group.

    :param groups: group name → joint names in the controller's order (the mapping's order is
        kept: it is the order the outputs are created in).
    :param joint_names: the model's independent joints, the order of the torque vectors
        (``RobotDynamics.joint_names``).
    :param derived_joints: joint name → why it cannot be commanded (mimic followers, locked
        joints): named in the error instead of "unknown".
    :raises CommandGroupError: a group name that is not a topic token, an empty group, a joint
        listed twice in one group, a joint the model does not have or cannot command. Every
        problem of every group is in the one message. A joint may be in several groups.
    """

    def __init__(self, groups: Mapping[str, Sequence[str]], joint_names: Sequence[str],
                 derived_joints: Mapping[str, str] | None = None):
        self.joint_names = tuple(joint_names)
        index_of = {name: index for index, name in enumerate(self.joint_names)}
        derived = dict(derived_joints or {})
        problems: list[str] = []
        checked: dict[str, CommandGroup] = {}
        for name, members in groups.items():
            members = tuple(members)
            problems_before = len(problems)
            if not GROUP_NAME.match(name):
                problems.append(f"group name {name!r} must start with a letter and hold only "
                                "letters, digits and '_'")
            if not members:
                problems.append(f"group {name!r} is empty")
                continue
            duplicates = sorted({joint for joint in members if members.count(joint) > 1})
            if duplicates:
                problems.append(f"group {name!r} lists {listed(duplicates)} more than once")
            for joint in members:
                if joint in index_of:
                    continue
                if joint in derived:
                    problems.append(f"group {name!r}: {joint} is {derived[joint]}, "
                                    "not a commanded joint")
                else:
                    problems.append(f"group {name!r}: {joint} is not a joint of the model")
            if len(problems) == problems_before:
                checked[name] = CommandGroup(
                    name, members, np.array([index_of[joint] for joint in members],
                                            dtype=np.intp))
        if problems:
            raise CommandGroupError(
                "; ".join(problems) + f" (model joints: {', '.join(self.joint_names)})"
            )
        self.groups: dict[str, CommandGroup] = checked

    @classmethod
    def for_model(cls, groups: Mapping[str, Sequence[str]],
                  loaded: LoadedModel) -> CommandGroups:
        """Groups of a loaded model: its independent joints, mimic followers and locked named."""
        derived = {joint: "locked" for joint in loaded.removed_joints}
        derived.update({mimic.name: f"a mimic follower of {mimic.leader}"
                        for mimic in loaded.mimic_joints})
        return cls(groups, loaded.independent_joint_names, derived)

    @property
    def names(self) -> tuple[str, ...]:
        """Group names, in the order they were given."""
        return tuple(self.groups)

    def split(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """Group name → ``vector`` (one value per model joint, e.g. torques) in group order."""
        vector = np.asarray(vector)
        if vector.shape[-1:] != (len(self.joint_names),):
            raise CommandGroupError(
                f"vector must have {len(self.joint_names)} values, got shape {vector.shape}"
            )
        return {name: vector[..., group.indices] for name, group in self.groups.items()}
