"""``ForwardDynamicsClient``: forward dynamics from a ``robot_dynamics`` node, like a service.

The node answers forward-dynamics requests on topics (so that a batch of 10⁵ states is one
message, not 10⁵ service calls): a request is a ``trajectory_msgs/JointTrajectory`` on
``<server>/forward_dynamics/request`` whose ``header.frame_id`` is a request id; the answer is
the same trajectory on ``<server>/forward_dynamics/response`` with every point's
``accelerations`` filled, or, on error, a response without points plus a
``diagnostic_msgs/DiagnosticStatus`` (``name`` = request id, ``message`` = reason) on
``<server>/forward_dynamics/error``. This client hides that correlation: it numbers its
requests, ignores answers to other clients (several clients share the topics), and resolves an
``rclpy.task.Future`` per request, like ``rclpy.client.Client.call_async``.

Units: positions in rad (revolute, continuous) or m (prismatic), velocities in rad/s or m/s,
efforts in N·m or N, accelerations in rad/s² or m/s²; one column per name of ``joint_names``.

Example (a node spun by an executor in another thread)::

    client = ForwardDynamicsClient(node)                  # server '/robot_dynamics'
    result = client.call(UR5_JOINTS, positions=np.zeros(6), velocities=None,
                         efforts=np.zeros(6), timeout_sec=5.0)
    result.accelerations          # (1, 6) array, rad/s²: the UR5 falling from q = 0
"""

from __future__ import annotations

import atexit
from dataclasses import dataclass
import itertools
import threading
import time
from uuid import uuid4
import weakref

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.ros.messages import PointFieldError, set_point_field, stack_point_field
from robot_dynamics_ros.ros.qos import request_qos

#: QoS of the three forward-dynamics topics on the node: reliable, keep all, volatile.
FORWARD_DYNAMICS_QOS = request_qos()

#: Period of the client's housekeeping timer while requests are pending (s): it sends held
#: requests once the server is discovered and fails requests whose timeout has passed.
CHECK_PERIOD = 0.02

#: At interpreter exit with the timer still running, the client cancels it and waits this long
#: (s) so that an executor spinning in a daemon thread is back in an endless wait before the
#: interpreter finalizes (see :meth:`ForwardDynamicsClient._stop_at_exit`).
EXIT_SETTLE = 3 * CHECK_PERIOD

#: At interpreter exit with the node's context still up, the client shuts it down (so that an
#: executor spinning it in a daemon thread leaves ``spin()``) and waits at most this long (s)
#: for the daemon threads to end before the interpreter finalizes.
EXIT_JOIN_TIMEOUT = 2.0

#: Extra time (s) :meth:`ForwardDynamicsClient.call` waits beyond ``timeout_sec`` for the timer
#: to resolve the future before it concludes that the node is not being spun.
CALL_MARGIN = 1.0


class ForwardDynamicsError(RuntimeError):
    """The server refused the request; ``reason`` is its explanation (from the error status)."""

    def __init__(self, reason: str, request_id: str = ""):
        super().__init__(reason)
        self.reason = reason
        self.request_id = request_id


class ForwardDynamicsTimeout(TimeoutError):
    """No answer in time: no server discovered, or no response (e.g. the node was killed)."""


@dataclass(frozen=True)
class ForwardDynamicsResult:
    """One answered request.

    :ivar joint_names: the column order of ``accelerations`` (the names of the request).
    :ivar accelerations: (N, n) array, rad/s² or m/s², row i for state i of the request.
    :ivar request_id: the id sent in ``header.frame_id``.
    :ivar response: the raw response message (points echo the request's inputs).
    """

    joint_names: tuple[str, ...]
    accelerations: np.ndarray
    request_id: str
    response: JointTrajectory


@dataclass
class _PendingRequest:
    future: Future
    message: JointTrajectory
    point_count: int
    deadline: float | None  # time.monotonic() s, None = wait forever
    timeout_sec: float | None
    sent: bool = False
    refused: bool = False  # an empty response arrived; the reason comes on the error topic


def _states(values, label: str, width: int) -> np.ndarray:
    """(N, width) float64 array from an (N, width) or (width,) array-like."""
    array = np.asarray(values, dtype=float)
    if array.ndim == 1:
        array = array[np.newaxis, :]
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{label} must have shape (N, {width}) or ({width},), got "
                         f"{np.shape(values)}")
    return array


