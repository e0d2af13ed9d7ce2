"""rclpy side of the parameter table: descriptors and declaration from :class:`ParamSpec` rows.

The table and its validation are ROS-free (:mod:`robot_dynamics_ros.server.settings`); this
module only turns specs into ``ParameterDescriptor`` objects and declares them on a node,
working around rclpy's empty-list trap (an empty-list default is typed BYTE_ARRAY, which then
refuses every string or double list).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
import re

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from robot_dynamics_ros.server.settings import (
    USER_NAMED_PARAMETERS,
    USER_NAMED_PREFIXES,
    ParamSpec,
    SettingsError,
    is_user_named,
)


def parameter_type(spec: ParamSpec) -> Parameter.Type:
    """Rclpy's ``Parameter.Type`` of a spec (same numbering as the ROS-free ParamType)."""
    return Parameter.Type(spec.type.value)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The rcl ``ParameterDescriptor`` of a spec (``step=0.0``: no snapping of float values)."""
    result = ParameterDescriptor(name=spec.name, type=spec.type.value,
                                 description=spec.description, read_only=spec.read_only)
    if spec.float_range is not None:
        result.floating_point_range = [FloatingPointRange(
            from_value=spec.float_range[0], to_value=spec.float_range[1], step=0.0)]
    if spec.int_range is not None:
        result.integer_range = [IntegerRange(from_value=spec.int_range[0],
                                             to_value=spec.int_range[1], step=1)]
    if spec.choices is not None:
        result.additional_constraints = "one of: " + ", ".join(spec.choices)
    return result


def declare_from_spec(node: Node, spec: ParamSpec) -> None:
    """Declare one parameter from its spec; empty lists are declared with the spec's type.

    (rclpy would type an empty-list default as BYTE_ARRAY and then refuse every string list.)
    An empty list given for it (``torque_offsets: []`` in a params file, as ``ros2 param
    dump`` writes, or ``-p torque_offsets:=[]``) reaches rclpy untyped, PARAMETER_NOT_SET: it
    becomes an empty list of the spec's type, as meant.

    :raises SettingsError: an untyped value for a parameter that is not a list.
    """
    if isinstance(spec.default, list) and not spec.default:
        declared = node.declare_parameter(spec.name, parameter_type(spec), descriptor(spec))
    else:
        declared = node.declare_parameter(spec.name, spec.default, descriptor(spec))
    if declared.type_ != Parameter.Type.NOT_SET:
        return
    if not spec.type.name.endswith("_ARRAY"):
        raise SettingsError(f"{spec.name}: no value given (an empty list or null); it takes a "
                            f"{spec.type.name.lower()}")
    if not spec.read_only:  # read-only: stays unset, which its reader takes as empty
        node.set_parameters([Parameter(spec.name, parameter_type(spec), [])])


class AcceptsUntypedOverrides:
    """Node mixin: an empty list among the overrides does not stop the node being created.

    For a node created with ``automatically_declare_parameters_from_overrides=True``. rcl
    cannot tell the type of ``[]`` in a params file or a ``-p``: the override is
    PARAMETER_NOT_SET, and rclpy's automatic declaration of it raised ValueError ("Cannot
    declare a statically typed parameter with default value of type PARAMETER_NOT_SET") from
    ``Node.__init__``: a traceback instead of a start, for any file ``ros2 param dump`` wrote
    (found by a new-user walkthrough). Such an override is declared dynamically typed here;
    :func:`take_overrides` takes it back and :func:`declare_from_spec` gives it its type.
    """

    def declare_parameters(self, namespace, parameters, ignore_override=False):
        """``Node.declare_parameters``, with untyped (None) values declared dynamically typed."""
        untyped = ParameterDescriptor(dynamic_typing=True)
        return super().declare_parameters(namespace, [
            (item[0], None, untyped) if len(item) == 3 and item[1] is None else item
            for item in parameters], ignore_override)


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> None:
    """Declare every spec of ``specs`` on ``node`` (see :func:`declare_from_spec`)."""
    for spec in specs:
        declare_from_spec(node, spec)


def parameter_values(node: Node, specs: Iterable[ParamSpec]) -> dict:
    """The current value of every parameter of ``specs``: name → Python value."""
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}


#: Parameters rclpy declares on every node itself; never undeclared here (nor read-only ones).
RCLPY_OWN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
#: Overrides that rclpy declares later itself (QoSOverridingOptions on create_subscription).
RCLPY_LATER_PREFIXES = ("qos_overrides.",)
#: The documented spec of each user-named pattern (``tools.<name>.mass`` ...).
USER_NAMED_SPECS = {spec.name: spec for spec in USER_NAMED_PARAMETERS}


def user_named_pattern(name: str) -> str:
    """``tools.gripper.mass`` → ``tools.<name>.mass``; ``command_groups.left`` → ``…<group>``."""
    if name.startswith("command_groups."):
        return "command_groups.<group>"
    return "tools.<name>." + name.rsplit(".", 1)[-1]


def take_overrides(node: Node) -> dict[str, Parameter]:
    """Undeclare and return every parameter declared so far (except rclpy's own).

    rclpy has no public accessor for a node's parameter overrides (``--ros-args -p``, params
    files, ``parameter_overrides=``); the public way to see them is to create the node with
    ``automatically_declare_parameters_from_overrides=True``, which declares each one without
    a descriptor. This takes them back so that :func:`declare_parameters` can declare the
    table's parameters with their descriptors (the override values still apply) and
    :func:`declare_user_named` the user-named ones. A node created without that flag has
    nothing declared here: it simply gets no user-named parameters.
    """
    taken = {}
    for name, parameter in node.get_parameters_by_prefix("").items():
        if name in RCLPY_OWN_PARAMETERS or node.describe_parameter(name).read_only:
            continue
        taken[name] = parameter
        node.undeclare_parameter(name)
    return taken


def declare_user_named(node: Node, overrides: dict[str, Parameter]) -> list[str]:
    """Declare the ``tools.*`` and ``command_groups.*`` overrides (with a descriptor each).

    ``command_groups.*`` are read-only (their publishers are created at start-up); a tool's
    fields may change at run time (validated like every parameter). Returns the names of the
    other overrides, which are not parameters of this node (to be reported, e.g. typos).
    """
    unknown = []
    for name, parameter in sorted(overrides.items()):
        prefix = name.split(".", 1)[0]
        if not is_user_named(name):
            if not name.startswith(RCLPY_LATER_PREFIXES):
                unknown.append(name)
            continue
        if parameter.type_ == Parameter.Type.NOT_SET:  # [] untyped: see AcceptsUntypedOverrides
            raise SettingsError(f"{name}: an empty list (or no value); give its values")
        spec = USER_NAMED_SPECS.get(user_named_pattern(name))  # None: a bad field, refused
        node.declare_parameter(name, parameter.value, ParameterDescriptor(  # by Settings
            name=name, type=parameter.type_.value,
            description=spec.description if spec else "",
            read_only=prefix == "command_groups"))
    return unknown


def user_named_values(node: Node) -> dict:
    """The current ``tools.*`` and ``command_groups.*`` values: full name → Python value."""
    return {f"{prefix}.{name}": parameter.value
            for prefix in USER_NAMED_PREFIXES
            for name, parameter in node.get_parameters_by_prefix(prefix).items()}


def _section_pattern(key: str) -> re.Pattern:
    """The node names a params-file section key applies to (rcl's ``**`` and ``*``)."""
    key = "/" + key.strip("/")
    parts = re.split(r"(\*\*|\*)", key)
    regex = "".join(".*" if part == "**" else "[^/]*" if part == "*" else re.escape(part)
                    for part in parts)
    return re.compile(regex.replace("/.*", "(/.*)?") + "$")


def params_files_not_applying(argv: Sequence[str], node_name: str) -> list[tuple[str, list]]:
    """The ``--params-file`` files of ``argv`` with no section for ``node_name``; their keys.

    :param node_name: the node's fully qualified name (``/left/robot_dynamics``).

    A file whose sections all name another node (``robot_dynamics:`` for a node started in
    a namespace or under another name) applies nothing, and rcl says nothing about it: the
    node then ran on defaults (found by a new-user walkthrough: ``namespace:=left`` with
    ``config/ur5.yaml`` waited for ``robot_description``). Keys follow rcl: a node's section
    holds ``ros__parameters``, the levels above it are namespaces (``left:`` /
    ``robot_dynamics:``, or ``/left/robot_dynamics:`` in one key), names are relative to the
    root, ``/**`` and ``*`` are wildcards. Files that cannot be read are left to rcl.

    Example::

        >>> _section_pattern("robot_dynamics").match("/left/robot_dynamics") is None
        True
        >>> bool(_section_pattern("/**").match("/left/robot_dynamics"))
        True
    """
    import yaml

    arguments = list(argv)
    if "--ros-args" not in arguments:
        return []
    ros_arguments = arguments[arguments.index("--ros-args") + 1:]
    paths = [ros_arguments[index + 1] for index, argument in enumerate(ros_arguments[:-1])
             if argument == "--params-file"]
    result = []
    for path in paths:
        try:
            with open(path, encoding="utf-8") as handle:
                sections = yaml.safe_load(handle)
        except (OSError, ValueError, yaml.YAMLError):
            continue
        if not isinstance(sections, dict):
            continue
        keys = _node_keys(sections)
        if not any(_section_pattern(key).match(node_name) for key in keys):
            result.append((path, keys))
    return result


def _node_keys(sections: dict, prefix: str = "", depth: int = 0) -> list[str]:
    """The node names of a params file: keys down to the ones holding ``ros__parameters``."""
    keys = []
    for key, value in sections.items():
        name = f"{prefix}/{str(key).strip('/')}" if prefix else str(key)
        if isinstance(value, dict) and "ros__parameters" not in value and depth < 8:
            keys += _node_keys(value, name, depth + 1)
        else:
            keys.append(name)
    return keys


def warn_params_files_not_applying(node: Node, argv: Sequence[str] | None = None) -> None:
    """Warn once per ``--params-file`` of ``argv`` (``sys.argv``) without a section for ``node``.

    See :func:`params_files_not_applying`.
    """
    import sys

    name = node.get_fully_qualified_name()
    for path, keys in params_files_not_applying(sys.argv if argv is None else argv, name):
        node.get_logger().warning(
            f"params file {path} has no section for {name} (its sections: "
            f"{', '.join(keys) or 'none'}): none of its parameters apply. Name a section "
            f"{name}, or /** for every node")
