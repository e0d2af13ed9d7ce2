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
raw message that is not valid CDR goes to ``on_error(error)`` instead of the callback, and
:func:`joint_state_refusal` turns that error into the server's reason code and detail.
:class:`OutputTable` publishes the server's ``Outputs`` on one topic per row of a table, raw or
typed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, UnsupportedEventTypeError
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from robot_dynamics_ros.ros import cdr
from robot_dynamics_ros.ros.messages import to_float_array


def typed_to_decoded(message: JointState) -> cdr.JointStateMessage:
    """The typed message in the raw path's form.

    The arrays are the message's own ``array('d')`` (rclpy's ``float64[]``), not copied; like
    the raw path's numpy views they are float64 sequences with ``tolist()``.
    """
    stamp = message.header.stamp
    return cdr.JointStateMessage(stamp.sec, stamp.nanosec, message.header.frame_id,
                                 tuple(message.name), message.position, message.velocity,
                                 message.effort)


#: The fix a reader of the malformed-bytes warning needs: another wire format than XCDR1.
_WIRE_FORMAT_HINT = ("a middleware whose wire format is not little-endian plain CDR needs "
                     "raw_transport: false")


def joint_state_refusal(error: Exception) -> tuple[str, str]:
    """(reason code, detail) for joint_states bytes that :class:`JointStateInput` refused.

    More names than the limit is ``too_many_names`` with the typed path's text (the merger's),
    so both paths count and log it alike; other bad bytes are ``malformed_joint_state``; an
    exception that is not a :class:`~robot_dynamics_ros.ros.cdr.CdrError` is a bug
    (``internal_error``).
    """
    if isinstance(error, cdr.CdrLimitError) and error.what == "names":
        return "too_many_names", f"{error.count} names (more than {error.limit})"
    if isinstance(error, cdr.CdrError):
        return ("malformed_joint_state", f"joint_states bytes are not a sensor_msgs/JointState "
                f"({error}); {_WIRE_FORMAT_HINT}")
    return "internal_error", f"decoding joint_states: {type(error).__name__}: {error}"


class JointStateInput:
    """A ``joint_states`` subscription whose callback receives a decoded JointState.

    :param node: the node that owns the subscription.
    :param topic: the topic name (relative names resolve as usual).
    :param callback: called with a :class:`~robot_dynamics_ros.ros.cdr.JointStateMessage`.
    :param qos: the subscription's QoS profile.
    :param raw: True: take serialized bytes and decode them with :mod:`cdr`; False: typed.
    :param on_error: called with the exception when raw bytes are not a valid JointState
        (:class:`~robot_dynamics_ros.ros.cdr.CdrError`, ``str()`` is the reason), exceed
        ``max_names`` / ``max_bytes`` (:class:`~robot_dynamics_ros.ros.cdr.CdrLimitError`), or
        the decoder fails in any other way (a bug: it never reaches the executor); default:
        ignored.
    :param max_names: names beyond this are refused before decoding (raw path only; the
        typed path has already deserialized them, the server must check). Change it later
        through ``decoder.max_names``.
    :param max_bytes: longer serialized messages are refused (raw path only).
    :param steady: raw path only: tried first with ``(names, values, columns, sec, nanosec)``
        for a message laid out as the last decoded one (see
        :meth:`~robot_dynamics_ros.ros.cdr.JointStateDecoder.values_same_layout`: ``values`` is
        a tuple of floats, ``columns`` where position, velocity and effort start in it); it
        returns True when it took the message; anything else (False, or None from a guard
        that caught an exception) and the message is decoded and goes to ``callback`` as
        usual.
    :param options: passed on to ``create_subscription`` (e.g. ``qos_overriding_options``).
    """

    def __init__(self, node: Node, topic: str, callback: Callable[[cdr.JointStateMessage], Any],
                 qos: QoSProfile, raw: bool = True,
                 on_error: Callable[[Exception], Any] | None = None,
                 max_names: int | None = None,
                 max_bytes: int | None = None,
                 steady: Callable[..., Any] | None = None, **options):
        self.raw = raw
        self._callback, self._steady = callback, steady
        self._on_error = on_error or (lambda error: None)
        self._decoder = cdr.JointStateDecoder(max_names=max_names, max_bytes=max_bytes)
        handler = self._raw_callback if raw else self._typed_callback
        self.subscription = node.create_subscription(JointState, topic, handler, qos, raw=raw,
                                                     **options)

    @property
    def decoder(self) -> cdr.JointStateDecoder:
        """The raw path's decoder (its name-cache counters)."""
        return self._decoder

    def _raw_callback(self, data: bytes) -> None:
        steady = self._steady
        if steady is not None:
            view = self._decoder.values_same_layout(data)
            if view is not None and steady(view[0], view[1], self._decoder.layout_columns,
                                           view[2], view[3]) is True:
                return
        try:
            message = self._decoder.decode(data)
        except Exception as error:  # noqa: BLE001 - CdrError, or a bug: never into the executor
            self._on_error(error)
            return
        self._callback(message)

    def _typed_callback(self, message: JointState) -> None:
        self._callback(typed_to_decoded(message))


