"""Answers wait for the requester's reader (``robot_dynamics_ros.ros.answer_gate``).

DDS matches a request topic and its answer topic apart: a request can reach the server before
the server's answer writer has matched the requester's reader, and an answer published then is
lost (the topics are volatile). Measured on this machine with a node started anew for each
first request while processes churned (``bench/first_answer_probe.py``): 13 of 130 never
arrived, the three so logged answered with no reader matched (the suite's rare "first
forward-dynamics request unanswered" failures). Here the race is made certain: the requester
subscribes to the answers only after its request was answered, so at that moment the server's
writer has matched no reader of it, as in the race. Before the gate every such answer was lost
(the five tests on real nodes failed on main, each with the answer never arriving); with it,
the answer waits until the reader matches.

The gate's rule itself (hold, order per topic, limit and what it learns, cap, close, log) is
checked with stand-ins, no ROS.
"""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from test_forward_dynamics_errors import make_request
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.answer_gate import AnswerGate

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
#: s: a worker's start (a Python with rclpy and Pinocchio) on the shared 2-core machine.
WORKER_START = 30.0
#: rad/s²: Pinocchio's ABA in the node against the same call here, same inputs (bit-identical
#: in practice; the slack is for a different BLAS path, ~1e-12 relative).
FD_TOLERANCE = 1e-9


# ------------------------------------------------------------------ the rule, no ROS
class FakeTimer:
    def __init__(self):
        self.canceled = False

    def cancel(self):
        self.canceled = True

    def reset(self):
        self.canceled = False

    def is_canceled(self):
        return self.canceled


class FakeNode:
    def __init__(self):
        self.timers = []

    def create_timer(self, period, callback, clock=None):
        self.timers.append(FakeTimer())
        return self.timers[-1]


class FakePublisher:
    def __init__(self, readers=0, topic_name="/answers"):
        self.readers, self.topic_name, self.sent = readers, topic_name, []

    def get_subscription_count(self):
        return self.readers

    def publish(self, message):
        self.sent.append(message)


class FakeRequests:
    def __init__(self, writers=1, topic_name="/requests"):
        self.writers, self.topic_name = writers, topic_name

    def get_publisher_count(self):
        return self.writers


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


#: s: the stand-in timer's period: 1/128 s, near HOLD_POLL and exact in binary.
TICK = 1 / 128


def advance(gate, clock, seconds: float) -> None:
    """Let ``seconds`` (a multiple of TICK) pass, the gate's timer firing every TICK.

    As it does while answers are held (every HOLD_POLL).
    """
    for _ in range(round(seconds / TICK)):
        clock.now += TICK
        gate.flush()


def gate_with(clock=None, logged=None, hold_max=16, node=None):
    """A gate on stand-ins; the participant rule only with a ``node`` that has a graph."""
    node = node or FakeNode()
    gate = AnswerGate(node, (logged if logged is not None else []).append,
                      clock=clock or FakeClock(), hold_limit=2.0, hold_max=hold_max,
                      participants=isinstance(node, FakeGraphNode))
    return gate, node.timers[0]


def gid(participant: int, entity: int) -> list[int]:
    """A 16-byte gid as rclpy gives it: 12 bytes of participant, 4 of entity."""
    return [1, 15, 0, 0, 0, 0, 0, 0, 0, 0, 0, participant, 0, 0, entity, 3]


class Endpoint:
    def __init__(self, participant, entity):
        self.endpoint_gid = gid(participant, entity)


class FakeGraphNode(FakeNode):
    """A node whose graph lists ``publishers[topic]`` and ``subscriptions[topic]``."""

    def __init__(self):
        super().__init__()
        self.publishers, self.subscriptions = {}, {}
        self.broken = False

    def get_publishers_info_by_topic(self, topic):
        if self.broken:
            raise RuntimeError("node destroyed")
        return self.publishers.get(topic, [])

    def get_subscriptions_info_by_topic(self, topic):
        if self.broken:
            raise RuntimeError("node destroyed")
        return self.subscriptions.get(topic, [])


def test_an_answer_whose_requesters_are_matched_is_sent_at_once_and_no_timer_runs():
    gate, timer = gate_with()
    publisher = FakePublisher(readers=1)
    gate.publish(publisher, "answer", FakeRequests(writers=1))
    assert publisher.sent == ["answer"] and gate.held == 0 and timer.is_canceled()


def test_an_answer_waits_while_fewer_readers_than_requesters_are_matched():
    gate, timer = gate_with()
    publisher, requests = FakePublisher(readers=1), FakeRequests(writers=2)  # one new client
    gate.publish(publisher, "answer", requests)
    assert publisher.sent == [] and gate.held == 1 and not timer.is_canceled()
    gate.flush()
    assert publisher.sent == []  # still one reader short
    publisher.readers = 2
    gate.flush()
    assert publisher.sent == ["answer"] and gate.held == 0 and timer.is_canceled()
    assert gate.sent_unmatched == 0


