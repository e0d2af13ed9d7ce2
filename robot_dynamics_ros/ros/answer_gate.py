"""Answers to requests held until the requester can receive them.

The node answers on topics (``~/forward_dynamics/response`` and ``/error``,
``~/trajectory_with_effort``), and DDS matches the two ends of each topic on its own: a
request can arrive, because the server's request reader has matched the client's writer,
before the server's answer writer has matched the client's answer reader. An answer published
then goes to nobody (the topics are volatile), and the client waits for its timeout. Measured
here (2026-12-24, ``dynamics_node`` started anew for each of 50 requests, two busy loops on the
two cores): 3 of 50 first requests were answered with no reader matched and never arrived;
the suite's rare "first forward-dynamics request unanswered in 10 s" failures had this
symptom. ROS 2 services meet the same race (ros2/rmw_fastrtps#842, #390): rmw_fastrtps's
service server waits up to 100 ms for the client's response reader, rmw_cyclonedds's
(ros2/rmw_cyclonedds#187) until its response writer has matched as many readers as its request
reader has writers; OMG DDS-RPC 1.0, 7.6.2, describes a full fix that needs discovery data
ROS topics do not carry.

:class:`AnswerGate` applies rmw_cyclonedds's rule to topics: an answer is published once its
topic has matched at least as many readers as the request topic has writers (one reader at
least), or after :data:`HOLD_LIMIT` s, whichever comes first. A requester that asks and listens
(:class:`~robot_dynamics_ros.ros.forward_dynamics_client.ForwardDynamicsClient`, a probe with a
publisher and a subscription) is then matched; one that only asks (``ros2 topic pub`` without
an echo) gets its answers ``HOLD_LIMIT`` s late, logged. Answers leave in the order they were
given, whichever topic they are on. The counts are rcl calls (~4 µs) per answer, not per
joint_states message.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
import time

from rclpy.clock import Clock, ClockType

#: Longest an answer waits for its topic to match the requesters, s. A match took well under
#: a second in the runs that showed the race; a client's timeout is seconds (default 10 s).
HOLD_LIMIT = 2.0
#: How often held answers are looked at, s (a timer that runs only while one is held).
HOLD_POLL = 0.01


class AnswerGate:
    """Publishes answers once their topic has matched the requesters (or after a limit).

    :param node: the node whose timer looks at held answers (steady clock: sim time paused
        must not hold answers forever).
    :param log: ``log(text)`` for an answer sent without a match (throttled by the caller's
        logger or not; called at most once per :data:`HOLD_LIMIT`).
    :param clock: monotonic seconds (tests pass their own).
    """

    def __init__(self, node, log: Callable[[str], None] = lambda text: None,
                 clock: Callable[[], float] = time.monotonic, hold_limit: float = HOLD_LIMIT,
                 poll: float = HOLD_POLL):
        self._held: deque = deque()  # (deadline, publisher, message, requests)
        self._log, self._clock, self._hold_limit = log, clock, hold_limit
        self._last_logged = -float("inf")
        #: Answers sent at the limit without their topic matched (diagnostics, tests).
        self.sent_unmatched = 0
        self._timer = node.create_timer(poll, self.flush,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()

    @property
    def held(self) -> int:
        """Answers waiting for a match."""
        return len(self._held)

    def publish(self, publisher, message, requests) -> None:
        """Publish ``message`` on ``publisher`` now if the requesters are matched, else later.

        :param requests: the request subscription; its publisher count is the number of
            requesters (each should have a reader of ``publisher``'s topic).
        """
        if not self._held and _matched(publisher, requests):
            publisher.publish(message)
            return
        self._held.append((self._clock() + self._hold_limit, publisher, message, requests))
        if self._timer.is_canceled():
            self._timer.reset()

    def flush(self) -> None:
        """Send the held answers whose topic has matched or whose limit has passed, in order."""
        held = self._held
        while held:
            deadline, publisher, message, requests = held[0]
            if not _matched(publisher, requests):
                now = self._clock()
                if now < deadline:
                    break
                self.sent_unmatched += 1
                if now - self._last_logged >= self._hold_limit:
                    self._last_logged = now
                    self._log(
                        f"an answer on {publisher.topic_name} waited {self._hold_limit:.1f} s "
                        f"for its requester and was sent with "
                        f"{publisher.get_subscription_count()} of "
                        f"{requests.get_publisher_count()} requesters' readers matched: a "
                        "requester without a subscription to the answers (e.g. ros2 topic "
                        "pub alone), or discovery slower than that")
            held.popleft()
            try:
                publisher.publish(message)
            except Exception as error:  # noqa: BLE001 - a timer's callback: never into spin
                self._log(f"an answer on {publisher.topic_name} could not be sent: "
                          f"{type(error).__name__}: {error}")
        if not held:
            self._timer.cancel()


def _matched(publisher, requests) -> bool:
    """Whether ``publisher`` has matched as many readers as ``requests`` has writers (≥ 1)."""
    return publisher.get_subscription_count() >= max(1, requests.get_publisher_count())
