"""Forward-dynamics requests and ``~/trajectory`` served from serialized CDR (issue 12, 11.7).

The typed path (``DynamicsTransport.forward_dynamics_callback`` and ``trajectory_callback``)
lets rclpy build one Python object per point before anything is checked: a 10⁶-point request
costs seconds and a gigabyte before ``forward_dynamics.max_points`` refuses it. Here the
subscription takes the bytes (``raw=True``) and

1. :func:`~robot_dynamics_ros.ros.cdr.read_trajectory_head` reads the header, the joint names
   (at most ``max_joint_names``) and the claimed points count, no point;
2. the server's ``admit`` checks the count against ``forward_dynamics.max_points`` (and the
   model, the lifecycle state), then :func:`~robot_dynamics_ros.ros.cdr.decode_joint_trajectory`
   checks it against the bytes that remain, so an oversized request is refused in
   microseconds, whatever its size;
3. uniform points are read with strided numpy views, validated by
   :func:`~robot_dynamics_ros.ros.messages.model_order_arrays` (the typed path's checks and
   reasons, shared), and the answer is written as CDR.

:func:`forward_dynamics_answer` and :func:`trajectory_answer` hold that logic without rclpy;
:class:`BatchRequestBytes` subscribes and publishes. The worker process
(:mod:`robot_dynamics_ros.ros.fd_worker`) uses the same functions on its own server.

Differences from the typed path, both only for bytes that the typed path never sees (rmw drops
what it cannot deserialize): a malformed forward-dynamics request is answered with
``malformed request: <reason>`` (response and error, when its header can be read; else only
the error, with an empty name), and a malformed ``~/trajectory`` is counted as
``bad_trajectory``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import functools
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.publisher import Publisher
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.ros import cdr, messages
from robot_dynamics_ros.ros.answer_gate import AnswerGate
from robot_dynamics_ros.ros.messages import RequestError
from robot_dynamics_ros.ros.qos import request_qos
from robot_dynamics_ros.server.dynamics_server import DynamicsServer, Rejection


@dataclass(frozen=True)
class BatchTopics:
    """The topics of the two batch interfaces (default: relative to the serving node)."""

    request: str = "~/forward_dynamics/request"
    response: str = "~/forward_dynamics/response"
    error: str = "~/forward_dynamics/error"
    trajectory: str = "~/trajectory"
    trajectory_out: str = "~/trajectory_with_effort"

    def resolved(self, node: Node) -> BatchTopics:
        """The absolute names ``node`` resolves these to (its remappings included)."""
        return BatchTopics(*(node.resolve_topic_name(name) for name in (
            self.request, self.response, self.error, self.trajectory, self.trajectory_out)))


@dataclass(frozen=True)
class FdAnswer:
    """What to publish for one forward-dynamics request.

    ``response``: the serialized ``~/forward_dynamics/response`` (None when not even the
    request's header could be read); ``error``: the reason when refused (None: answered).
    """

    request_id: str
    response: bytes | None
    error: str | None = None


def _decoded(data: bytes, head: cdr.TrajectoryHead, serving) -> tuple:
    """(decoded points, point_field function) of ``data`` (raises :class:`cdr.CdrError`)."""
    decoded = cdr.decode_joint_trajectory(data, head=head)
    return decoded, functools.partial(messages.decoded_point_field, decoded.fields,
                                      decoded.lengths)


def forward_dynamics_answer(server: DynamicsServer, data: bytes, now: float) -> FdAnswer:
    """Answer one serialized forward-dynamics request: response bytes, or why it is refused.

    Same checks, order and reasons as the typed path (``forward_dynamics_response``); a
    refusal is counted with ``server.forward_dynamics_failed``.
    """
    answer = _forward_dynamics(server, data, now)
    if answer.error is not None:
        server.forward_dynamics_failed(answer.request_id, answer.error, now)
    return answer


def _forward_dynamics(server: DynamicsServer, data: bytes, now: float) -> FdAnswer:
    try:
        head = cdr.read_trajectory_head(data, max_names=server.settings.max_joint_names)
    except cdr.CdrError as error:
        server.admit("forward_dynamics", 0, now)  # counted as a request, like any other
        return FdAnswer("", None, f"malformed request: {error}")
    refused = functools.partial(FdAnswer, head.frame_id, head.empty_copy())
    try:
        serving = server.admit("forward_dynamics", head.point_count, now)
        if isinstance(serving, Rejection):  # from here on one model answers the whole request
            return refused(serving.detail)
        try:
            decoded, point_field = _decoded(data, head, serving)
        except cdr.CdrError as error:
            return refused(f"malformed request: {error}")
        try:
            request = messages.model_order_arrays(
                head.joint_names, decoded.point_count, point_field, serving, True,
                effort_required=True, fields=messages.REQUEST_FIELDS)
        except RequestError as error:
            return refused(str(error))
        accelerations = server.forward_dynamics(
            serving, *(request.arrays[field] for field in messages.REQUEST_FIELDS), now)
        if isinstance(accelerations, Rejection):
            return refused(accelerations.detail)
        full = messages.joint_columns(head.joint_names, accelerations, request, serving)
        return FdAnswer(head.frame_id, cdr.encode_trajectory_response(data, decoded, full))
    except Exception as error:  # noqa: BLE001 - the typed path's `guarded`: never die
        what = f"{type(error).__name__}: {error}"
        server.reject("internal_error", f"forward_dynamics_callback: {what}", now)
        return refused(f"internal error: {what}")


def trajectory_answer(server: DynamicsServer, data: bytes, now: float) -> bytes | None:
    """``~/trajectory_with_effort`` for one serialized ``~/trajectory``, or None if refused.

    Same checks and rejection reasons (counted on ``server``) as ``trajectory_callback``.
    """
    try:
        head = cdr.read_trajectory_head(data, max_names=server.settings.max_joint_names)
    except cdr.CdrError as error:
        server.reject("bad_trajectory", f"~/trajectory: malformed: {error}", now)
        return None
    try:
        serving = server.admit("trajectory", head.point_count, now)
        if isinstance(serving, Rejection):
            return None
        try:
            decoded, point_field = _decoded(data, head, serving)
        except cdr.CdrError as error:
            server.reject("bad_trajectory", f"~/trajectory: malformed: {error}", now)
            return None
        try:
            request = messages.model_order_arrays(head.joint_names, decoded.point_count,
                                                  point_field, serving, True)
        except RequestError as error:
            server.reject("bad_trajectory", f"~/trajectory: {error}", now)
            return None
        torques = server.trajectory_efforts(
            serving, *(request.arrays[field] for field in messages.STATE_FIELDS), now)
        if isinstance(torques, Rejection):
            return None
        return cdr.encode_trajectory_response(
            data, decoded, messages.joint_columns(head.joint_names, torques, request),
            "effort")
    except Exception as error:  # noqa: BLE001 - the typed path's `guarded`: never die
        server.reject("internal_error",
                      f"trajectory_callback: {type(error).__name__}: {error}", now)
        return None


class BatchRequestBytes:
    """Raw subscriptions to the two batch topics of ``node``, answered through ``server``.

    :param hardware_id: the ``hardware_id`` of error statuses (the serving node's full name).
    :param publishers: ``(response, error, trajectory_with_effort)`` publishers to use (the
        node's own); None: created here on ``node`` (the worker process).
    :param topics: the topic names (absolute in the worker).
    :param on_receive: called before a message is handled (the worker applies the node's
        newest state first); False: the message is dropped unanswered (the worker's node is
        gone: its answers must not outlive it). ``on_answered``: after it is handled, before
        the answer is published (the worker sends its counts first).
    :param answers: the gate answers go through (:mod:`~robot_dynamics_ros.ros.answer_gate`:
        each waits for its requester's reader); None: one of its own on ``node``.
    """

    def __init__(self, node: Node, server: DynamicsServer, hardware_id: str,
                 publishers: tuple[Publisher, Publisher, Publisher] | None = None,
                 topics: BatchTopics = BatchTopics(),
                 clock: Callable[[], float] = time.monotonic,
                 on_receive: Callable[[], bool | None] = lambda: None,
                 on_answered: Callable[[], None] = lambda: None,
                 answers: AnswerGate | None = None):
        keep_all = request_qos()
        self.answers = (answers if answers is not None
                        else AnswerGate(node, node.get_logger().warning))
        self.server, self.hardware_id, self._clock = server, hardware_id, clock
        self._on_receive, self._on_answered = on_receive, on_answered
        if publishers is None:
            publishers = (node.create_publisher(JointTrajectory, topics.response, keep_all),
                          node.create_publisher(DiagnosticStatus, topics.error, keep_all),
                          node.create_publisher(JointTrajectory, topics.trajectory_out,
                                                keep_all))
        self._response_pub, self._error_pub, self._trajectory_pub = publishers
        self.subscriptions = [
            node.create_subscription(JointTrajectory, topic, callback, keep_all, raw=True)
            for topic, callback in ((topics.request, self.on_request),
                                    (topics.trajectory, self.on_trajectory))]

    def on_request(self, data: bytes) -> None:
        """Answer one serialized forward-dynamics request (response, and error if refused)."""
        if self._on_receive() is False:
            return
        answer = forward_dynamics_answer(self.server, data, self._clock())
        self._on_answered()
        requests = self.subscriptions[0]
        if answer.response is not None:
            self.answers.publish(self._response_pub, answer.response, requests)
        if answer.error is not None:
            self.answers.publish(self._error_pub, messages.request_error_status(
                answer.request_id, answer.error, self.hardware_id), requests)

    def on_trajectory(self, data: bytes) -> None:
        """Publish one serialized ``~/trajectory`` with its efforts, unless refused."""
        if self._on_receive() is False:
            return
        answer = trajectory_answer(self.server, data, self._clock())
        self._on_answered()
        if answer is not None:
            self.answers.publish(self._trajectory_pub, answer)  # any reader: a pipeline