def test_without_requesters_or_a_request_topic_an_answer_needs_one_reader():
    gate, _ = gate_with()
    gone, pipeline = FakePublisher(readers=0, topic_name="/a"), FakePublisher(readers=0)
    gate.publish(gone, "answer", FakeRequests(writers=0))  # the requester already left
    gate.publish(pipeline, "trajectory")  # ~/trajectory_with_effort: any reader will do
    assert gone.sent == [] and pipeline.sent == [] and gate.held == 2
    pipeline.readers = 1
    gate.flush()
    assert pipeline.sent == ["trajectory"] and gone.sent == []


def test_answers_on_one_topic_keep_their_order_and_other_topics_do_not_wait():
    gate, _ = gate_with()
    response, error = FakePublisher(readers=0, topic_name="/r"), FakePublisher(readers=1)
    requests = FakeRequests(writers=1)
    gate.publish(response, "empty response", requests)  # held: no reader yet
    gate.publish(error, "reason", requests)  # its topic has the requester's reader: goes
    assert error.sent == ["reason"] and gate.held == 1
    gate.publish(response, "second response", requests)
    response.readers = 1
    gate.flush()
    assert response.sent == ["empty response", "second response"]


def test_at_the_limit_an_answer_goes_unmatched_and_that_shortfall_holds_no_more():
    clock, logged = FakeClock(), []
    gate, timer = gate_with(clock, logged)
    publisher = FakePublisher(readers=1, topic_name="/x/response")
    requests = FakeRequests(writers=2)  # a client, and a `ros2 topic pub` that never listens
    gate.publish(publisher, "first", requests)  # limit at 102.0
    advance(gate, clock, 0.5)
    gate.publish(publisher, "second", requests)  # behind it
    advance(gate, clock, 1.5 - TICK)
    assert publisher.sent == [] and gate.held == 2
    advance(gate, clock, TICK)  # the shortfall has stood 2 s: expected
    assert publisher.sent == ["first", "second"] and gate.sent_unmatched == 1
    assert timer.is_canceled() and len(logged) == 1
    assert "/x/response waited 2.0 s for its requester, with 1 of 2 readers" in logged[0]
    gate.publish(publisher, "third", requests)  # the same shortfall: expected, sent at once
    assert publisher.sent[-1] == "third" and gate.held == 0
    requests.writers = 3  # a new client: its reader has not matched yet
    gate.publish(publisher, "fourth", requests)
    assert publisher.sent[-1] == "third" and gate.held == 1
    publisher.readers = 2
    gate.flush()
    assert publisher.sent[-1] == "fourth" and gate.sent_unmatched == 1


def test_a_listener_that_leaves_does_not_hold_the_next_answer():
    # A running client plus `ros2 topic echo --once` of the answers: when the echo ends, the
    # client's next answer must go at once (it waited the 2 s limit when the surplus reader
    # was counted on: a new user's run, 5 of 5).
    gate, _ = gate_with()
    publisher, requests = FakePublisher(readers=2), FakeRequests(writers=1)
    gate.publish(publisher, "while the echo runs", requests)
    publisher.readers = 1  # the echo ended
    gate.publish(publisher, "after it", requests)
    assert publisher.sent == ["while the echo runs", "after it"] and gate.held == 0


def test_a_new_requester_whose_reader_matched_before_its_writer_is_not_held():
    gate, _ = gate_with()
    publisher, requests = FakePublisher(readers=1), FakeRequests(writers=1)
    publisher.readers = 2  # the new client's reader first
    gate.publish(publisher, "to the old client", requests)
    requests.writers = 2  # then its writer
    gate.publish(publisher, "to the new client", requests)
    assert publisher.sent == ["to the old client", "to the new client"] and gate.held == 0


def test_a_learnt_shortfall_is_forgotten_once_a_smaller_one_is_seen():
    clock = FakeClock()
    gate, _ = gate_with(clock)
    publisher, requests = FakePublisher(readers=1), FakeRequests(writers=2)  # + ros2 topic pub
    gate.publish(publisher, "first", requests)
    advance(gate, clock, 2.0)  # sent at the limit: a shortfall of 1 is expected from now on
    requests.writers = 1  # the pub ended
    gate.publish(publisher, "second", requests)  # matched: the expectation back to 0
    requests.writers = 2  # a new client, its reader not matched yet
    gate.publish(publisher, "third", requests)
    assert publisher.sent == ["first", "second"] and gate.held == 1