class ForwardDynamicsClient:
    """Client of the forward-dynamics topics of one ``robot_dynamics`` node.

    Creates, on ``node``: a reliable keep-all publisher on ``<server>/forward_dynamics/request``,
    reliable keep-all subscriptions on ``<server>/forward_dynamics/response`` and
    ``<server>/forward_dynamics/error``, and a steady-clock timer (:data:`CHECK_PERIOD`, only
    running while requests are pending). Nothing is answered unless ``node`` is spun by an
    executor. Thread-safe: :meth:`call_async` may be called from any thread.

    Teardown: :meth:`destroy` (idempotent, also usable as ``with ForwardDynamicsClient(node) as
    client:``) cancels the pending futures and removes the entities. When the node's context
    shuts down, or the interpreter exits, with requests still pending, the timer is cancelled
    and the futures are cancelled, so a forgotten request does not keep waking an executor
    that spins in a daemon thread (its wake-ups during interpreter finalization abort the
    process: "terminate called without an active exception").

    :param node: the node that owns the entities (spun by the caller).
    :param server: fully qualified name of the dynamics node (``/robot_dynamics``).
    """

    def __init__(self, node: Node, server: str = "/robot_dynamics"):
        self._node = node
        self._server = server.rstrip("/") or "/"
        prefix = f"{self._server}/forward_dynamics"
        self._lock = threading.Lock()
        self._pending: dict[str, _PendingRequest] = {}
        self._id_prefix = uuid4().hex
        self._counter = itertools.count()
        #: Request subscriptions matched when requests were last sent: a rise means a server
        #: (re)appeared, e.g. restarted before DDS noticed the old one died, and may have missed
        #: requests sent meanwhile; those are sent again (answers are matched by id, once).
        self._matched_servers = 0
        self._request_pub = node.create_publisher(JointTrajectory, f"{prefix}/request",
                                                  FORWARD_DYNAMICS_QOS)
        self._response_sub = node.create_subscription(
            JointTrajectory, f"{prefix}/response", self.response_callback, FORWARD_DYNAMICS_QOS)
        self._error_sub = node.create_subscription(
            DiagnosticStatus, f"{prefix}/error", self.error_callback, FORWARD_DYNAMICS_QOS)
        self._timer = node.create_timer(CHECK_PERIOD, self.check_callback,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME),
                                        autostart=False)
        self._destroyed = False
        reference = weakref.ref(self)

        def stop(settle: float) -> None:
            client = reference()
            if client is not None:
                client._stop_pending(settle)

        def at_exit() -> None:
            client = reference()
            if client is not None:
                client._stop_pending(EXIT_SETTLE)
                client._end_spinning_threads(EXIT_JOIN_TIMEOUT)

        self._stop_at_exit = at_exit
        atexit.register(at_exit)
        node.context.on_shutdown(lambda: stop(EXIT_SETTLE))

    @property
    def server(self) -> str:
        """Fully qualified name of the server node."""
        return self._server

    def server_is_ready(self) -> bool:
        """True when the server's request subscription and both its answer topics are matched."""
        return (self._request_pub.get_subscription_count() > 0
                and self._response_sub.get_publisher_count() > 0
                and self._error_sub.get_publisher_count() > 0)

    @property
    def pending_count(self) -> int:
        """Requests not answered yet (held for discovery or in flight)."""
        with self._lock:
            return len(self._pending)

    # ------------------------------------------------------------------ requests
    def _request_message(self, joint_names, positions, velocities, efforts):
        names = [str(name) for name in joint_names]
        width = len(names)
        if width == 0:
            raise ValueError("joint_names is empty")
        positions = _states(positions, "positions", width)
        efforts = _states(efforts, "efforts", width)
        count = positions.shape[0]
        if count == 0:
            raise ValueError("no states to compute")
        if efforts.shape[0] != count:
            raise ValueError(f"{count} positions but {efforts.shape[0]} efforts")
        message = JointTrajectory(joint_names=names)
        message.header.stamp = self._node.get_clock().now().to_msg()
        message.points = [JointTrajectoryPoint() for _ in range(count)]
        set_point_field(message.points, "positions", positions)
        if velocities is not None:
            velocities = _states(velocities, "velocities", width)
            if velocities.shape[0] != count:
                raise ValueError(f"{count} positions but {velocities.shape[0]} velocities")
            set_point_field(message.points, "velocities", velocities)
        set_point_field(message.points, "effort", efforts)
        return message, count

    def call_async(self, joint_names, positions, velocities, efforts,
                   timeout_sec: float | None = None) -> Future:
        """Send one request (N states) and return a future of its :class:`ForwardDynamicsResult`.

        The request is held until the server is discovered (:meth:`server_is_ready`), then
        published once. The future fails with :class:`ForwardDynamicsError` when the server
        refuses the request (its reason) and with :class:`ForwardDynamicsTimeout` when
        ``timeout_sec`` passes first (no server discovered, or no answer); with
        ``timeout_sec=None`` it waits forever. The timeout is measured on the steady clock and
        enforced by a timer of the node, so the future resolves even if the server dies.

        :param joint_names: n joint names (any order; a subset is refused by the server unless
            the missing joints are locked or mimic followers).
        :param positions: (N, n) or (n,) array-like, rad or m.
        :param velocities: (N, n) or (n,) array-like, rad/s or m/s; None = zeros.
        :param efforts: (N, n) or (n,) array-like, N·m or N.
        :param timeout_sec: seconds from now, or None.
        :raises ValueError: inconsistent shapes (nothing is sent).
        :raises RuntimeError: the client was destroyed.
        """
        if self._destroyed:
            raise RuntimeError("this ForwardDynamicsClient was destroyed")
        message, count = self._request_message(joint_names, positions, velocities, efforts)
        request_id = f"{self._id_prefix}-{next(self._counter)}"
        message.header.frame_id = request_id
        future = Future()
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        pending = _PendingRequest(future, message, count, deadline, timeout_sec)
        send_now = self.server_is_ready()
        with self._lock:
            pending.sent = send_now
            if send_now:
                self._matched_servers = max(self._matched_servers,
                                            self._request_pub.get_subscription_count())
            self._pending[request_id] = pending
            if self._timer.is_canceled():
                self._timer.reset()
        if send_now:
            self._request_pub.publish(message)
        return future

    def call(self, joint_names, positions, velocities, efforts, timeout_sec: float | None = 5.0,
             executor=None) -> ForwardDynamicsResult:
        """Blocking :meth:`call_async`: the result, or raise its error or timeout.

        Like ``rclpy.client.Client.call``, without ``executor`` this waits on an event and needs
        the node to be spun by an executor in ANOTHER thread (calling it from a callback of a
        single-threaded executor would wait ``timeout_sec`` + :data:`CALL_MARGIN` and fail).
        With ``executor`` (one that holds the node, not spinning elsewhere), this spins it
        until the answer arrives.

        :raises ForwardDynamicsError: the server refused the request (its reason).
        :raises ForwardDynamicsTimeout: no answer within ``timeout_sec`` s.
        """
        future = self.call_async(joint_names, positions, velocities, efforts, timeout_sec)
        wait = None if timeout_sec is None else timeout_sec + CALL_MARGIN
        if executor is not None:
            executor.spin_until_future_complete(future, timeout_sec=wait)
        else:
            answered = threading.Event()
            future.add_done_callback(lambda _: answered.set())
            answered.wait(wait)
        if not future.done():
            self._forget(future)
            future.cancel()
            raise ForwardDynamicsTimeout(
                f"no answer from {self._server} within {timeout_sec} s and the client's timer "
                "did not run: is the node being spun by an executor?")
        return future.result()

    def _forget(self, future: Future) -> None:
        with self._lock:
            for request_id, pending in list(self._pending.items()):
                if pending.future is future:
                    del self._pending[request_id]

    # ------------------------------------------------------------------ callbacks
    def response_callback(self, message: JointTrajectory) -> None:
        """Resolve the future of one of our requests (answers to other clients are ignored)."""
        request_id = message.header.frame_id
        with self._lock:
            pending = self._pending.get(request_id)
            if pending is None:
                return
            if not message.points:
                # A refusal: the reason arrives on the error topic (in either order).
                pending.refused = True
                return
            del self._pending[request_id]
        names = tuple(message.joint_names)
        try:
            if list(names) != list(pending.message.joint_names):
                raise PointFieldError("joint_names differ from the request's")
            if len(message.points) != pending.point_count:
                raise PointFieldError(f"{len(message.points)} points for "
                                      f"{pending.point_count} requested")
            accelerations = stack_point_field(message.points, "accelerations", len(names), True)
        except PointFieldError as error:
            pending.future.set_exception(
                ForwardDynamicsError(f"malformed response: {error}", request_id))
            return
        pending.future.set_result(ForwardDynamicsResult(names, accelerations.copy(), request_id,
                                                        message))

    def error_callback(self, status: DiagnosticStatus) -> None:
        """Fail the future of one of our requests with the server's reason."""
        with self._lock:
            pending = self._pending.pop(status.name, None)
        if pending is not None:
            pending.future.set_exception(ForwardDynamicsError(status.message, status.name))

    def check_callback(self) -> None:
        """Send held requests once the server is discovered; time out overdue ones."""
        now = time.monotonic()
        ready = self.server_is_ready()
        servers = self._request_pub.get_subscription_count()
        to_send, expired = [], []
        with self._lock:
            for request_id, pending in list(self._pending.items()):
                if pending.future.cancelled():
                    del self._pending[request_id]
                elif pending.deadline is not None and now >= pending.deadline:
                    del self._pending[request_id]
                    expired.append(pending)
                elif ready and (not pending.sent or (servers > self._matched_servers
                                                     and not pending.refused)):
                    pending.sent = True
                    to_send.append(pending)
            if ready or servers < self._matched_servers:
                self._matched_servers = servers
            if not self._pending:
                self._timer.cancel()
        for pending in to_send:
            self._request_pub.publish(pending.message)
        for pending in expired:
            request_id = pending.message.header.frame_id
            if pending.refused:
                error = ForwardDynamicsError("the server refused the request (its error status "
                                             f"did not arrive within {pending.timeout_sec} s)",
                                             request_id)
            elif not pending.sent:
                error = ForwardDynamicsTimeout(
                    f"no forward dynamics server at {self._server} within "
                    f"{pending.timeout_sec} s (request {request_id} not sent)")
            else:
                error = ForwardDynamicsTimeout(
                    f"no response from {self._server} within {pending.timeout_sec} s "
                    f"(request {request_id})")
            pending.future.set_exception(error)

    def _stop_pending(self, settle: float) -> None:
        """Cancel the timer and the pending futures; wait ``settle`` s if the timer was running.

        Called at context shutdown and at interpreter exit: a cancelled timer no longer sets
        the executor's wait timeout, so after at most one more period an executor spinning in
        another thread waits without end (or, after a shutdown, leaves its spin loop) instead
        of waking every :data:`CHECK_PERIOD` while the interpreter finalizes.
        """
        with self._lock:
            pending, self._pending = list(self._pending.values()), {}
            try:
                running = not self._destroyed and not self._timer.is_canceled()
                if running:
                    self._timer.cancel()
            except InvalidHandle:  # the node (and its timer) was destroyed before the client
                running = False
        for request in pending:
            request.future.cancel()
        if running and settle > 0:
            time.sleep(settle)

    def _end_spinning_threads(self, timeout: float) -> None:
        """At interpreter exit: stop whatever still spins the node, so nothing wakes later.

        A daemon thread left in ``executor.spin()`` is woken by any late message (e.g. the
        answer to a request this exit cancelled) or DDS event while the interpreter finalizes,
        and a thread that re-enters Python then aborts the process ("terminate called without
        an active exception", exit 134). Shutting the context down makes ``spin()`` return;
        joining the daemon threads (the non-daemon ones were joined before ``atexit``) lets
        them end first. Bounded by ``timeout`` s in all.
        """
        import rclpy

        context = self._node.context
        if context.ok():
            rclpy.try_shutdown(context=context)
        deadline = time.monotonic() + timeout
        for thread in threading.enumerate():
            if thread is not threading.current_thread() and thread.daemon:
                thread.join(max(0.0, deadline - time.monotonic()))

    def destroy(self) -> None:
        """Cancel pending futures; remove the client's publisher, subscriptions and timer.

        Idempotent. Call it before ``node.destroy_node()``; stop (and join) an executor that
        spins the node in another thread before the interpreter exits.
        """
        if self._destroyed:
            return
        self._stop_pending(0.0)
        self._destroyed = True
        atexit.unregister(self._stop_at_exit)
        self._node.destroy_timer(self._timer)
        self._node.destroy_subscription(self._error_sub)
        self._node.destroy_subscription(self._response_sub)
        self._node.destroy_publisher(self._request_pub)

    def __enter__(self) -> ForwardDynamicsClient:
        """``with ForwardDynamicsClient(node) as client:`` destroys the client at the end."""
        return self

    def __exit__(self, *exc_info) -> None:
        """Destroy the client (see :meth:`destroy`)."""
        self.destroy()
