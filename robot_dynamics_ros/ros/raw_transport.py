"""joint_states in and torque topics out as serialized CDR, with the typed path as a fallback.

A node that calls Pinocchio at 1 kHz spends most of its time building and reading Python message
objects (issue 12). These wrappers let it skip them: with ``raw=True`` the subscription hands
the callback the bytes and :mod:`robot_dynamics_ros.ros.cdr` decodes them, and the publishers
send bytes built by :mod:`robot_dynamics_ros.ros.cdr`; with ``raw=False`` the same interface
runs over ordinary typed messages (for an RMW whose wire format is not XCDR1, or as the
reference to compare against). Either way the callback gets a
:class:`~robot_dynamics_ros.ros.cdr.JointStateMessage` and peers see ordinary
``sensor_msgs/JointState`` / ``std_msgs/Float64MultiArray`` messages.

Nothing here validates joint data (names, lengths, finiteness): that stays with the server. A
raw message that is not valid CDR goes to ``on_error(reason)`` instead of the callback.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from robot_dynamics_ros.ros import cdr
from robot_dynamics_ros.ros.messages import to_float_array


def _typed_to_decoded(message: JointState) -> cdr.JointStateMessage:
    """The typed message in the raw path's form (arrays are views of the message's arrays)."""
    stamp = message.header.stamp
    return cdr.JointStateMessage(
        stamp.sec, stamp.nanosec, message.header.frame_id, tuple(message.name),
        *(np.frombuffer(values, dtype=np.float64)  # rclpy's float64[] are array('d')
          for values in (message.position, message.velocity, message.effort)))


class JointStateInput:
    """A ``joint_states`` subscription whose callback receives a decoded JointState.

    :param node: the node that owns the subscription.
    :param topic: the topic name (relative names resolve as usual).
    :param callback: called with a :class:`~robot_dynamics_ros.ros.cdr.JointStateMessage`.
    :param qos: the subscription's QoS profile.
    :param raw: True: take serialized bytes and decode them with :mod:`cdr`; False: typed.
    :param on_error: called with the reason when raw bytes are not a valid JointState (or
        exceed ``max_names`` / ``max_bytes``); default: ignored.
    :param max_names: names beyond this are refused before decoding (raw path only; the
        typed path has already deserialized them, the server must check).
    :param max_bytes: longer serialized messages are refused (raw path only).
    :param options: passed on to ``create_subscription`` (e.g. ``qos_overriding_options``).
    """

    def __init__(self, node: Node, topic: str, callback: Callable[[cdr.JointStateMessage], Any],
                 qos: QoSProfile, raw: bool = True,
                 on_error: Callable[[str], Any] | None = None, max_names: int | None = None,
                 max_bytes: int | None = None, **options):
        self.raw = raw
        self._callback = callback
        self._on_error = on_error or (lambda reason: None)
        self._decoder = cdr.JointStateDecoder(max_names=max_names, max_bytes=max_bytes)
        handler = self._raw_callback if raw else self._typed_callback
        self.subscription = node.create_subscription(JointState, topic, handler, qos, raw=raw,
                                                     **options)

    @property
    def decoder(self) -> cdr.JointStateDecoder:
        """The raw path's decoder (its name-cache counters)."""
        return self._decoder

    def _raw_callback(self, data: bytes) -> None:
        try:
            message = self._decoder.decode(data)
        except cdr.CdrError as error:
            self._on_error(str(error))
            return
        self._callback(message)

    def _typed_callback(self, message: JointState) -> None:
        self._callback(_typed_to_decoded(message))


class TorqueOutput:
    """A JointState torque publisher: fixed names, ``effort`` (N·m / N) per message.

    Peers receive ``sensor_msgs/JointState`` with ``header.stamp``, ``name`` and ``effort``
    set and ``frame_id``, ``position``, ``velocity`` empty, whichever ``raw`` is.

    :param names: the joint names (change them with :meth:`set_names` after a model swap).
    :param raw: True: publish CDR bytes; False: publish typed messages.
    """

    def __init__(self, node: Node, topic: str, qos: QoSProfile, names, raw: bool = True):
        self.raw = raw
        self.publisher = node.create_publisher(JointState, topic, qos)
        self._message = JointState()
        self.set_names(names)

    @property
    def names(self) -> tuple[str, ...]:
        """The joint names every message carries."""
        return self._encoder.names

    def set_names(self, names) -> None:
        """Use ``names`` from the next message on."""
        self._encoder = cdr.JointStateEncoder(names)
        self._message.name = list(self._encoder.names)

    def publish(self, sec: int, nanosec: int, effort: np.ndarray) -> None:
        """Publish ``effort`` (one value per name) stamped ``(sec, nanosec)``.

        :raises ValueError: ``effort`` does not have one value per name.
        """
        if self.raw:
            self.publisher.publish(self._encoder.encode(sec, nanosec, effort))
            return
        values = np.asarray(effort, dtype=np.float64).reshape(-1)
        if values.size != len(self._encoder.names):
            raise ValueError(f"{values.size} effort values for {len(self._encoder.names)} "
                             "names")
        message = self._message
        message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
        message.effort = to_float_array(values)
        self.publisher.publish(message)

    def get_subscription_count(self) -> int:
        """Subscribers matched to the topic."""
        return self.publisher.get_subscription_count()


class ArrayOutput:
    """A ``std_msgs/Float64MultiArray`` publisher with a fixed layout (e.g. ``~/*/command``).

    :param dims: ``(label, size, stride)`` per ``layout.dim`` (empty: plain vector).
    :param raw: True: publish CDR bytes; False: publish typed messages.
    """

    def __init__(self, node: Node, topic: str, qos: QoSProfile, dims=(), raw: bool = True):
        self.raw = raw
        self.publisher = node.create_publisher(Float64MultiArray, topic, qos)
        self._encoder = cdr.Float64MultiArrayEncoder(dims)
        self._message = Float64MultiArray()
        self._message.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                                    for label, size, stride in dims]

    def publish(self, data: np.ndarray) -> None:
        """Publish ``data`` (flattened, float64)."""
        if self.raw:
            self.publisher.publish(self._encoder.encode(data))
            return
        self._message.data = to_float_array(np.asarray(data, dtype=np.float64).reshape(-1))
        self.publisher.publish(self._message)

    def get_subscription_count(self) -> int:
        """Subscribers matched to the topic."""
        return self.publisher.get_subscription_count()