def test_no_more_than_hold_max_answers_wait_per_topic():
    logged = []
    gate, _ = gate_with(logged=logged, hold_max=2)
    publisher, requests = FakePublisher(readers=0, topic_name="/flood"), FakeRequests()
    for index in range(3):
        gate.publish(publisher, index, requests)
    assert publisher.sent == [0] and gate.held == 2 and gate.sent_unmatched == 1
    assert "/flood was sent early (2 more wait behind it)" in logged[0]


def test_closing_sends_every_held_answer():
    gate, timer = gate_with()
    publisher = FakePublisher(readers=0)
    gate.publish(publisher, "a", FakeRequests())
    gate.publish(publisher, "b", FakeRequests())
    gate.close()
    assert publisher.sent == ["a", "b"] and gate.held == 0 and timer.is_canceled()


class BrokenPublisher(FakePublisher):
    def publish(self, message):
        raise RuntimeError("publisher destroyed")


class BrokenRequests(FakeRequests):
    def get_publisher_count(self):
        raise RuntimeError("subscription destroyed")


def test_a_broken_topic_is_logged_and_never_stops_the_others_or_raises_into_the_executor():
    logged = []
    gate, timer = gate_with(logged=logged)
    broken, good = BrokenPublisher(readers=0, topic_name="/broken"), FakePublisher(readers=0)
    gate.publish(broken, "lost", FakeRequests())
    gate.publish(good, "next", FakeRequests())
    broken.readers = good.readers = 1
    gate.flush()
    assert good.sent == ["next"] and gate.held == 0 and timer.is_canceled()
    assert logged == ["an answer on /broken could not be sent: RuntimeError: publisher "
                      "destroyed"]
    counts = FakePublisher(readers=1, topic_name="/counts")
    requests = FakeRequests(writers=2)
    gate.publish(counts, "held", requests)
    requests.__class__ = BrokenRequests  # its subscription is gone meanwhile
    gate.flush()  # sent unchecked rather than held or dropped: late is better than lost
    assert counts.sent == ["held"] and gate.held == 0 and gate.sent_unmatched == 1
    assert logged[-1] == ("an answer on /counts was sent unchecked: the gate could not count "
                          "its requesters (RuntimeError: subscription destroyed)")
    gate.publish(counts, "next", requests)  # and so is the next one, at once
    assert counts.sent == ["held", "next"] and gate.held == 0


def assert_held_until_heard(gate, publisher, requests, message, heard) -> None:
    """``message`` is held (nothing more sent) until ``heard()`` makes its requester hear."""
    before = list(publisher.sent)
    gate.publish(publisher, message, requests)
    assert publisher.sent == before and gate.held == 1
    heard()
    gate.flush()
    assert publisher.sent == [*before, message] and gate.held == 0


# ------------------------------------------------------------------ the participant rule
# Participants: 1 = a running client, 2 = a listener that does not ask (`ros2 topic echo`),
# 3 = a new client, 4 = a `ros2 topic pub` that never listens.
def graph_rig():
    node, clock, logged = FakeGraphNode(), FakeClock(), []
    gate, timer = gate_with(clock, logged, node=node)
    publisher, requests = FakePublisher(readers=0, topic_name="/r"), FakeRequests(writers=0)
    node.publishers["/requests"], node.subscriptions["/r"] = [], []

    def ask(participant):  # its request writer matched and listed
        requests.writers += 1
        node.publishers["/requests"].append(Endpoint(participant, 3))

    def listen(participant):  # its answer reader matched and listed
        publisher.readers += 1
        node.subscriptions["/r"].append(Endpoint(participant, 4))

    return gate, timer, clock, logged, publisher, requests, node, ask, listen


def test_a_listener_that_does_not_ask_does_not_stand_in_for_a_new_requester():
    gate, timer, _, _, publisher, requests, _, ask, listen = graph_rig()
    ask(1), listen(1), listen(2)  # a client and an echo of the answers
    gate.publish(publisher, "to the client", requests)
    assert publisher.sent == ["to the client"] and timer.is_canceled()
    ask(3)  # a new client: 3 readers for 2 requesters, but none of them is its own
    gate.publish(publisher, "to the new client", requests)
    assert publisher.sent == ["to the client"] and gate.held == 1
    listen(3)
    gate.flush()
    assert publisher.sent[-1] == "to the new client" and gate.held == 0
    assert gate.sent_unmatched == 0


