"""Answers to requests held until the requester can receive them.

The node answers on topics (``~/forward_dynamics/response`` and ``/error``,
``~/trajectory_with_effort``), and DDS matches the two ends of each topic on its own: a request
can arrive, because the server's request reader has matched the client's writer, before the
server's answer writer has matched the client's answer reader. An answer published then goes to
nobody (the topics are volatile), and the client waits for its timeout. Measured here
(2026-12-24, ``dynamics_node`` started anew for each first request while two shell loops forked
processes; ``bench/first_answer_probe.py`` and an earlier script, the record in
``bench/results/local/first_answer-20261224.md``): 13 of 130 first requests went unanswered
(the three so logged were answered with no reader matched; eight of the nine of the probe's
run came in a row), with this gate 0 of 100 under the same churn. The suite's
rare "first forward-dynamics request unanswered in 10 s" failures had this symptom. ROS 2
services meet the same race (ros2/rmw_fastrtps#842, #390): rmw_fastrtps's service server waits
up to 100 ms for the client's response reader, rmw_cyclonedds's (ros2/rmw_cyclonedds#187) until
its response writer has matched as many readers as its request reader has writers; OMG DDS-RPC
1.0, 7.6.2, describes a full fix that needs discovery data ROS topics do not carry.

:class:`AnswerGate` holds an answer, one queue per answer topic, at most :data:`HOLD_LIMIT` s
(then it goes out anyway, logged), while either of two rules says its requester may not hear
it yet:

* **the count** (rmw_cyclonedds's rule): the answer topic has matched fewer readers than the
  request topic has writers (one reader at least; :meth:`AnswerGate.publish` without a request
  topic: one reader suffices and only this rule applies);
* **the participants**: some participant (a process's or context's DDS participant: the first
  12 bytes of its endpoints' gids) that publishes on the request topic has no subscription on
  the answer topic in the node's graph. The count alone is fooled by a reader that is not a
  requester's: a listener that does not ask (``ros2 topic echo``, ``ros2 bag record``) or a
  departed client's reader not yet unmatched stands in for a new requester whose reader has
  not matched, and that requester's first answer was lost (a test on real nodes failed so on
  main). rclpy does not give a message's publisher, so the rule asks for every requester's
  participant, not the sender's; and it is per participant, not per requester: a process
  that already subscribes (an old client, a monitor) covers a new client it makes, which then
  has the count rule only. The graph and the matching are apart for a moment (a reader
  was listed ~0.1 ms before the writer had matched it, seen here): the answer also waits while
  the graph lists more answer readers than are matched, or fewer request writers. Applied
  where gids are DDS GUIDs (:data:`GUID_RMWS`).

A requester that asks and listens
(:class:`~robot_dynamics_ros.ros.forward_dynamics_client.ForwardDynamicsClient`, a probe with a
publisher and a subscription) is then matched. Each queue learns what does not come, by how
long it stands while answers are held (a stretch ends when the queue empties), whichever answer
it holds: a participant that has asked without subscribing for :data:`DEAF_AFTER` s (a ``ros2
topic pub``) holds no answer after that and its matched request writers leave the count, and
the part of a count shortfall or of the graph's lag that stood :data:`HOLD_LIMIT` s is expected
from then on (a participant is forgotten once it subscribes, leaves or makes a request writer
it did not have; a shortfall or lag once a smaller one is seen). So a requester that began to
ask a moment before is still waited for, and a flood that the cap (:data:`HOLD_MAX`) pushes out
before any answer reaches its limit is learnt all the same. An answer sent at its limit, past
the cap, let go by what was just learnt, or unchecked because the counts could not be read, is
counted (:attr:`AnswerGate.sent_unmatched`, ``answers_sent_unmatched`` in the node's
diagnostics): each may have been lost. A surplus of readers is not counted on (counting on it
held the next answer 2 s each time such a listener left). Answers on one topic keep their
order; topics do not wait for each other (a refusal's empty response and its reason may arrive
in either order, as the client expects). The counts are rcl calls (~4 µs) and the graph two
queries per answer, not per joint_states message (both together 28 µs with one requesting
process and one reader, 270 µs with ten of each, seen here; while answers are held, every
:data:`HOLD_POLL`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
import time
from typing import NamedTuple

from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.utilities import get_rmw_implementation_identifier

#: Longest an answer waits for its topic to match the requesters, s. A match took well under
#: a second in the runs that showed the race; a client's timeout is seconds (default 10 s).
HOLD_LIMIT = 2.0
#: How long a participant may ask without subscribing to the answers before it is taken for
#: one that never will (a ``ros2 topic pub``), s. Shorter than the limit: the answers held
#: behind such a requester go out together, and a ``ros2 topic echo`` of them (keep-last 10)
#: beside a ``ros2 topic pub -r 10`` got 60 of 71 with 2 s, 44 of 48 with 1 s (the suite
#: running meanwhile), 70 of 70 with 0.5 s; 58 of 58 with the count rule alone, 62 of 62 with
#: 1 s and ``--qos-depth 100`` (2026-12-24). Not shorter: a new client's reader took up to
#: ~0.5 s to match here under process churn (first answers within 0.04-0.51 s with the gate),
#: and one taken for deaf would lose its first answer.
DEAF_AFTER = 1.0
#: How often held answers are looked at, s (a timer that runs only while one is held).
HOLD_POLL = 0.01
#: Answers held per topic at most; one more sends the oldest at once (a 10⁵-point answer is
#: ~20 MB: the queue must not grow with a flood of requests while a reader is missing).
HOLD_MAX = 16
#: RMW implementations (prefixes) whose endpoint gids are DDS GUIDs, 12 bytes of participant
#: (GUID prefix) and 4 of entity id: rmw_fastrtps (seen here), rmw_cyclonedds (its
#: ``convert_guid_to_gid`` copies the GUID). Elsewhere only the count rule applies.
GUID_RMWS = ("rmw_fastrtps", "rmw_cyclonedds")
#: Bytes of a gid that name its participant.
PARTICIPANT_BYTES = 12


def participant(gid) -> bytes:
    """The participant (DDS GUID prefix) of a ``TopicEndpointInfo.endpoint_gid``."""
    return bytes(gid[:PARTICIPANT_BYTES])


class _Held(NamedTuple):
    """A held answer: when it goes out anyway (monotonic s), and the message."""

    deadline: float
    message: object


class _Standing:
    """How long a count has stayed above what is expected, and its least value since then.

    What has stood for the limit is what is learnt: the least value over the whole window,
    so a part that came later (a requester that began to ask meanwhile) is not.
    """

    def __init__(self):
        self.since: float | None = None
        self.floor = 0

    def observe(self, value: int, expected: int, now: float, limit: float) -> int | None:
        """The value to expect from now on, once ``value > expected`` has stood ``limit`` s."""
        if value <= expected:
            self.since = None
            return None
        if self.since is None:
            self.since, self.floor = now, value
            return None
        self.floor = min(self.floor, value)
        if now - self.since < limit:
            return None
        learnt, self.since, self.floor = self.floor, now, value  # what is left: a new window
        return learnt


class _Topic:
    """One answer topic's queue and what it has learnt not to wait for.

    What holds answers is learnt by how long it stands while answers are held, not by which
    answer it holds: a requester's participant missing from the answer's subscribers for
    ``deaf_after`` s is taken for one that never listens (``ros2 topic pub``), and the part of
    a count shortfall or of the graph's lag that stood for the limit is expected from then
    on. So a requester that began to ask a moment ago is still waited for, and a flood that
    pushes answers out past the cap before any reaches its deadline is learnt all the same.
    """

    def __init__(self, requests):
        self.requests = requests  # the request subscription, or None (one reader suffices)
        self.held: deque[_Held] = deque()  # oldest first
        self.expected = 0  # readers short of the requesters that no longer hold answers (≥ 0)
        # Requesters' participants that never subscribed -> the gids of their request writers
        # (one that makes a writer not among them may have made a client: waited for again).
        self.deaf: dict[bytes, frozenset] = {}
        self.lag = 0  # graph and matching apart by this much no longer holds (≥ 0)
        self.missing_since: dict[bytes, float] = {}  # participant -> first seen missing
        self.short, self.lagging = _Standing(), _Standing()

    def emptied(self) -> None:
        """The queue is empty: nothing holds answers, nothing is looked at until the next one.

        What was standing stops standing: a count is anonymous, and what stands when the
        next answer is held may be a newcomer's (timed from then, not from before).
        """
        self.short.since = self.lagging.since = None
        self.missing_since = {}

    def shortfall(self, writers: int, readers: int, deaf_writers: int = 0) -> int:
        """Readers short of one per requester (one at least); negative: more readers.

        ``writers``, ``readers``: the request writers and answer readers matched now;
        ``deaf_writers``: request writers of participants learnt deaf, not requesters here.
        """
        return max(1, writers - deaf_writers) - readers

    def unheard(self, graph, publisher, now: float, writers: int,
                readers: int) -> tuple[set[bytes], int, dict[bytes, frozenset]]:
        """(requesters' participants with no answer subscription, discovery lag, writers).

        From the graph: the participants of the request topic's publishers less those of the
        answer topic's subscriptions (less those learnt deaf); the lag counts the request
        writers matched (``writers``) that the graph does not list yet (a requester the graph
        has not caught up with) and the answer readers the graph lists beyond those matched
        (``readers``: listed ~0.1 ms before, seen here); and each requesting participant's
        listed request writers (gids). Without a graph or a request topic: nothing.
        """
        endpoints = None if graph is None or self.requests is None else graph.endpoints(
            self.requests.topic_name, publisher.topic_name)
        if endpoints is None:
            return set(), 0, {}
        listed_writers, listed_readers = endpoints
        gids: dict[bytes, set] = {}
        for gid in listed_writers:
            gids.setdefault(participant(gid), set()).add(bytes(gid))
        asking = {key: frozenset(value) for key, value in gids.items()}
        listening = {participant(gid) for gid in listed_readers}
        # Forgotten: one that subscribed or left, or made a request writer it did not have.
        self.deaf = {key: asking[key] for key, known in self.deaf.items()
                     if key not in listening and key in asking and asking[key] <= known}
        missing = set(asking) - listening - set(self.deaf)
        self.missing_since = {key: self.missing_since.get(key, now) for key in missing}
        lag = max(0, writers - len(listed_writers)) + max(0, len(listed_readers) - readers)
        return missing, lag, asking

    def ready(self, publisher, graph, now: float, limit: float,
              deaf_after: float) -> tuple[bool, int, int]:
        """(whether an answer may go now, count shortfall, participants learnt deaf now).

        Both rules; what is seen to be smaller is learnt at once, a shortfall or lag that
        has stood for ``limit`` s and a participant missing for ``deaf_after`` s (see
        :class:`_Topic`) then.
        """
        writers = self.requests.get_publisher_count() if self.requests is not None else 0
        readers = publisher.get_subscription_count()
        missing, lag, asking = self.unheard(graph, publisher, now, writers, readers)
        deaf = {key for key in missing if now - self.missing_since[key] >= deaf_after}
        for key in deaf:
            self.deaf[key] = asking[key]
            del self.missing_since[key]  # timed afresh if it is forgotten as deaf
        # A deaf participant's writers are no requesters for the count either: those of them
        # that are matched (listed writers the subscription has not matched may be theirs).
        unmatched = max(0, sum(map(len, asking.values())) - writers)
        deaf_writers = sum(len(asking[key]) for key in self.deaf if key in asking)
        shortfall = self.shortfall(writers, readers, max(0, deaf_writers - unmatched))
        if shortfall < self.expected:
            # Never below 0: a surplus of readers (a listener that does not ask) comes and
            # goes by itself, and counting on it held the next answer up to the limit each
            # time a `ros2 topic echo --once` ended (measured: 5 of 5, 2 s each).
            self.expected = max(0, shortfall)
        learnt = self.short.observe(shortfall, self.expected, now, limit)
        if learnt is not None:
            self.expected = learnt
        self.lag = min(self.lag, lag)
        learnt = self.lagging.observe(lag, self.lag, now, limit)
        if learnt is not None:
            self.lag = learnt  # e.g. a listed reader whose QoS never matches
        ready = shortfall <= self.expected and not missing - deaf and lag <= self.lag
        return ready, shortfall, len(deaf)


class AnswerGate:
    """Publishes answers once their requesters can hear them (or after a limit).

    :param node: the node whose timer looks at held answers (steady clock: sim time paused
        must not hold answers forever) and whose graph the participant rule reads.
    :param log: ``log(text)`` for an answer sent without a match (at most once per
        :data:`HOLD_LIMIT`) and for one that could not be sent.
    :param clock: monotonic seconds (tests pass their own).
    :param participants: apply the participant rule (default: where the RMW's gids are DDS
        GUIDs, :data:`GUID_RMWS`).
    """

    def __init__(self, node, log: Callable[[str], None] = lambda text: None,
                 clock: Callable[[], float] = time.monotonic, hold_limit: float = HOLD_LIMIT,
                 poll: float = HOLD_POLL, hold_max: int = HOLD_MAX,
                 participants: bool | None = None, deaf_after: float = DEAF_AFTER):
        self._topics: dict = {}  # publisher -> _Topic
        self._log, self._clock = log, clock
        self._hold_limit, self._hold_max, self._deaf_after = hold_limit, hold_max, deaf_after
        if participants is None:
            participants = get_rmw_implementation_identifier().startswith(GUID_RMWS)
        self._graph = _Graph(node, log) if participants else None
        self._last_logged = -float("inf")
        #: Answers sent at the limit (or past HOLD_MAX) without their requesters matched.
        self.sent_unmatched = 0
        self._timer = node.create_timer(poll, self.flush,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()

    @property
    def held(self) -> int:
        """Answers waiting for a match, all topics."""
        return sum(len(topic.held) for topic in self._topics.values())

    def publish(self, publisher, message, requests=None) -> None:
        """Publish ``message`` on ``publisher`` now if the requesters are matched, else later.

        :param requests: the request subscription: its publisher count is the number of
            requesters, each with a reader of ``publisher``'s topic, and each publishing
            participant must have one (the participant rule). None: the answer's
            readers need not be its requesters (``~/trajectory_with_effort`` feeds whoever
            subscribes): one reader suffices.
        """
        topic = self._topics.get(publisher)
        if topic is None:
            topic = self._topics[publisher] = _Topic(requests)
        now = self._clock()
        if not topic.held:
            topic.emptied()  # whatever ended the last hold, nothing stands from before it
            if self._ready(publisher, topic, now):
                publisher.publish(message)
                return
        topic.held.append(_Held(now + self._hold_limit, message))
        if len(topic.held) > 1:
            self._drain(publisher, topic, now)  # what holds the older ones may be learnt now
        if len(topic.held) > self._hold_max:
            self._unmatched(publisher, f"was sent early ({self._hold_max} more wait behind it)")
            self._publish(publisher, topic.held.popleft().message)
        if topic.held and self._timer.is_canceled():
            self._timer.reset()

    def flush(self) -> None:
        """Send the held answers whose topic has matched or whose limit has passed, in order."""
        now = self._clock()
        for publisher, topic in self._topics.items():
            try:
                self._drain(publisher, topic, now)
            except Exception as error:  # noqa: BLE001 - a timer's callback: never into spin
                self._log(f"answers on {_name(publisher)} dropped: {type(error).__name__}: "
                          f"{error}")
                topic.held.clear()
                topic.emptied()
        if not any(topic.held for topic in self._topics.values()):
            self._timer.cancel()

    def _drain(self, publisher, topic: _Topic, now: float) -> None:
        """Send ``topic``'s held answers, oldest first, while they may go or are due."""
        while topic.held:
            ready = self._ready(publisher, topic, now)
            if not ready and now < topic.held[0].deadline:
                return
            if not ready:
                self._unmatched(publisher, f"waited {self._hold_limit:.1f} s for its "
                                "requester and was sent")
            self._publish(publisher, topic.held.popleft().message)
        topic.emptied()

    def close(self) -> None:
        """Send every held answer now (the node is stopping: late is better than lost)."""
        for publisher, topic in self._topics.items():
            while topic.held:
                self._publish(publisher, topic.held.popleft().message)
        self._timer.cancel()

    def _ready(self, publisher, topic: _Topic, now: float) -> bool:
        """Whether ``topic``'s next answer may go; one let go by learning is counted, logged."""
        expected, lag = topic.expected, topic.lag
        try:
            ready, shortfall, deaf = topic.ready(publisher, self._graph, now, self._hold_limit,
                                                 self._deaf_after)
        except Exception as error:  # noqa: BLE001 - a gate that cannot check never loses one
            self._unmatched(publisher, f"was sent unchecked: the gate could not count its "
                            f"requesters ({type(error).__name__}: {error})")
            return True
        if ready and (deaf or topic.expected > expected or topic.lag > lag):
            try:
                readers = publisher.get_subscription_count()
            except Exception:  # noqa: BLE001 - only for the log
                readers = 0
            waited = (f"{self._deaf_after:.1f} s for {deaf} requesting participant(s) with no "
                      "subscription to it" if deaf else
                      f"{self._hold_limit:.1f} s for its requester")
            self._unmatched(
                publisher, f"waited {waited}, with {readers} of {max(0, shortfall) + readers} "
                "readers matched (a requester that does not subscribe to the answers, e.g. "
                "ros2 topic pub, or discovery slower than that), and was sent; answers on this "
                "topic no longer wait for it")
        return ready

    def _unmatched(self, publisher, what: str) -> None:
        """Count an answer sent before its requesters were seen to hear it; log (throttled)."""
        self.sent_unmatched += 1
        now = self._clock()
        if now - self._last_logged >= self._hold_limit:
            self._last_logged = now
            self._log(f"an answer on {_name(publisher)} {what}")

    def _publish(self, publisher, message) -> None:
        try:
            publisher.publish(message)
        except Exception as error:  # noqa: BLE001 - from a timer's callback: never into spin
            self._log(f"an answer on {_name(publisher)} could not be sent: "
                      f"{type(error).__name__}: {error}")


def _name(publisher) -> str:
    return getattr(publisher, "topic_name", "?")


class _Graph:
    """The node's graph: the gids on a topic; a query that fails reads as no graph, logged once.

    The participant rule is a refinement: a graph that cannot be read must not hold answers,
    so then only the count rule applies. An rclpy node is asked through rclpy's own calls
    with the names as they are (already remapped: ``Node.get_publishers_info_by_topic``
    would remap them again) and without a ``TopicEndpointInfo`` per endpoint; anything else
    (the tests' stand-ins) through ``get_publishers_info_by_topic`` and
    ``get_subscriptions_info_by_topic``.
    """

    def __init__(self, node, log: Callable[[str], None]):
        self._node, self._log, self._failed = node, log, False
        self._raw = isinstance(node, Node)

    def endpoints(self, requests: str, answers: str) -> tuple[list, list] | None:
        """(gids of ``requests``' publishers, of ``answers``' subscriptions), or None."""
        try:
            if self._raw:
                handle = self._node.handle
                with handle:
                    writers = _rclpy.rclpy_get_publishers_info_by_topic(handle, requests, False)
                    readers = _rclpy.rclpy_get_subscriptions_info_by_topic(handle, answers,
                                                                           False)
                return ([info["endpoint_gid"] for info in writers],
                        [info["endpoint_gid"] for info in readers])
            return ([info.endpoint_gid
                     for info in self._node.get_publishers_info_by_topic(requests)],
                    [info.endpoint_gid
                     for info in self._node.get_subscriptions_info_by_topic(answers)])
        except Exception as error:  # noqa: BLE001 - a refinement: never lose the answer
            if not self._failed:
                self._failed = True
                self._log(f"the graph of {requests} / {answers} could not be read "
                          f"({type(error).__name__}: {error}): answers wait for the reader "
                          "count only")
            return None