class _CountedPublisher:
    """A publisher that knows its subscriber count without asking rcl per message.

    The count follows the publisher's matched events (a subscriber matched or gone), so
    :meth:`get_subscription_count` is an attribute read on the 1 kHz path instead of an rcl
    call (~4 µs each, three per message). An RMW without matched events: rcl is asked.
    """

    def _create_publisher(self, node: Node, message_type, topic: str, qos: QoSProfile):
        self._subscribers: int | None = 0
        try:
            return node.create_publisher(message_type, topic, qos, event_callbacks=(
                PublisherEventCallbacks(matched=self._matched)))
        except UnsupportedEventTypeError:
            self._subscribers = None
            return node.create_publisher(message_type, topic, qos)

    def _matched(self, status) -> None:
        self._subscribers = status.current_count

    def get_subscription_count(self) -> int:
        """Subscribers matched to the topic (as of the last matched event)."""
        if self._subscribers is None:
            return self.publisher.get_subscription_count()
        return self._subscribers


class TorqueOutput(_CountedPublisher):
    """A JointState torque publisher: fixed names, ``effort`` (N·m / N) per message.

    Peers receive ``sensor_msgs/JointState`` with ``header.stamp``, ``name`` and ``effort``
    set and ``frame_id``, ``position``, ``velocity`` empty, whichever ``raw`` is.

    :param names: the joint names (change them with :meth:`set_names` after a model swap).
    :param raw: True: publish CDR bytes; False: publish typed messages.
    """

    def __init__(self, node: Node, topic: str, qos: QoSProfile, names=(), raw: bool = True):
        self.raw = raw
        self.publisher = self._create_publisher(node, JointState, topic, qos)
        self._message = JointState()
        self.set_names(names)

    @property
    def names(self) -> tuple[str, ...]:
        """The joint names every message carries."""
        return self._encoder.names

    def set_names(self, names) -> None:
        """Use ``names`` from the next message on."""
        self._encoder = cdr.JointStateEncoder(names)
        self._names = list(self._encoder.names)
        self._message.name = list(self._names)

    def publish(self, sec: int, nanosec: int, effort: np.ndarray, names=None) -> None:
        """Publish ``effort`` (one value per name) stamped ``(sec, nanosec)``.

        :param names: the names of this message (a list; None: the names set last). When they
            differ from those, they replace them (``~/residual``: the joints with an effort).
        :raises ValueError: ``effort`` does not have one value per name.
        """
        if names is not None and names != self._names:
            self.set_names(names)
        if self.raw:
            self.publisher.publish(self._encoder.encode(sec, nanosec, effort))
            return
        values = np.asarray(effort, dtype=np.float64).reshape(-1)
        if values.size != len(self._names):
            raise ValueError(f"{values.size} effort values for {len(self._names)} names")
        message = self._message
        message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
        message.effort = to_float_array(values)
        self.publisher.publish(message)

    #: One row of an :class:`OutputTable`: ``send(sec, nanosec, values, names)``.
    send = publish


