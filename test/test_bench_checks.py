"""The benchmark's own validity checks (the bench is not a test; these parts decide what counts).

A round in which the driver itself was blocked, or during which a node joined or left the ROS
graph, measured the driver or the middleware's discovery: ``run_bench.checked_stream`` runs it
again and the report says so; ``settle_discovery`` waits for a quiet graph before the first
round. Pure logic, no ROS: the driver is a stand-in (its ``stream`` the real one where that is
the point, with a publisher that blocks when told to).
"""

from __future__ import annotations

import gc
from pathlib import Path
import sys
import threading
import time

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH))
run_bench = pytest.importorskip("run_bench", reason="bench/run_bench.py needs psutil "
                                "(requirements-dev.txt)")
raw_path_bench = pytest.importorskip("raw_path_bench")

LIMIT = run_bench.DRIVER_STALL_MS


class Graph:
    """A stand-in for the driver's rclpy node: the graph it sees."""

    def __init__(self, names):
        self.names = list(names)

    def get_node_names_and_namespaces(self):
        return [(name, "/") for name in self.names]


class FakeDriver:
    """``stream`` returns the next of ``publish_ms`` as the driver's longest publish call."""

    def __init__(self, publish_ms, graph_changes=()):
        self.publish_ms, self.calls = list(publish_ms), 0
        self.node = Graph(["robot_dynamics"])
        self.graph_changes = set(graph_changes)  # attempts during which a node joins

    def stream(self, server, *arguments, **options):
        self.calls += 1
        if self.calls in self.graph_changes:
            self.node.names.append(f"joiner{self.calls}")
        return {"driver_publish_max_ms": self.publish_ms.pop(0), "attempt": self.calls}


    def stream_interleaved(self, servers, *arguments, **options):
        result = self.stream(servers[0], *arguments, **options)
        return [dict(result, server=index) for index in range(len(servers))]


class Group:
    label = "node, raw_transport on"


def test_a_round_in_which_a_publish_of_the_driver_blocked_is_run_again_and_reported():
    voided = []
    driver = FakeDriver([333.2, 0.1])
    result = run_bench.checked_stream(driver, Group(), voided, "message", ["topic"], 3000,
                                      1000.0, label="part node: raw, round 1")
    assert result == {"driver_publish_max_ms": 0.1, "attempt": 2}
    assert voided == [{"label": "part node: raw, round 1",
                       "why": "a publish of the driver took 333 ms", "counted": False}]


def test_a_healthy_round_is_run_once():
    voided = []
    driver = FakeDriver([LIMIT])  # at the limit: still healthy
    run_bench.checked_stream(driver, Group(), voided)
    assert driver.calls == 1 and voided == []


def test_a_node_joining_during_a_round_voids_it():
    voided = []
    driver = FakeDriver([0.1, 0.1], graph_changes={1})
    result = run_bench.checked_stream(driver, Group(), voided)
    assert result["attempt"] == 2
    assert voided[0]["why"] == "a node joined or left the graph"


def test_each_attempt_starts_with_the_before_hook():
    starts = []
    driver = FakeDriver([400.0, 0.1])
    run_bench.checked_stream(driver, Group(), [], before=lambda: starts.append(driver.calls))
    assert starts == [0, 1]  # before the first and before the second attempt


def test_a_round_void_on_every_attempt_is_counted_and_flagged_as_such():
    voided = []
    driver = FakeDriver([400.0] * (run_bench.DRIVER_STALL_RERUNS + 1))
    result = run_bench.checked_stream(driver, Group(), voided)
    assert result["attempt"] == run_bench.DRIVER_STALL_RERUNS + 1
    assert [entry["counted"] for entry in voided] == \
        [False] * run_bench.DRIVER_STALL_RERUNS + [True]


def test_an_interleaved_round_is_void_for_all_its_servers_and_run_again_once():
    voided = []
    driver = FakeDriver([333.2, 0.1])
    results = run_bench.checked_interleaved(driver, [Group(), Group()], voided, "message",
                                            [["a"], ["b"]], 3000, 1000.0,
                                            label="part node: interleaved round 1")
    assert [result["server"] for result in results] == [0, 1]
    assert [result["attempt"] for result in results] == [2, 2]  # both from the second try
    assert voided == [{"label": "part node: interleaved round 1",
                       "why": "a publish of the driver took 333 ms", "counted": False}]