def test_a_requester_the_graph_does_not_list_yet_holds_its_answer():
    gate, _, _, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1), listen(2)
    requests.writers += 1  # matched by the request reader, not in the graph yet
    gate.publish(publisher, "to the new client", requests)
    assert publisher.sent == [] and gate.held == 1
    node.publishers["/requests"].append(Endpoint(3, 3))  # listed: it has no reader yet
    gate.flush()
    assert publisher.sent == []
    listen(3)
    gate.flush()
    assert publisher.sent == ["to the new client"]


def test_a_reader_the_graph_lists_before_the_writer_has_matched_it_holds_the_answer():
    # Seen here: a reader in the graph ~0.1 ms before the answer writer had matched it. The
    # echo's reader meets the count, so only the graph's lead tells the match is not done.
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), ask(3)
    node.subscriptions["/r"].append(Endpoint(3, 4))  # listed, not matched
    gate.publish(publisher, "to the new client", requests)
    assert publisher.sent == [] and gate.held == 1
    publisher.readers += 1  # matched
    gate.flush()
    assert publisher.sent == ["to the new client"] and gate.sent_unmatched == 0
    node.subscriptions["/r"].append(Endpoint(5, 4))  # a reader whose QoS never matches
    gate.publish(publisher, "first", requests)
    advance(gate, clock, 2.0)  # the lag has stood 2 s: expected from now on
    gate.publish(publisher, "second", requests)
    assert publisher.sent[-2:] == ["first", "second"] and gate.sent_unmatched == 1


def test_a_requester_that_never_listens_holds_one_answer_then_is_learnt_and_forgotten():
    gate, timer, clock, logged, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), ask(4)  # ros2 topic pub beside a client and an echo
    gate.publish(publisher, "first", requests)
    advance(gate, clock, 1.0 - TICK)
    assert publisher.sent == []
    advance(gate, clock, TICK)  # DEAF_AFTER: the pub is taken for one that never listens
    assert publisher.sent == ["first"] and gate.sent_unmatched == 1 and timer.is_canceled()
    assert ("waited 1.0 s for 1 requesting participant(s) with no subscription to it, with 2 "
            "of 2 readers matched") in logged[0]
    gate.publish(publisher, "second", requests)  # participant 4 is expected not to listen
    assert publisher.sent == ["first", "second"]
    listen(4)  # it subscribed after all: seen so with the next answer, forgotten as deaf
    gate.publish(publisher, "third", requests)
    node.subscriptions["/r"].pop()
    publisher.readers -= 1  # and unsubscribed again: it holds answers as any requester does
    gate.publish(publisher, "fourth", requests)
    assert publisher.sent == ["first", "second", "third"] and gate.held == 1


def test_a_requester_that_began_to_ask_while_an_answer_waited_is_not_learnt_deaf():
    # A review's case: a `ros2 topic pub` (4) holds an answer beside a client and two echoes
    # (the count is met without the new client's reader); a new client (3) starts just
    # before the limit. Taking it for deaf with the pub sent its first answer to a reader not
    # matched yet: lost.
    gate, _, clock, _, publisher, requests, _, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), listen(6), ask(4)
    gate.publish(publisher, "to the pub", requests)
    advance(gate, clock, 0.875)
    ask(3)  # its writer listed and matched, its reader not yet
    advance(gate, clock, 0.125)  # 4 has been missing 1 s: learnt deaf; 3: not, holds both
    gate.publish(publisher, "to the new client", requests)
    assert publisher.sent == [] and gate.held == 2
    listen(3)
    gate.flush()
    assert publisher.sent == ["to the pub", "to the new client"] and gate.sent_unmatched == 0


def test_only_the_part_of_a_shortfall_that_stood_for_the_limit_is_expected():
    # The count rule alone (another RMW): a client (1 reader) and a pub that never listens
    # make a shortfall of 1; a new client adds one more just before the limit. Only the 1
    # that stood is expected from then on.
    clock = FakeClock()
    gate, _ = gate_with(clock)
    publisher, requests = FakePublisher(readers=1, topic_name="/r"), FakeRequests(writers=2)
    gate.publish(publisher, "to the pub", requests)
    advance(gate, clock, 1.875)
    requests.writers = 3  # the new client's writer matched, its reader not yet
    advance(gate, clock, 0.125)  # the deadline: sent; a shortfall of 1 expected, not 2
    assert publisher.sent == ["to the pub"] and gate.sent_unmatched == 1
    assert_held_until_heard(gate, publisher, requests, "to the new client",
                            lambda: setattr(publisher, "readers", 2))


