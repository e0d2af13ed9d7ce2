"""rclpy side of the parameter table: descriptors and declaration from :class:`ParamSpec` rows.

The table and its validation are ROS-free (:mod:`robot_dynamics_ros.server.settings`); this
module only turns specs into ``ParameterDescriptor`` objects and declares them on a node,
working around rclpy's empty-list trap (an empty-list default is typed BYTE_ARRAY, which then
refuses every string or double list).
"""

from __future__ import annotations

from collections.abc import Iterable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from robot_dynamics_ros.server.settings import ParamSpec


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
    """Declare one parameter from its spec; empty-list defaults are declared with their type.

    (rclpy would type an empty-list default as BYTE_ARRAY and then refuse every string list.)
    """
    if isinstance(spec.default, list) and not spec.default:
        declared = node.declare_parameter(spec.name, parameter_type(spec), descriptor(spec))
        if declared.type_ == Parameter.Type.NOT_SET:
            node.set_parameters([Parameter(spec.name, parameter_type(spec), [])])
    else:
        node.declare_parameter(spec.name, spec.default, descriptor(spec))


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> None:
    """Declare every spec of ``specs`` on ``node`` (see :func:`declare_from_spec`)."""
    for spec in specs:
        declare_from_spec(node, spec)


def parameter_values(node: Node, specs: Iterable[ParamSpec]) -> dict:
    """The current value of every parameter of ``specs``: name → Python value."""
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}
