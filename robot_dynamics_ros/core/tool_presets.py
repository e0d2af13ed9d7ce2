"""Named tools (payload presets) from parameters, and choosing one by name (no ROS).

A params file describes each tool under ``tools.<name>``, with the fields of
:class:`robot_dynamics_ros.core.payload.Payload`::

    tools:
      gripper:
        mass: 0.73                          # kg, required
        com: [0.0, 0.0, 0.06]               # m, in frame (default 0 0 0)
        inertia: [1e-3, 0.0, 0.0, 1e-3, 0.0, 6e-4]  # kg m², about the com (default 0: a point)
        frame: "panda_hand"                 # model frame (default: payload.frame)

ROS flattens that to ``tools.gripper.mass`` etc.; :func:`parse_tool_presets` takes either the
flattened names or the nested mapping, checks every tool as a physical rigid body (the checks of
:meth:`Payload.validate`) and returns the :class:`Payload` of each. :func:`resolve_tool` picks
the one ``payload.tool`` names (empty: no preset), refusing an unknown name with the known ones.

Example::

    >>> presets = parse_tool_presets({"tools.probe.mass": 0.2, "tools.probe.frame": "tool0"})
    >>> resolve_tool("probe", presets).mass
    0.2
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
import math
import numbers
import re

from robot_dynamics_ros.core.listing import shown
from robot_dynamics_ros.core.payload import Payload, PayloadError

#: The fields a tool may have; ``mass`` is required.
TOOL_FIELDS = ("mass", "com", "inertia", "frame")
#: A tool name is one ROS parameter-name token.
TOOL_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


class ToolPresetError(PayloadError):
    """A tool preset is malformed, not physical, or not known; the message names it."""


def flatten_parameters(parameters: Mapping, prefix: str = "") -> dict[str, object]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``: nested mappings (a loaded YAML) as ROS names."""
    flat: dict[str, object] = {}
    for key, value in parameters.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, name))
        else:
            flat[name] = value
    return flat


def _numbers(value, label: str, sizes: tuple[int, ...]) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise ToolPresetError(f"{label} must be a list of {' or '.join(map(str, sizes))} "
                              f"numbers, got {shown(value)}")
    if hasattr(value, "__len__") and len(value) not in sizes:  # before anything is copied
        raise ToolPresetError(f"{label} must be a list of {' or '.join(map(str, sizes))} "
                              f"numbers, got {len(value)} values")
    values = list(value)
    if len(values) not in sizes or not all(
        isinstance(item, numbers.Real) and not isinstance(item, bool) for item in values
    ):
        raise ToolPresetError(f"{label} must be a list of {' or '.join(map(str, sizes))} "
                              f"numbers, got {shown(value)}")
    result = tuple(float(item) for item in values)
    if not all(math.isfinite(item) for item in result):
        raise ToolPresetError(f"{label} has non-finite values: {list(result)}")
    return result


def _tool(name: str, fields: Mapping[str, object], default_frame: str,
          frame_names: Iterable[str] | None) -> Payload:
    label = f"tools.{name}"
    if "mass" not in fields:
        raise ToolPresetError(f"{label}.mass is missing (kg, required for every tool)")
    mass = fields["mass"]
    if isinstance(mass, bool) or not isinstance(mass, numbers.Real):
        raise ToolPresetError(f"{label}.mass must be a number (kg), got {mass!r}")
    frame = fields.get("frame", default_frame)
    if not isinstance(frame, str):
        raise ToolPresetError(f"{label}.frame must be a frame name, got {frame!r}")
    payload = Payload(
        mass=float(mass),
        com=_numbers(fields.get("com", (0.0, 0.0, 0.0)), f"{label}.com", (3,)),
        inertia=_numbers(fields.get("inertia", (0.0,) * 6), f"{label}.inertia", (6, 9)),
        frame=frame,
    )
    try:
        payload.validate()
    except PayloadError as error:
        raise ToolPresetError(f"{label}: {error}") from error
    if payload.mass > 0.0 and not frame:
        raise ToolPresetError(f"{label}.frame is empty and there is no payload.frame to use")
    if frame_names is not None and frame and frame not in set(frame_names):
        raise ToolPresetError(f"{label}.frame {frame!r} is not a frame of the model")
    return payload


def parse_tool_presets(
    parameters: Mapping[str, object],
    prefix: str = "tools",
    default_frame: str = "",
    frame_names: Iterable[str] | None = None,
) -> dict[str, Payload]:
    """Every tool ``<prefix>.<name>.<field>`` of ``parameters`` as a checked :class:`Payload`.

    :param parameters: parameter name → value, flattened (``"tools.gripper.mass": 0.7``) or
        nested (``{"tools": {"gripper": {"mass": 0.7}}}``); other names are ignored.
    :param prefix: the parameter namespace of the tools.
    :param default_frame: frame of a tool that names none (the node passes ``payload.frame``).
    :param frame_names: the model's frames; when given, each tool's frame must be one of them.
    :return: tool name → payload, sorted by name.
    :raises ToolPresetError: a bad tool name, an unknown field (``tools.gripper.mas``), a missing
        or non-numeric mass, a com/inertia of the wrong size, an unphysical inertia, a missing
        or unknown frame. The message names the tool and the field.
    """
    flat = flatten_parameters(parameters)
    fields_by_tool: dict[str, dict[str, object]] = {}
    for key, value in flat.items():
        if not key.startswith(prefix + "."):
            continue
        parts = key[len(prefix) + 1:].split(".")
        if len(parts) != 2 or parts[1] not in TOOL_FIELDS:
            raise ToolPresetError(
                f"parameter {key!r} is not {prefix}.<name>.<field> with a field among "
                f"{', '.join(TOOL_FIELDS)}"
            )
        name, field = parts
        if not TOOL_NAME.match(name):
            raise ToolPresetError(f"tool name {name!r} must start with a letter and hold "
                                  "only letters, digits and '_'")
        fields_by_tool.setdefault(name, {})[field] = value
    return {name: _tool(name, fields_by_tool[name], default_frame, frame_names)
            for name in sorted(fields_by_tool)}


def resolve_tool(name: str, presets: Mapping[str, Payload]) -> Payload | None:
    """The payload of tool ``name`` (``payload.tool``); None for the empty name (no preset).

    The caller ramps to it like any payload change (``payload.transition_time``).

    :raises ToolPresetError: an unknown name; the message lists the known tools.
    """
    if not name:
        return None
    if name in presets:
        return presets[name]
    known = ", ".join(sorted(presets)) if presets else "none (no tools.<name>.* parameters)"
    raise ToolPresetError(f"unknown tool {name!r}; known tools: {known}")