def test_only_the_part_of_a_lag_that_stood_for_the_limit_is_expected():
    # A listed reader whose QoS never matches (5) stands; a new client's reader, listed a
    # moment before it is matched, comes just before the limit.
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1)
    node.subscriptions["/r"].append(Endpoint(5, 4))  # listed, never matched
    gate.publish(publisher, "first", requests)
    advance(gate, clock, 1.875)
    ask(3)
    node.subscriptions["/r"].append(Endpoint(3, 4))  # listed, not matched yet: a lag of 2
    advance(gate, clock, 0.125)  # a lag of 1 stood 2 s: expected; the second: not
    assert publisher.sent == ["first"]
    assert_held_until_heard(gate, publisher, requests, "to the new client",
                            lambda: setattr(publisher, "readers", publisher.readers + 1))


def flood_waits(gate, clock, publisher, requests) -> list[float]:
    """Answers 0..63 published at 16 Hz from t = 100 s (polled with each): their waits, s.

    1/16 s steps are exact in binary, so a limit falls on one.
    """
    sent_at = {}
    for index in range(64):  # 4 s
        clock.now = 100.0 + index / 16
        gate.publish(publisher, index, requests)
        gate.flush()
        for message in publisher.sent:
            sent_at.setdefault(message, clock.now)
    return [sent_at[index] - (100.0 + index / 16) for index in range(64)]


def test_a_requester_that_never_listens_and_floods_is_learnt_within_the_limit():
    # A review's case: `ros2 topic pub -r 16` beside a client: the pub is taken for one that
    # never listens after DEAF_AFTER, and after that none waits.
    gate, timer, clock, _, publisher, requests, _, ask, listen = graph_rig()
    ask(1), listen(1), ask(4)
    waits = flood_waits(gate, clock, publisher, requests)
    assert max(waits) <= 1.0 and waits[16:] == [0.0] * 48  # none waits after DEAF_AFTER
    assert publisher.sent == list(range(64)) and timer.is_canceled()
    assert gate.sent_unmatched == 1  # the one let go by learning


def test_a_flood_past_the_cap_is_sent_early_and_still_learnt_by_how_long_it_stood():
    # The count rule alone (another RMW) and `ros2 topic pub -r 16` beside a client: the cap
    # pushes answers out before any reaches the 2 s limit; the shortfall is learnt all the
    # same once it has stood 2 s, and after that none waits.
    clock = FakeClock()
    gate, timer = gate_with(clock)
    publisher, requests = FakePublisher(readers=1, topic_name="/r"), FakeRequests(writers=2)
    waits = flood_waits(gate, clock, publisher, requests)
    assert max(waits) <= 2.0 and waits[32:] == [0.0] * 32
    assert publisher.sent == list(range(64)) and timer.is_canceled()
    # Counted: the cap's early sends (one per answer past 16 held, until the shortfall is
    # learnt) and the one let go by learning.
    assert gate.sent_unmatched == (32 - 16) + 1


def test_an_answer_sent_early_by_the_cap_teaches_nothing():
    # A new client's flood of requests before its reader has matched: the oldest goes out
    # early (the cap), but the client is not taken for one that never listens, so the rest
    # still wait for its reader.
    logged = []
    node, clock = FakeGraphNode(), FakeClock()
    gate, _ = gate_with(clock, logged, hold_max=2, node=node)
    publisher, requests = FakePublisher(readers=1, topic_name="/r"), FakeRequests(writers=2)
    node.publishers["/requests"] = [Endpoint(1, 3), Endpoint(3, 3)]
    node.subscriptions["/r"] = [Endpoint(1, 4)]
    for index in range(3):
        gate.publish(publisher, index, requests)
    assert publisher.sent == [0] and gate.held == 2 and gate.sent_unmatched == 1
    assert "was sent early (2 more wait behind it)" in logged[0]
    assert "no longer wait" not in logged[0]
    gate.flush()
    assert publisher.sent == [0] and gate.held == 2  # still held for participant 3
    publisher.readers = 2
    node.subscriptions["/r"].append(Endpoint(3, 4))
    gate.flush()
    assert publisher.sent == [0, 1, 2]


def test_a_learnt_lag_is_forgotten_once_graph_and_matching_agree():
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1)
    node.subscriptions["/r"].append(Endpoint(5, 4))  # a reader whose QoS never matches
    gate.publish(publisher, "first", requests)
    clock.now += 2.0
    gate.flush()  # a lag of 1 is expected from now on
    node.subscriptions["/r"].pop()  # that reader left: graph and matching agree again
    gate.publish(publisher, "second", requests)
    node.subscriptions["/r"].append(Endpoint(3, 4))  # a new reader listed, not matched yet
    gate.publish(publisher, "third", requests)
    assert publisher.sent == ["first", "second"] and gate.held == 1