class ArrayOutput(_CountedPublisher):
    """A ``std_msgs/Float64MultiArray`` publisher with a fixed layout (e.g. ``~/*/command``).

    :param dims: ``(label, size, stride)`` per ``layout.dim`` (empty: plain vector).
    :param raw: True: publish CDR bytes; False: publish typed messages.
    """

    def __init__(self, node: Node, topic: str, qos: QoSProfile, dims=(), raw: bool = True):
        self.raw = raw
        self.publisher = self._create_publisher(node, Float64MultiArray, topic, qos)
        self._message = Float64MultiArray()
        self.set_dims(dims)

    def set_dims(self, dims) -> None:
        """Use the layout ``dims`` (``(label, size, stride)`` each) from the next message on."""
        self._encoder = cdr.Float64MultiArrayEncoder(dims)
        self._message.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                                    for label, size, stride in dims]

    def publish(self, data: np.ndarray) -> None:
        """Publish ``data`` (flattened, float64)."""
        if self.raw:
            self.publisher.publish(self._encoder.encode(data))
            return
        self._message.data = to_float_array(np.asarray(data, dtype=np.float64).reshape(-1))
        self.publisher.publish(self._message)

    def send(self, sec: int, nanosec: int, values: np.ndarray, names=None) -> None:
        """One row of an :class:`OutputTable`: publish ``values`` (the message has no stamp)."""
        self.publish(values)


class MatrixOutput(ArrayOutput):
    """A 2-D ``Float64MultiArray`` (row-major, dims ``rows`` and ``cols`` with their strides).

    The layout follows the matrix: it is rebuilt when the shape changes (a new model).
    """

    def __init__(self, node: Node, topic: str, qos: QoSProfile, raw: bool = True):
        super().__init__(node, topic, qos, (), raw)
        self._shape: tuple[int, int] | None = None

    def send(self, sec: int, nanosec: int, values: np.ndarray, names=None) -> None:
        """Publish the (rows, cols) matrix ``values``."""
        if values.shape != self._shape:
            rows, columns = self._shape = values.shape
            self.set_dims((("rows", rows, rows * columns), ("cols", columns, columns)))
        self.publish(values)


class OutputTable:
    """One publisher per row of an outputs table; publishes a server's ``Outputs``, raw or typed.

    :param rows: each has ``field`` (the ``Outputs`` field), ``topic``, ``kind``
        (:class:`TorqueOutput`, :class:`ArrayOutput` or :class:`MatrixOutput`), ``names`` (the
        ``Outputs`` field with per-message joint names, or None: the model's
        ``joint_names``) and ``per_group`` (the field is a dict group → values, one topic per
        group: ``{group}`` in the topic).
    :param groups: the group names (fixed for the node's life).
    :param raw: True: every topic is published as CDR bytes.
    """

    def __init__(self, node: Node, rows, qos: QoSProfile, groups=(), raw: bool = True):
        self._by_field: dict[str, Any] = {}
        self._rows, self._group_rows, self._model_named = [], [], []
        for row in rows:
            if row.per_group:
                by_group = {group: row.kind(node, row.topic.format(group=group), qos, raw=raw)
                            for group in groups}
                self._by_field[row.field] = by_group
                if by_group:
                    self._group_rows.append((row.field, tuple(
                        (group, output.send) for group, output in by_group.items())))
                continue
            output = row.kind(node, row.topic, qos, raw=raw)
            self._by_field[row.field] = output
            self._rows.append((row.field, output.send, row.names))
            if row.kind is TorqueOutput and row.names is None:
                self._model_named.append(output)
        self._named_for: tuple[str, ...] | None = None

    def listening(self, field: str) -> bool:
        """Whether the topic of ``field`` (not a per-group one) has a subscriber."""
        return self._by_field[field].get_subscription_count() > 0

    def publish(self, outputs, sec: int, nanosec: int) -> None:
        """Publish every field of ``outputs`` that is not None, stamped ``(sec, nanosec)``."""
        if outputs.joint_names is not self._named_for:  # a new model: new output names
            self._named_for = outputs.joint_names
            for output in self._model_named:
                output.set_names(outputs.joint_names)
        for field, send, names in self._rows:
            values = getattr(outputs, field)
            if values is not None:
                send(sec, nanosec, values, getattr(outputs, names) if names else None)
        for field, sends in self._group_rows:
            values = getattr(outputs, field)
            if values is not None:
                for group, send in sends:
                    send(sec, nanosec, values[group])
