"""Bulk conversions between ROS messages and numpy arrays (no dynamics, no node state).

Message arrays of ``float64[]`` are ``array.array('d')`` in rclpy; these helpers move them to and
from numpy through the buffer protocol (``np.frombuffer``/``tobytes``) instead of per-element
Python loops, which is what keeps 10 000-point trajectories cheap.
"""

from __future__ import annotations

from array import array
from operator import attrgetter
from types import MemberDescriptorType

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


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


def matrix_message(matrix: np.ndarray, row_label: str = "rows",
                   column_label: str = "cols") -> Float64MultiArray:
    """A ``Float64MultiArray`` with a row-major 2-D layout (dims labelled, strides set)."""
    rows, columns = matrix.shape
    message = Float64MultiArray()
    message.layout.dim = [
        MultiArrayDimension(label=row_label, size=rows, stride=rows * columns),
        MultiArrayDimension(label=column_label, size=columns, stride=columns),
    ]
    message.data = to_float_array(matrix.ravel())
    return message