def test_a_deaf_participant_that_makes_another_request_writer_is_waited_for_again():
    # A review's case: a process that fired requests without listening (learnt deaf) makes a
    # real client later, writer first: its first answer must wait for its reader.
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), ask(4)
    gate.publish(publisher, "to the pub", requests)
    advance(gate, clock, 1.0)  # 4 learnt deaf
    assert publisher.sent == ["to the pub"]
    requests.writers += 1
    node.publishers["/requests"].append(Endpoint(4, 5))  # 4's new client: a second writer
    assert_held_until_heard(gate, publisher, requests, "to 4's client",
                            lambda: listen(4))


def test_a_listed_writer_never_matched_does_not_lower_the_count_when_learnt_deaf():
    # A review's case: a request writer the subscription never matches (its QoS) is listed,
    # learnt deaf, and must not be taken off the matched writers: a second client of a
    # process that already listens is then held by the count as before.
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1)
    node.publishers["/requests"].append(Endpoint(7, 3))  # listed, not matched
    gate.publish(publisher, "first", requests)
    advance(gate, clock, 1.0)  # 7 learnt deaf (and the lag of 1 learnt at 2 s, below)
    advance(gate, clock, 1.0)
    assert publisher.sent == ["first"]
    requests.writers += 1  # participant 1's second client: writer matched, reader not yet
    node.publishers["/requests"].append(Endpoint(1, 5))
    assert_held_until_heard(gate, publisher, requests, "to the second client",
                            lambda: listen(1))  # its reader matched and listed


def test_a_shortfall_seen_again_after_a_gap_is_timed_afresh():
    # A review's case (the count rule alone): a stretch of standing left open when the queue
    # emptied must not make a requester that asks much later count as standing since then.
    clock = FakeClock()
    gate, _ = gate_with(clock)
    publisher, requests = FakePublisher(readers=1, topic_name="/r"), FakeRequests(writers=2)
    gate.publish(publisher, "a", requests)  # a client and a pub that never listens
    advance(gate, clock, 1.875)
    requests.writers = 3  # M's writer matched; M has not asked yet
    advance(gate, clock, 0.125)  # the pub's 1 learnt; M's part begins a stretch; a goes
    assert publisher.sent == ["a"] and gate.held == 0
    clock.now += 46.0  # nothing held, nothing looked
    assert_held_until_heard(gate, publisher, requests, "m",
                            lambda: setattr(publisher, "readers", 2))  # M asks, its reader late


def test_a_busy_executor_whose_polls_come_late_still_learns_a_deaf_requester():
    # A review's case: batches computed in the executor's thread delay the gate's timer by
    # 0.3-0.4 s; a hold timed by the gaps between looks never learnt, and every answer to a
    # deaf requester waited the 2 s limit for ever.
    gate, timer, clock, _, publisher, requests, _, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), ask(4)
    gate.publish(publisher, "first", requests)
    for _ in range(3):  # polls 0.375 s apart
        clock.now += 0.375
        gate.flush()
    assert publisher.sent == ["first"] and timer.is_canceled()  # learnt at 1.125 s
    gate.publish(publisher, "second", requests)
    assert publisher.sent == ["first", "second"]


def test_a_deaf_participant_that_swaps_its_writer_for_a_client_is_waited_for_again():
    # A review's case: while nothing is held, the process that fired requests without
    # listening destroys that publisher and makes a client: same writer count, a new writer.
    gate, _, clock, _, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(1), listen(2), ask(4)
    gate.publish(publisher, "to the pub", requests)
    advance(gate, clock, 1.0)  # 4 learnt deaf
    node.publishers["/requests"][-1] = Endpoint(4, 9)  # its client's writer, matched
    assert_held_until_heard(gate, publisher, requests, "to 4's client",
                            lambda: listen(4))


class FailingOnce(FakeRequests):
    def __init__(self, writers):
        super().__init__(writers)
        self.fail = True

    def get_publisher_count(self):
        if self.fail:
            self.fail = False
            raise RuntimeError("subscription busy")
        return super().get_publisher_count()


def test_an_answer_sent_unchecked_leaves_nothing_standing():
    # A review's case: a count that failed after the graph was read sent the answer at once
    # (unchecked), leaving a participant's "missing since" behind; much later that process's
    # new client was taken for deaf at once and its first answer went to nobody. (The counts
    # are now read before the graph, and publish times afresh on an empty queue.)
    gate, _, clock, logged, publisher, _, node, ask, listen = graph_rig()
    requests = FailingOnce(writers=0)
    node.publishers["/requests"] = [Endpoint(1, 3), Endpoint(5, 3)]
    requests.writers, publisher.readers = 2, 1
    node.subscriptions["/r"] = [Endpoint(1, 4)]  # 5 asks and does not listen (yet)
    gate.publish(publisher, "x", requests)  # the count fails: sent unchecked
    assert publisher.sent == ["x"] and "sent unchecked" in logged[0]
    clock.now += 48.0
    assert_held_until_heard(gate, publisher, requests, "to 5's client",  # 5's reader late
                            lambda: listen(5))


