"""Conversions between ROS messages and numpy arrays (no dynamics, no node state, no rclpy).

Message arrays of ``float64[]`` are ``array.array('d')`` in rclpy; these helpers move them to and
from numpy through the buffer protocol (``np.frombuffer``/``tobytes``) instead of per-element
Python loops, which is what keeps 10 000-point trajectories cheap. :func:`trajectory_arrays`
validates a JointTrajectory against a model's joints and reorders it into model order;
:func:`set_joint_columns` writes model-order results back in the message's joint order (mimic
followers filled from their leaders on request).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
from operator import attrgetter
from types import MemberDescriptorType
from typing import TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np

from robot_dynamics_ros.core.listing import listed

if TYPE_CHECKING:
    from robot_dynamics_ros.server.dynamics_server import Diagnostics
    from robot_dynamics_ros.server.serving import ServingModel

#: Point fields of a reference or trajectory (q, q̇, q̈) and of a forward-dynamics request (q, q̇, τ).
STATE_FIELDS = ("positions", "velocities", "accelerations")
REQUEST_FIELDS = ("positions", "velocities", "effort")
#: DiagnosticStatus levels by the serving core's level number (OK, WARN, ERROR).
LEVELS = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


def to_float_array(values: np.ndarray) -> array:
    """``array('d')`` holding ``values`` (contiguous float64), ready to assign to a message."""
    if type(values) is np.ndarray and values.dtype == np.float64:
        return array("d", values.tobytes())  # tobytes() is already a C-order copy
    return array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def _as_bytes(chunk) -> bytes:
    """The float64 bytes of one message array (``array('d')``, or any float sequence)."""
    return chunk.tobytes() if isinstance(chunk, array) else array("d", chunk).tobytes()


class PointFieldError(ValueError):
    """A trajectory point field has the wrong length; ``str()`` says which point and field."""


def stack_point_field(points, field: str, width: int, required: bool) -> np.ndarray | None:
    """Stack one field of all trajectory points into an (N, width) array.

    :param points: sequence of ``JointTrajectoryPoint``.
    :param field: ``"positions"``, ``"velocities"``, ``"accelerations"`` or ``"effort"``.
    :param width: the number of joint names of the trajectory.
    :param required: if False, a field empty in every point gives ``None`` (caller uses zeros).
    :raises PointFieldError: a point whose field length is neither ``width`` nor (when not
        required, for every point) 0.
    """
    chunks = list(map(attrgetter(field), points))
    lengths = set(map(len, chunks))
    if not required and lengths == {0}:
        return None
    if lengths != {width}:
        for index, chunk in enumerate(chunks):
            if len(chunk) != width:
                raise PointFieldError(
                    f"point {index}: {len(chunk)} {field} values for {width} joint names"
                )
    try:  # message fields are always array('d'): their bytes join without a Python loop
        buffer = b"".join(map(array.tobytes, chunks))
    except TypeError:  # a point built by hand with a list in the field
        buffer = b"".join(map(_as_bytes, chunks))
    return np.frombuffer(buffer, dtype=np.float64).reshape(len(chunks), width)


def set_point_field(points, field: str, values: np.ndarray) -> None:
    """Assign row ``i`` of ``values`` (N, width) to ``points[i].<field>``."""
    rows = np.ascontiguousarray(values, dtype=np.float64)
    if not len(points):
        return
    width = rows.shape[1]
    flat = array("d", rows.tobytes())
    slices = ([flat[start:start + width] for start in range(0, len(flat), width)] if width
              else [array("d") for _ in points])
    # The generated setter, given an array('d'), only checks the type code and stores it in
    # the slot ``_<field>``; storing into the slot directly is the same and ~5x faster.
    slot = getattr(type(points[0]), "_" + field, None)
    if isinstance(slot, MemberDescriptorType) and all(type(p) is type(points[0]) for p in points):
        list(map(slot.__set__, points, slices))
    else:
        for point, row in zip(points, slices, strict=True):
            setattr(point, field, row)


class RequestError(ValueError):
    """A request or trajectory that cannot be answered; the message is the reason."""


def stamp_ns(stamp) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def wrench_values(wrench) -> tuple[float, float, float, float, float, float]:
    """``[fx fy fz τx τy τz]`` (N, N·m) of a ``geometry_msgs/Wrench``."""
    force, torque = wrench.force, wrench.torque
    return (force.x, force.y, force.z, torque.x, torque.y, torque.z)


@dataclass(frozen=True)
class TrajectoryArrays:
    """A JointTrajectory in model order: ``arrays[field]`` is (N, dof).

    ``columns``: the message's columns that are model joints, ``targets`` their model indices;
    ``mask``: the model joints the message gives (the others are 0 in every array).
    """

    columns: list[int]
    targets: np.ndarray
    arrays: dict[str, np.ndarray]
    mask: np.ndarray


def trajectory_arrays(message, serving: ServingModel, require_all: bool,
                      effort_required: bool = False, fields=STATE_FIELDS) -> TrajectoryArrays:
    """Validate a JointTrajectory and stack the wanted point ``fields`` in model order.

    Names of mimic followers and locked joints are accepted and skipped. A field empty in every
    point is zeros (``positions``, and ``effort`` when ``effort_required``, must be given).

    :raises RequestError: no points, no or duplicate or unknown names, missing joints (with
        ``require_all``), a point field of the wrong length, a non-finite value.
    """
    points = message.points
    return model_order_arrays(
        message.joint_names, len(points),
        lambda field, width, required: stack_point_field(points, field, width, required),
        serving, require_all, effort_required, fields)


def decoded_point_field(fields: dict, lengths: dict, field: str, width: int,
                        required: bool) -> np.ndarray | None:
    """:func:`stack_point_field` for a decoded trajectory (:mod:`cdr`'s ``fields``, ``lengths``).

    Same rules and the same reasons, read from the per-point ``lengths`` instead of the points.

    :raises PointFieldError: a point whose field length is neither ``width`` nor (when not
        required, for every point) 0.
    """
    counts = lengths[field]
    if not required and not counts.any():
        return None
    wrong = np.flatnonzero(counts != width)
    if wrong.size:
        index = int(wrong[0])
        raise PointFieldError(f"point {index}: {int(counts[index])} {field} values for {width} "
                              "joint names")
    return fields[field]


def model_order_arrays(joint_names, count: int, point_field, serving: ServingModel,
                       require_all: bool, effort_required: bool = False,
                       fields=STATE_FIELDS) -> TrajectoryArrays:
    """The checks and reordering of :func:`trajectory_arrays`, whatever holds the points.

    ``point_field(field, width, required)`` returns that field of all ``count`` points as an
    (N, width) array, or None when it is not ``required`` and empty in every point, or raises
    :class:`PointFieldError` (:func:`stack_point_field` for messages,
    :func:`decoded_point_field` for decoded bytes). Both paths therefore give the same answers
    and the same reasons.

    :raises RequestError: see :func:`trajectory_arrays`.
    """
    names = list(joint_names)
    if not count:
        raise RequestError("no points")
    if not names:
        raise RequestError("no joint_names")
    if len(set(names)) != len(names):
        raise RequestError("duplicate joint_names")
    index_of, ignored = serving.index_of, serving.ignored_names
    unknown = [name for name in names if name not in index_of and name not in ignored]
    if unknown:
        raise RequestError("unknown joint names: " + listed(unknown))
    columns = [i for i, name in enumerate(names) if name in index_of]
    targets = np.array([index_of[names[i]] for i in columns], dtype=np.intp)
    dof = len(serving.joint_names)
    mask = np.zeros(dof, dtype=bool)
    mask[targets] = True
    if require_all and not mask.all():
        missing = [n for n, known in zip(serving.joint_names, mask, strict=True) if not known]
        raise RequestError("missing joints: " + ", ".join(missing))
    width = len(names)
    # The common case: exactly the model's joints in the model's order. The stacked arrays
    # are then used as they are, without a reordering copy.
    model_order = width == dof and np.array_equal(targets, np.arange(dof))
    arrays = {}
    for field in fields:
        try:
            values = point_field(field, width, field == "positions" or
                                 (field == "effort" and effort_required))
        except PointFieldError as error:
            raise RequestError(str(error)) from error
        if values is None:
            arrays[field] = np.zeros((count, dof))
            continue
        selected = values if model_order else values[:, columns]
        if not np.isfinite(selected).all():
            row = int(np.argwhere(~np.isfinite(selected))[0][0])
            raise RequestError(f"point {row}: non-finite {field}")
        if model_order:
            arrays[field] = selected
        else:
            arrays[field] = np.zeros((count, dof))
            arrays[field][:, targets] = selected
    return TrajectoryArrays(columns, targets, arrays, mask)


def set_joint_columns(message, field: str, values: np.ndarray, request: TrajectoryArrays,
                      serving: ServingModel | None = None) -> None:
    """Write model-order ``values`` (N, dof) into every point's ``field``, message joint order.

    Columns as :func:`joint_columns` makes them.
    """
    set_point_field(message.points, field,
                    joint_columns(message.joint_names, values, request, serving))


def joint_columns(joint_names, values: np.ndarray, request: TrajectoryArrays,
                  serving: ServingModel | None = None) -> np.ndarray:
    """Model-order ``values`` (N, dof) as (N, len(joint_names)) in the message's joint order.

    Columns of joints that are not model joints are 0, unless ``serving`` is given: then a
    mimic follower gets ``multiplier ·`` its leader's value (right for velocities and
    accelerations: ``q̈_f = k q̈_leader``).
    """
    names = list(joint_names)
    if len(request.columns) == len(names) and np.array_equal(
            request.targets, np.arange(len(request.targets))):
        full = values  # the message is in model order: no reordering copy
    else:
        full = np.zeros((len(values), len(names)))
        full[:, request.columns] = values[:, request.targets]
    if serving is not None and serving.dynamics.layout.has_mimic:
        layout = serving.dynamics.layout
        for mimic in serving.loaded.mimic_joints:
            if mimic.name in names:
                leader = layout.index_of[mimic.leader]
                full[:, names.index(mimic.name)] = mimic.multiplier * values[:, leader]
    return full


def imu_values(message) -> tuple[tuple[float, ...] | None, tuple[float, ...], tuple[float, ...]]:
    """``(orientation x y z w or None, angular velocity rad/s, specific force m/s²)`` of an Imu.

    All in the IMU's frame (``header.frame_id``). The orientation is None when the message says
    it has none (``orientation_covariance[0] == -1``, sensor_msgs/Imu's convention).
    """
    quaternion, omega, force = (message.orientation, message.angular_velocity,
                                message.linear_acceleration)
    orientation = (None if message.orientation_covariance[0] == -1.0
                   else (quaternion.x, quaternion.y, quaternion.z, quaternion.w))
    return orientation, (omega.x, omega.y, omega.z), (force.x, force.y, force.z)


def vector3_values(vector) -> tuple[float, float, float]:
    """``(x, y, z)`` of a ``geometry_msgs/Vector3``."""
    return vector.x, vector.y, vector.z


def request_error_status(request_id: str, reason: str, hardware_id: str) -> DiagnosticStatus:
    """The ``~/forward_dynamics/error`` message of a refused request (name = request id)."""
    return DiagnosticStatus(level=DiagnosticStatus.ERROR, name=request_id, message=reason,
                            hardware_id=hardware_id,
                            values=[KeyValue(key="request_id", value=request_id)])


def diagnostic_status(report: Diagnostics, name: str) -> DiagnosticStatus:
    """The DiagnosticStatus of a serving-core report (values as strings)."""
    return DiagnosticStatus(
        level=LEVELS[report.level], name=name, message=report.message,
        hardware_id=report.hardware_id,
        values=[KeyValue(key=key, value=str(value)) for key, value in report.values.items()])