class BlockingPublisher:
    """Sleeps ``block_s`` in the ``block_at``-th publish call (Fast DDS's health check)."""

    def __init__(self, block_at: int, block_s: float):
        self.block_at, self.block_s, self.count = block_at, block_s, 0

    def publish(self, data):
        self.count += 1
        if self.count == self.block_at:
            time.sleep(self.block_s)


def stub_stream_driver(publisher):
    """A real ``Driver.stream`` on a stand-in: no rclpy, the publisher given."""
    driver = object.__new__(run_bench.Driver)
    driver.segment, driver.receive_ns, driver.best_effort = 0, {}, None
    driver.publisher = lambda topic, message_type, qos=None: publisher
    driver.outgoing = lambda message, segment: (lambda index: index)

    def spin_until(condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.001)
        return condition()

    driver.spin_until = spin_until
    return driver


class Server:
    namespace, label = "/n", "server"


@pytest.mark.parametrize("block_at", [10, 20])  # a block in the middle and in the last send
def test_the_stream_measures_a_publish_that_blocks(block_at):
    driver = stub_stream_driver(BlockingPublisher(block_at, 0.060))
    result = driver.stream(Server(), object(), [], 20, 1000.0, measure_cpu=False)
    # the sleep is at least 60 ms; a scheduler delay adds, never subtracts
    assert result["driver_publish_max_ms"] >= 60.0
    assert result["driver_publish_max_ms"] > LIMIT


def test_the_stream_of_a_publisher_that_never_blocks_is_not_void():
    driver = stub_stream_driver(BlockingPublisher(0, 0.0))
    result = driver.stream(Server(), object(), [], 50, 1000.0, measure_cpu=False)
    assert result["driver_publish_max_ms"] < LIMIT  # a no-op call: microseconds


class GcWatchingPublisher:
    """Records whether the garbage collector was enabled at each publish."""

    def __init__(self):
        self.enabled = []

    def publish(self, data):
        self.enabled.append(gc.isenabled())


def test_the_driver_does_not_collect_garbage_while_it_streams():
    publisher = GcWatchingPublisher()
    assert gc.isenabled()
    stub_stream_driver(publisher).stream(Server(), object(), [], 20, 1000.0, measure_cpu=False)
    assert publisher.enabled == [False] * 20
    assert gc.isenabled()  # on again afterwards


class SettleDriver:
    """A driver whose graph changes at given (fake) times; ``spin_until`` advances the clock."""

    def __init__(self, joins_at):
        self.now, self.joins_at = 100.0, sorted(joins_at)
        self.node = Graph(["robot_dynamics"])

    def clock(self):
        return self.now

    def spin_until(self, condition, timeout):
        self.now += timeout
        while self.joins_at and self.joins_at[0] <= self.now:
            self.node.names.append(f"worker{self.joins_at.pop(0)}")
        return condition()


def test_settle_waits_for_the_graph_to_be_quiet_after_the_last_join():
    driver = SettleDriver(joins_at=[101.0, 104.0])  # e.g. two forward-dynamics workers
    settled = run_bench.settle_discovery(driver, quiet=10.0, limit=60.0, clock=driver.clock)
    assert settled["quiet"]
    assert 114.0 <= driver.now <= 114.2  # 10 s after the join at 104 s (0.1 s steps)
    assert settled["waited_s"] == pytest.approx(driver.now - 100.0)


def test_settle_gives_up_at_its_limit_and_says_so():
    driver = SettleDriver(joins_at=[100.0 + 5 * k for k in range(1, 20)])  # never quiet
    settled = run_bench.settle_discovery(driver, quiet=10.0, limit=30.0, clock=driver.clock)
    assert not settled["quiet"]
    assert 130.0 <= driver.now <= 130.2


def test_a_second_node_of_the_same_name_is_a_change_of_the_graph():
    driver = FakeDriver([0.1, 0.1])
    driver.node.names = ["fd_load"]
    before = run_bench.graph_nodes(driver)
    driver.node.names.append("fd_load")  # the bench's load clients share one name
    assert run_bench.graph_nodes(driver) != before