def test_a_graph_that_cannot_be_read_leaves_the_count_rule_logged_once():
    gate, _, _, logged, publisher, requests, node, ask, listen = graph_rig()
    ask(1), listen(2)  # the count is met by a listener; the participant rule would hold
    node.broken = True
    gate.publish(publisher, "first", requests)
    gate.publish(publisher, "second", requests)
    assert publisher.sent == ["first", "second"] and gate.held == 0
    assert len(logged) == 1 and "could not be read (RuntimeError: node destroyed)" in logged[0]


def test_without_a_request_topic_only_the_count_applies():
    gate, _, _, _, publisher, _, _, _, listen = graph_rig()
    listen(2)  # ~/trajectory_with_effort feeds whoever subscribes
    gate.publish(publisher, "trajectory")
    assert publisher.sent == ["trajectory"]


# ------------------------------------------------------------------ real nodes
UR5_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_3_joint")


def answered(node) -> int:
    """Forward-dynamics requests the node counts (its worker's when it has one)."""
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    return int(values.get("forward_dynamics_requests", "0"))


@pytest.fixture(scope="module")
def ur5() -> RobotDynamics:
    return RobotDynamics(load_model(robot="ur5"), (0.0, 0.0, -9.81))


def fd_node(ros_context, mode: str):
    """A UR5 node answering forward dynamics in ``mode`` (in process raw or typed, worker)."""
    return ros_test_utils.dynamics_node(
        ros_context, robot="ur5", stale_timeout=0.0,
        forward_dynamics__worker=mode == "worker",
        forward_dynamics__raw_requests=mode != "in_process_typed")


def two_point_request(seed: int, request_id: str):
    """(request, q, v, tau): two random UR5 points, rad, rad/s, N m."""
    rng = np.random.default_rng(seed)
    q, v, tau = (rng.uniform(-1.0, 1.0, (2, 6)) for _ in range(3))
    request = make_request(UR5_NAMES, q, v, tau)
    request.header.frame_id = request_id
    return request, q, v, tau


