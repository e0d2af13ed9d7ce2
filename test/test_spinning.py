"""``spin_events_until``: the stop reasons arrive as events, only ``done`` is polled (issue 12).

Each timer expiry of an idle node is an executor wake-up (~0.1 ms CPU on the benchmark
machine); the 10 Hz poll of the stop reasons was one in every process. Here a real
EventsExecutor spins a real node: a context shut down from another thread ends the spin with
no timer in the node, and ``done`` is asked by one timer at ``done_period``. The waits are
bounded (``JOIN``) and are not what is asserted: a spin that never ends fails by its join.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.experimental import EventsExecutor

from robot_dynamics_ros.ros import spinning

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

#: Longest wait for a spin to end, s: far above SPIN_BACKSTOP, so a missed stop shows as a
#: spin still running (the loop would then end only through the backstop, every 1 s).
JOIN = 10.0


@pytest.fixture
def spun(ros_context):
    """``(node, executor, stop)`` on the test's context; the executor is shut down after."""
    node = rclpy.create_node("spinning_probe", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    executor.add_node(node)
    try:
        yield node, executor, spinning.StopRequest()
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()


def spin_in_thread(executor, node, stop, **keywords) -> threading.Thread:
    thread = threading.Thread(target=spinning.spin_events_until,
                              args=(executor, node, stop), kwargs=keywords, daemon=True)
    thread.start()
    return thread


def test_without_done_no_timer_runs_and_a_context_shutdown_stops_the_spin(spun, ros_context):
    node, executor, stop = spun
    thread = spin_in_thread(executor, node, stop)
    time.sleep(0.3)  # the spin has begun (a stop set before it would also end it)
    timers_while_spinning = list(node.timers)
    ros_context.shutdown()
    thread.join(JOIN)
    assert not thread.is_alive(), "a context shut down elsewhere did not end the spin"
    assert timers_while_spinning == []
    assert stop.is_set()  # on_shutdown set it: the spin did not wait for its backstop


def test_a_context_shut_down_before_the_spin_ends_it_at_once(spun, ros_context):
    node, executor, stop = spun
    ros_context.shutdown()
    thread = spin_in_thread(executor, node, stop)
    thread.join(JOIN)
    assert not thread.is_alive()
    assert stop.is_set()


def test_done_is_asked_by_one_timer_at_its_period(spun):
    node, executor, stop = spun
    asked = []
    release = threading.Event()

    def done() -> bool:
        asked.append(time.monotonic())
        return release.is_set()

    thread = spin_in_thread(executor, node, stop, done=done, done_period=0.05)
    time.sleep(0.3)
    periods = [timer.timer_period_ns for timer in node.timers]
    release.set()
    thread.join(JOIN)
    assert not thread.is_alive(), "done() became true and the spin went on"
    assert periods == [50_000_000]
    assert len(asked) >= 3  # asked at 20 Hz for 0.3 s, not only at the backstop (1 Hz)
    assert stop.is_set()
    assert list(node.timers) == []  # the watchdog is destroyed with the spin


def test_a_stop_request_ends_the_spin_and_the_context_lives_on(spun, ros_context):
    node, executor, stop = spun
    thread = spin_in_thread(executor, node, stop)
    time.sleep(0.2)
    stop.set()
    thread.join(JOIN)
    assert not thread.is_alive()
    assert ros_context.ok()


SIGNAL_PROBE = """
import sys
from rclpy.node import Node
from robot_dynamics_ros.ros import spinning
spinning.SPIN_BACKSTOP = 60.0  # only the signal can end the spin in time

def make():
    node = Node('signal_probe')
    print('built', flush=True)
    return node

sys.exit(spinning.run_node(make, 'events', ['signal_probe']))
"""


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_an_events_spin_that_has_no_timer_to_run(ros_env, number):
    """A node without timers: only the signal can end its spin (the backstop is 60 s here).

    The Python handler runs only when the main thread runs Python, and the spin's main
    thread waits in C++ for a callback that never comes: the stop waited for the backstop
    (``signals_wake`` fixes it). ``JOIN`` is far below the 60 s backstop.
    """
    process = subprocess.Popen([sys.executable, "-c", SIGNAL_PROBE], env=ros_env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    try:
        assert process.stdout.readline().strip() == "built"
        time.sleep(1.0)  # inside the spin by now
        process.send_signal(number)
        assert process.wait(JOIN) == 0, process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