def test_the_report_says_how_many_rounds_were_void_and_why():
    rule = {"settle_s": 10.0, "driver_publish_ms": 20.0}
    settled = [{"part": "node", "quiet": True, "waited_s": 12.3}]
    assert raw_path_bench._voided_text({}) == ""  # a report from before the rule
    text = raw_path_bench._voided_text({"void_rule": rule, "voided_rounds": [],
                                        "settled": settled})
    assert "for 10 s (waited part node 12 s)." in text and text.endswith("none was.")
    blocked = "a publish of the driver took 333 ms"
    voided = [{"label": "part B: echo, round 2, loaded", "why": blocked, "counted": False},
              {"label": "part node: echo, round 3", "why": blocked, "counted": False},
              {"label": "part node: echo, round 3", "why": blocked, "counted": False},
              {"label": "part node: echo, round 3", "why": "a node joined or left the graph",
               "counted": True}]
    text = raw_path_bench._voided_text({"void_rule": rule, "voided_rounds": voided,
                                        "settled": settled})
    assert text.endswith(
        "2 rounds (part B: echo, round 2, loaded: 1 void attempt (" + blocked + "), measured "
        "again; part node: echo, round 3: 3 void attempts (" + blocked + "; a node joined or "
        "left the graph), counted although void on every attempt).")
    assert "took more than 20 ms" in text


def test_the_report_says_when_the_graph_never_settled():
    rule = {"settle_s": 10.0, "driver_publish_ms": 20.0}
    settled = [{"part": "isolation", "quiet": False, "waited_s": 60.0}]
    text = raw_path_bench._voided_text({"void_rule": rule, "voided_rounds": [],
                                        "settled": settled})
    assert "except in part isolation: the graph was never quiet that long" in text


def test_a_stub_publisher_thread_does_not_leak():
    before = threading.active_count()
    stub_stream_driver(BlockingPublisher(0, 0.0)).stream(Server(), object(), [], 5, 1000.0,
                                                          measure_cpu=False)
    time.sleep(0.05)
    assert threading.active_count() == before


class CountingServer:
    """A stand-in server whose CPU clock advances ``step`` s at each reading."""

    def __init__(self, namespace: str, step: float):
        self.namespace, self.label, self.step, self.clock = namespace, namespace, step, 0.0

    def cpu_seconds(self) -> float:
        self.clock += self.step
        return self.clock


def test_interleaved_streams_alternate_message_by_message_and_measure_each_server():
    """Each server gets every message, in turn, and its own CPU and round-trip times."""
    sends = []
    driver = stub_stream_driver(None)

    class AnsweringPublisher:  # records the send and answers at once on the server's topic
        def __init__(self, namespace):
            self.namespace = namespace

        def publish(self, index):
            sends.append((self.namespace, index))
            times = driver.receive_ns[f"{self.namespace}/robot_dynamics/gravity"]
            times[index] = time.perf_counter_ns()

    driver.publisher = lambda topic, message_type, qos=None: AnsweringPublisher(
        topic.rsplit("/", 1)[0])
    servers = [CountingServer("/a", 0.25), CountingServer("/b", 1.5)]
    count = 30
    results = driver.stream_interleaved(
        servers, object(), [[f"{server.namespace}/robot_dynamics/gravity"]
                            for server in servers], count, 1000.0)
    assert sends == [(namespace, index) for index in range(count) for namespace in ("/a", "/b")]
    assert [result["cpu_s"] for result in results] == [0.25, 1.5]  # each its own clock
    for result in results:
        gravity = result["topics"]["gravity"]
        assert result["messages"] == count and gravity["received"] == count
        # answered after being sent, by the same server's send: never negative
        assert len(gravity["rtt_us"]) == count and min(gravity["rtt_us"]) >= 0.0
    assert driver.receive_ns == {}  # every topic's times handed over


def test_the_interleaved_ratio_is_reported_with_its_95_percent_interval():
    assert raw_path_bench._mean_interval([0.95, 0.95, 0.95]) == "0.950 ± 0.000× (95 %)"
    # two rounds 0.9 and 1.1: mean 1.0, s = 0.1414, t(1 dof) = 12.71: 12.71 * 0.1414 / √2
    assert raw_path_bench._mean_interval([0.9, 1.1]) == "1.000 ± 1.271× (95 %)"
    # sixteen rounds (an 8-round run's interleaved ones), t(15 dof) = 2.13
    values = [0.9, 1.0] * 8
    assert raw_path_bench._mean_interval(values) == (
        f"0.950 ± {2.13 * 0.05164 / 4:.3f}× (95 %)")