def assert_accelerations(response, ur5, q, v, tau) -> None:
    """The response's accelerations are Pinocchio's ABA of the request's points."""
    got = np.array([point.accelerations for point in response.points])
    expected = np.array([ur5.forward_dynamics(q[row], v[row], tau[row]) for row in range(2)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=FD_TOLERANCE)


@pytest.mark.parametrize("mode", ["in_process_raw", "in_process_typed", "worker"])
def test_a_forward_dynamics_answer_waits_for_a_reader_that_matches_late(ros_context, ros_rig,
                                                                       ur5, mode):
    node = fd_node(ros_context, mode)
    rig = ros_rig(node, "late_reader_probe")
    base = node.get_fully_qualified_name()
    requests = rig.probe.create_publisher(JointTrajectory, f"{base}/forward_dynamics/request",
                                          KEEP_ALL)
    rig.spin_until_or_fail(lambda: requests.get_subscription_count() >= 1, WORKER_START,
                           "no request subscription matched")
    request, q, v, tau = two_point_request(31, "late-reader-1")
    requests.publish(request)
    rig.spin_until_or_fail(lambda: answered(node) >= 1, 20.0, "the request was never answered")
    # Answered while nobody subscribed to the answers: without the gate it was gone by now.
    responses = {}
    rig.probe.create_subscription(
        JointTrajectory, f"{base}/forward_dynamics/response",
        lambda message: responses.__setitem__(message.header.frame_id, message), KEEP_ALL)
    rig.spin_until_or_fail(lambda: "late-reader-1" in responses, 10.0,
                           "the answer never reached the reader that matched late")
    assert_accelerations(responses["late-reader-1"], ur5, q, v, tau)


@pytest.fixture
def other_contexts():
    """``make()``: a new rclpy context, a process of its own as DDS sees it (a participant)."""
    import rclpy

    made = []

    def make():
        context = rclpy.Context()
        rclpy.init(context=context)
        made.append(context)
        return context

    yield make
    for context in made:
        rclpy.try_shutdown(context=context)


class Executors:
    """Spins several executors in turn, as one for ``ros_test_utils.spin_until_or_fail``."""

    def __init__(self, *executors):
        self.executors = executors

    def spin_once(self, timeout_sec: float) -> None:
        for executor in self.executors:
            executor.spin_once(timeout_sec=timeout_sec / len(self.executors))


#: s: the worker's counts reach the node with each answer and with its heartbeat (1 s): an
#: answer sent unmatched at the gate's limit is counted there within one heartbeat.
WORKER_COUNTS_LAG = 1.5


@pytest.mark.parametrize("mode", ["in_process_raw", "in_process_typed", "worker"])
def test_a_listener_of_the_answers_does_not_stand_in_for_a_requester_that_matches_late(
        ros_context, ros_rig, other_contexts, ur5, mode):
    # `ros2 topic echo` of the responses runs in another process: the answer topic has a
    # reader for the one requester, but not the requester's. On main the answer went to the
    # echo at once and the requester, subscribing late, never got it (3 of 3 failed). The
    # requester is a process of its own too (a participant apart from the node's), and the
    # answer must be let go by the rule, not at the gate's 2 s limit: none sent unmatched.
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = fd_node(ros_context, mode)
    rig = ros_rig(node, "late_reader_beside_echo")
    base = node.get_fully_qualified_name()
    echo = rclpy.create_node("answer_echo", context=other_contexts())
    client_context = other_contexts()
    client = rclpy.create_node("late_requester", context=client_context)
    client_executor = SingleThreadedExecutor(context=client_context)
    client_executor.add_node(client)
    both = Executors(rig.executor, client_executor)
    try:
        # Never spun: the echo's reader only has to be matched, as an echo's is.
        echo_reader = echo.create_subscription(
            JointTrajectory, f"{base}/forward_dynamics/response", lambda message: None,
            KEEP_ALL)
        requests = client.create_publisher(
            JointTrajectory, f"{base}/forward_dynamics/request", KEEP_ALL)
        ros_test_utils.spin_until_or_fail(
            both, lambda: requests.get_subscription_count() >= 1
            and echo_reader.get_publisher_count() >= 1, WORKER_START,
            "the request or the echo's subscription never matched")
        request, q, v, tau = two_point_request(37, "beside-echo-1")
        requests.publish(request)
        ros_test_utils.spin_until_or_fail(both, lambda: answered(node) >= 1, 20.0,
                                          "the request was never answered")
        responses = {}
        client.create_subscription(
            JointTrajectory, f"{base}/forward_dynamics/response",
            lambda message: responses.__setitem__(message.header.frame_id, message), KEEP_ALL)
        ros_test_utils.spin_until_or_fail(
            both, lambda: "beside-echo-1" in responses, 10.0,
            "the answer went to the echo, never to the requester")
        assert_accelerations(responses["beside-echo-1"], ur5, q, v, tau)
        if mode == "worker":
            ros_test_utils.spin_until(both, lambda: False, WORKER_COUNTS_LAG)
        values = {kv.key: kv.value for kv in node.diagnostics_status().values}
        assert values["answers_sent_unmatched"] == "0"
    finally:
        client_executor.shutdown()
        client.destroy_node()
        echo.destroy_node()


@pytest.mark.parametrize("raw_requests", [True, False], ids=["raw", "typed"])
def test_a_trajectory_answer_waits_for_a_reader_that_matches_late(ros_context, ros_rig, ur5,
                                                                 raw_requests):
    node = ros_test_utils.dynamics_node(ros_context, robot="ur5", stale_timeout=0.0,
                                        forward_dynamics__raw_requests=raw_requests)
    rig = ros_rig(node, "late_trajectory_probe")
    base = node.get_fully_qualified_name()
    trajectories = rig.probe.create_publisher(JointTrajectory, f"{base}/trajectory", KEEP_ALL)
    rig.spin_until_or_fail(lambda: trajectories.get_subscription_count() >= 1, 10.0,
                           "no trajectory subscription matched")
    q, v, a = (np.full((1, 6), value) for value in (0.3, 0.1, -0.2))
    message = make_request(UR5_NAMES, q, v, a)
    for point in message.points:  # a trajectory carries accelerations, not efforts
        point.accelerations, point.effort = point.effort, []
    computed = []  # a spy on the server's call, both paths make it once per trajectory
    server = node.transport.server
    efforts = server.trajectory_efforts
    server.trajectory_efforts = lambda *arguments: computed.append(1) or efforts(*arguments)
    trajectories.publish(message)
    rig.spin_until_or_fail(lambda: computed, 10.0, "the trajectory was never answered")
    # Answered while nobody subscribed to the answers: without the gate it was gone by now.
    answers = []
    rig.probe.create_subscription(JointTrajectory, f"{base}/trajectory_with_effort",
                                  answers.append, KEEP_ALL)
    rig.spin_until_or_fail(lambda: answers, 10.0,
                           "the answer never reached the reader that matched late")
    np.testing.assert_allclose(answers[0].points[0].effort,
                               ur5.inverse_dynamics(q[0], v[0], a[0]), rtol=0, atol=1e-9)
