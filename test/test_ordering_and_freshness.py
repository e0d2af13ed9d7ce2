"""Stamp ordering, freshness of every field, header-stamp age and stalls (issue 11 items 5, 6, 9).

Plain pytest on the ROS-free server: receive times (``now``, monotonic s) and the node clock
(``clock_ns``, ROS time ns) are passed in, so every bound is checked exactly. Models: the
lecture notes' planar 2R arm (closed-form ``g(q)``) and the example-robot-data Panda (the 2.7 N·m
case of the issue). Tolerances: ``CLOSED_FORM = 1e-9`` N·m (RNEA and the printed formula on the
same doubles differ by rounding only); ``SAME_CORE = 1e-12`` N·m where the server's number is
compared with :class:`RobotDynamics` evaluating the same algorithm on the same doubles.
"""

from __future__ import annotations

import math
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from server_harness import (
    CLOSED_FORM,
    NAMES,
    SAME_CORE,
    URDF,
    Log,
    Q,
    gravity_of,
    make_server,
)

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.joint_state_merger import JointStateMerger
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.server.dynamics_server import (
    OK,
    ORDERING_RESET_AFTER_MESSAGES,
    ORDERING_RESET_AFTER_S,
    WARN,
    DynamicsServer,
    Outputs,
    stale_check_period,
)
from robot_dynamics_ros.server.settings import settings_from_values

HOUR_NS = 3600 * 10**9
MS = 1_000_000  # ns
PANDA = {"robot": "panda", "locked_joints": ["panda_finger_joint1"], "locked_positions": [0.02]}
#: Panda at rest in its "ready" pose (rad), inside every joint's URDF limits.
PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def feed(server, q, now, stamp_ns=0, names=NAMES, velocities=(), efforts=(), clock_ns=0,
         **kwargs):
    return server.on_joint_state(list(names), [float(x) for x in q],
                                 [float(x) for x in velocities], [float(x) for x in efforts],
                                 stamp_ns, now, clock_ns=clock_ns, **kwargs)


def everyone_listens(output: str) -> bool:
    return True


@pytest.fixture(scope="module")
def panda() -> RobotDynamics:
    return RobotDynamics(load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02}))


# ------------------------------------------------------------------ item 5: stamp ordering
def test_merger_other_robots_message_does_not_take_part_in_ordering():
    merger = JointStateMerger(NAMES)
    assert merger.update(["other_robot_joint"], [0.0], stamp_ns=HOUR_NS).accepted
    update = merger.update(list(NAMES), list(Q), stamp_ns=1000)
    assert update.accepted, update.detail
    np.testing.assert_array_equal(merger.positions, Q)


def test_other_robot_an_hour_ahead_blocks_nothing_with_stale_timeout_zero():
    server, _ = make_server(stale_timeout=0.0)
    assert feed(server, [0.0], now=1.0, stamp_ns=HOUR_NS, names=("other_joint",)) is None
    for k in range(1, 101):  # 0.5 s of good data at 200 Hz
        outputs = feed(server, Q, now=1.0 + k * 0.005, stamp_ns=k * 5 * MS)
        assert type(outputs) is Outputs, outputs
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert server.rejection_counts == {}


def test_second_robot_50_ms_ahead_at_20_hz_rejects_no_good_message():
    server, _ = make_server()
    answered = 0
    for k in range(1, 201):  # 1 s: this robot at 200 Hz, another robot at 20 Hz, 50 ms ahead
        t_ms = k * 5
        if t_ms % 50 == 0:
            feed(server, [1.0, 2.0], now=t_ms / 1000, stamp_ns=(t_ms + 50) * MS,
                 names=("other_a", "other_b"))
        answered += type(feed(server, Q, now=t_ms / 1000, stamp_ns=t_ms * MS)) is Outputs
    assert answered == 200 and server.rejection_counts == {}


@pytest.mark.parametrize("stale_timeout", [0.0, 0.5])
def test_a_stamp_far_ahead_for_this_robot_locks_out_good_data_for_a_bounded_time(stale_timeout):
    """One message of this robot's joints stamped an hour ahead (no clock to compare with)."""
    server, log = make_server(stale_timeout=stale_timeout)
    feed(server, Q, now=1.0, stamp_ns=1000 * MS)
    feed(server, Q, now=1.0, stamp_ns=1000 * MS + HOUR_NS)
    refused_at, moved = [], Q + 0.1
    for k in range(1, 201):  # 1 s of good data at 200 Hz
        t_ms = 1000 + 5 * k
        result = feed(server, moved, now=t_ms / 1000, stamp_ns=t_ms * MS)
        if type(result) is not Outputs:
            assert result.reason == "stamp_backwards"
            refused_at.append(t_ms)
            report = server.diagnostics(t_ms / 1000)
            assert report.level == WARN and "stamp_backwards" in report.message
            assert report.values["last_rejection"].startswith("stamp_backwards: ")
    # Refused from the first message until both bounds are passed, then never again: the run
    # started at 1005 ms; the reset comes with the first message at least the bound later.
    bound_ms = ORDERING_RESET_AFTER_S * 1000
    assert refused_at[0] == 1005 and refused_at == list(range(1005, refused_at[-1] + 1, 5))
    assert bound_ms - 5 <= refused_at[-1] - refused_at[0] <= bound_ms
    assert len(refused_at) >= ORDERING_RESET_AFTER_MESSAGES
    assert log.containing("ordering reset", "warning")
    np.testing.assert_allclose(result.gravity, gravity_of(moved), rtol=0, atol=CLOSED_FORM)
    assert not server.stale


def test_an_occasional_reordered_message_is_still_refused_and_ordering_kept():
    server, log = make_server(stale_timeout=0.0)
    for k, stamp_ms in enumerate((10, 30, 20, 40, 35, 50, 45, 60)):
        result = feed(server, Q + 0.01 * k, now=1.0 + 0.1 * k, stamp_ns=stamp_ms * MS)
        assert (type(result) is Outputs) == (stamp_ms not in (20, 35, 45)), stamp_ms
    assert server.rejection_counts == {"stamp_backwards": 3}
    assert not log.containing("ordering reset")


def test_diagnostics_warn_with_the_last_rejection_while_refusing_then_ok():
    server, _ = make_server()
    feed(server, Q, now=1.0, stamp_ns=2000 * MS)
    feed(server, Q, now=1.01, stamp_ns=1990 * MS)
    report = server.diagnostics(1.02)
    assert report.level == WARN
    assert report.values["last_rejection"] == (
        f"stamp_backwards: stamp {1990 * MS} ns is older than the last accepted {2000 * MS} "
        "ns for these joints")
    assert report.values["rejected.stamp_backwards"] == 1
    feed(server, Q, now=3.5, stamp_ns=4500 * MS)
    later = server.diagnostics(3.5)  # more than two diagnostics periods after the rejection
    assert later.level == OK and later.values["rejected.stamp_backwards"] == 1


# ------------------------------------------------------------------ item 6a: old fields
def test_panda_at_rest_after_a_stale_period_uses_no_old_velocity(panda):
    """The issue's case: moving, silent, then at rest without a velocity field."""
    server, _ = make_server(**PANDA, stale_timeout=0.5, reference_timeout=0.0,
                            publish__coriolis=True)
    dof = panda.dof
    server.set_reference(server.serving, PANDA_READY, np.zeros(dof), np.zeros(dof),
                         np.ones(dof, dtype=bool), now=1.0)
    moving = np.full(dof, 1.5)  # rad/s
    feed(server, PANDA_READY, now=1.0, names=panda.joint_names, velocities=moving)
    server.tick(1.6)
    assert server.stale
    outputs = feed(server, PANDA_READY, now=2.0, names=panda.joint_names)  # no velocity field
    g = panda.gravity_torques(PANDA_READY)
    np.testing.assert_allclose(outputs.inverse_dynamics, g, rtol=0, atol=SAME_CORE)
    np.testing.assert_allclose(outputs.coriolis, np.zeros(dof), rtol=0, atol=SAME_CORE)


def test_a_velocity_field_that_stops_ages_out_per_joint_after_stale_timeout():
    server, _ = make_server(stale_timeout=0.5, publish__coriolis=True)
    v = np.array([2.0, -1.0])
    feed(server, Q, now=1.0, velocities=v)
    used = feed(server, Q, now=1.5, names=NAMES)  # 0.5 s old: still counts as received
    expected = RobotDynamics(load_model(urdf_xml=URDF)).coriolis_torques(Q, v)
    np.testing.assert_allclose(used.coriolis, expected, rtol=0, atol=SAME_CORE)
    feed(server, [Q[1]], now=1.5, names=("joint2",), velocities=[v[1]])  # joint2 keeps it
    aged = feed(server, Q[:1], now=1.6, names=("joint1",))  # joint1's is 0.6 s old
    expected = RobotDynamics(load_model(urdf_xml=URDF)).coriolis_torques(Q, [0.0, v[1]])
    np.testing.assert_allclose(aged.coriolis, expected, rtol=0, atol=SAME_CORE)
    assert not server.stale


def test_an_effort_that_stops_ages_out_no_residual_for_that_joint():
    """Two partial publishers; joint2's stops carrying an effort at 1.0 s, its positions go on."""
    server, _ = make_server(stale_timeout=0.5, publish__residual=True)
    feed(server, [Q[1]], now=1.0, names=("joint2",), efforts=[1.0])
    for k in range(11):  # 1.0 s ... 2.0 s at 10 Hz
        now = 1.0 + 0.1 * k
        feed(server, [Q[1]], now=now, names=("joint2",))  # no effort field any more
        outputs = feed(server, [Q[0]], now=now, names=("joint1",), efforts=[3.0])
        expected = ["joint1", "joint2"] if now - 1.0 <= 0.5 else ["joint1"]
        assert outputs.residual_names == expected, now
    np.testing.assert_allclose(outputs.residual, [3.0 - gravity_of(Q)[0]], rtol=0,
                               atol=CLOSED_FORM)


def test_after_a_stale_period_no_old_position_velocity_or_effort_is_used():
    server, _ = make_server(stale_timeout=0.5, publish__residual=True, publish__coriolis=True)
    feed(server, Q, now=1.0, velocities=[2.0, 2.0], efforts=[5.0, 6.0])
    server.tick(1.6)
    assert server.stale
    result = feed(server, [Q[0]], now=2.0, names=("joint1",), efforts=[3.0])
    assert result.reason == "incomplete" and "joint2" in result.detail  # its q is from before
    outputs = feed(server, [Q[1]], now=2.01, names=("joint2",))
    np.testing.assert_allclose(outputs.coriolis, [0.0, 0.0], rtol=0, atol=SAME_CORE)
    assert outputs.residual is None  # this message had no efforts
    outputs = feed(server, [Q[0]], now=2.02, names=("joint1",), efforts=[3.0])
    assert outputs.residual_names == ["joint1"]  # joint2's 6.0 N·m is from before the stale


# ------------------------------------------------------------------ item 6b: old data, stalls
def test_data_older_than_stale_timeout_by_the_header_stamp_is_refused():
    server, _ = make_server(stale_timeout=0.5)
    clock = 100 * 10**9
    assert type(feed(server, Q, now=1.0, stamp_ns=clock - 500 * MS, clock_ns=clock)) is Outputs
    result = feed(server, Q + 0.1, now=1.01, stamp_ns=clock - 501 * MS, clock_ns=clock)
    assert result.reason == "too_old" and "0.501 s" in result.detail
    np.testing.assert_array_equal(server.serving.merger.positions, Q)  # not merged
    server.tick(1.6)
    assert server.stale  # refused data is not fresh data
    assert server.diagnostics(1.6).values["last_rejection"].startswith("too_old: ")


def test_stamps_in_the_future_beyond_stale_timeout_are_refused():
    server, _ = make_server(stale_timeout=0.5)
    clock = 100 * 10**9
    assert feed(server, Q, now=1.0, stamp_ns=clock + HOUR_NS, clock_ns=clock).reason == \
        "future_stamp"
    assert type(feed(server, Q, now=1.0, stamp_ns=clock + 500 * MS, clock_ns=clock)) is Outputs
    assert feed(server, Q, now=1.0, stamp_ns=clock + 501 * MS, clock_ns=clock).reason == \
        "future_stamp"


def test_age_check_skipped_unstamped_unknown_clock_disabled_or_other_robot():
    clock = 100 * 10**9
    server, _ = make_server(stale_timeout=0.5)
    assert type(feed(server, Q, now=1.0, stamp_ns=0, clock_ns=clock)) is Outputs
    assert type(feed(server, Q, now=1.0, stamp_ns=5 * MS, clock_ns=0)) is Outputs
    assert feed(server, [0.0], now=1.0, stamp_ns=1, clock_ns=clock,
                names=("other_joint",)) is None
    disabled, _ = make_server(stale_timeout=0.0)
    assert type(feed(disabled, Q, now=1.0, stamp_ns=1, clock_ns=clock)) is Outputs
    assert server.rejection_counts == {} and disabled.rejection_counts == {}


def test_a_stall_of_the_tick_is_counted_and_reported():
    """Without ``due``: a gap between two ticks longer than ``stale_timeout`` is a stall."""
    server, _ = make_server(stale_timeout=0.5)
    for k in range(50):
        server.tick(1.0 + 0.02 * k)
    server.tick(1.98 + 0.5)  # 0.5 s: the longest gap that is not a stall
    values = server.diagnostics(2.5).values
    assert values["stalls"] == 0 and values["longest_stall_s"] == 0.0
    server.tick(2.48 + 1.2)  # 1.2 s after the previous: 0.95 s after it was due (+ 0.25)
    server.tick(3.7)
    report = server.diagnostics(3.7)
    assert report.values["stalls"] == 1
    assert report.values["longest_stall_s"] == pytest.approx(0.95)
    assert report.level >= WARN


def test_stale_and_fresh_again_lines_are_throttled_when_the_state_flips_at_every_message():
    """``stale_timeout`` 15 ms, joint_states at 50 Hz: stale and fresh at every message.

    Each transition logged a line: 340 lines in ~4 s (a new-user walkthrough). Now each
    kind at most once a second, the next one with the number left out; the state itself
    still flips (the outputs stop and resume as before).
    """
    server, log = make_server(stale_timeout=0.015)
    flips = 0
    for k in range(100):  # 2 s at 50 Hz
        now = 1.0 + 0.02 * k
        feed(server, Q, now=now)
        server.tick(now + 0.019)
        flips += server.stale
    assert flips == 100
    stale = log.containing("joint_states stale", "error")
    fresh = log.containing("fresh again", "info")
    assert len(stale) == 2 and len(fresh) == 2, (stale, fresh)  # at 1.0 (1.019) and 2.0 s
    assert "(49 more since the last report)" in stale[1]
    assert "(49 more since the last report)" in fresh[1]


def test_the_stale_check_is_planned_at_the_stale_moment_and_a_late_one_is_a_stall():
    """The stale check is planned at the stale moment; one run too late is a stall.

    ``next_check_delay``: just after the newest joint_states would go stale, at most
    ``stale_timeout``/2 away; a tick more than that period later than planned is a stall,
    as long as its lateness (a lower bound: the stall may have begun up to a period
    earlier).

    stale_timeout 0.5 s: period 0.25 s, margin 1 ms. The numbers are sums of a few doubles
    of order 1: ``approx``'s default relative 1e-6 is far above their rounding (~1e-15).
    """
    server, _ = make_server(stale_timeout=0.5)
    assert stale_check_period(0.5) == 0.25 and stale_check_period(0.0) == 0.25
    assert stale_check_period(0.004) == 0.02 and stale_check_period(0.03) == 0.02
    assert server.next_check_delay(1.0) == 0.25  # nothing received: the period
    feed(server, Q, now=1.0)
    assert server.next_check_delay(1.0) == 0.25  # fresh: stale at 1.5, after the period
    assert server.next_check_delay(1.3) == pytest.approx(0.201)  # 1.5 + 0.001 - 1.3
    assert server.next_check_delay(1.495) == 0.02  # due in 6 ms: not sooner than 20 ms
    assert server.tick(1.501) is None and server.stale  # seen 1 ms after 1.5
    assert server.next_check_delay(1.501) == 0.25  # stale already: the period again
    # Planned at 1.75 and run at 2.0: 0.25 s late, not more than the period: no stall,
    # although the gap since the previous tick (0.499 s) is close to stale_timeout.
    server.tick(2.0)
    assert server.diagnostics(2.0).values["stalls"] == 0
    server.next_check_delay(2.0)  # planned for 2.25, run at 2.6: a stall of at least 0.35 s
    server.tick(2.6)
    values = server.diagnostics(2.6).values
    assert values["stalls"] == 1 and values["longest_stall_s"] == pytest.approx(0.35)
    # The first tick of a node counts too: planned at start (due 0.25), run 0.7 s late.
    fresh, _ = make_server(stale_timeout=0.5)
    fresh.next_check_delay(0.0)
    fresh.tick(0.95)
    assert fresh.diagnostics(0.95).values["longest_stall_s"] == pytest.approx(0.7)


# ------------------------------------------------------------------ item 9: out of limits
def test_positions_outside_the_urdf_limits_are_served_warned_and_counted(panda):
    server, log = make_server(**PANDA)
    limits = panda.joint_limits
    beyond = PANDA_READY.copy()
    beyond[3] = limits.position_upper[3] + 0.01  # panda_joint4 slightly past its upper limit
    for k in range(150):  # 1.5 s at 100 Hz
        outputs = feed(server, beyond, now=1.0 + 0.01 * k, names=panda.joint_names)
        np.testing.assert_allclose(outputs.gravity, panda.gravity_torques(beyond), rtol=0,
                                   atol=SAME_CORE)
    values = server.diagnostics(2.5).values
    assert values["out_of_limits.panda_joint4"] == 150
    assert not any(key.startswith("out_of_limits.") and key != "out_of_limits.panda_joint4"
                   for key in values)
    warnings = log.containing("outside its URDF limits", "warning")
    assert len(warnings) == 2 and "panda_joint4" in warnings[0]  # at 1.0 s and 2.0 s


def test_unconfigured_lifecycle_server_says_so_once_per_state_entry():
    values = {"robot_description": URDF}
    log = Log()
    server = DynamicsServer(settings_from_values(values), log, active=False, now=0.0)
    server.loading = False  # what the lifecycle node does before configure and after cleanup
    for k in range(300):  # 3 s of joint_states at 100 Hz
        assert feed(server, Q, now=1.0 + 0.01 * k).reason == "unconfigured"
    assert len(log.containing("unconfigured")) == 1
    assert server.rejection_counts == {"unconfigured": 300}
    server.loading = True  # configure ... cleanup: unconfigured again
    assert server.load_initial(5.0)
    server.release()
    server.loading = False
    feed(server, Q, now=6.0)
    assert len(log.containing("unconfigured")) == 2


# ------------------------------------------------------------------ property-based
@st.composite
def server_calls(draw):
    """One call of the server API with hostile arguments, and a time step (s) before it."""
    names = list(PANDA_NAMES)
    value = st.one_of(st.floats(-4.0, 4.0), st.sampled_from([math.nan, math.inf, 1e308, -1e308]))
    kind = draw(st.sampled_from(["joint_state", "joint_state", "reference", "wrench", "tick"]))
    step = draw(st.floats(0.0, 0.8))
    if kind == "joint_state":
        chosen = draw(st.lists(st.sampled_from(names + ["other_a", "other_b"]), max_size=10))
        count = len(chosen) + draw(st.sampled_from([0, 0, 0, 1, -1]))
        positions = draw(st.lists(value, min_size=max(count, 0), max_size=max(count, 0)))
        velocities = draw(st.one_of(st.just([]), st.lists(value, min_size=len(positions),
                                                          max_size=len(positions))))
        efforts = draw(st.one_of(st.just([]), st.lists(value, min_size=len(chosen),
                                                       max_size=len(chosen))))
        stamp = draw(st.one_of(st.just(0), st.integers(0, 2**62)))
        clock = draw(st.one_of(st.just(0), st.integers(0, 2**62)))
        return step, ("joint_state", chosen, positions, velocities, efforts, stamp, clock)
    if kind == "reference":
        arrays = [np.array(draw(st.lists(value, min_size=7, max_size=7))) for _ in range(3)]
        return step, ("reference", *arrays)
    if kind == "wrench":
        frame = draw(st.sampled_from(["panda_hand", "panda_link7", "no_such_frame", ""]))
        return step, ("wrench", frame, draw(st.lists(value, min_size=6, max_size=6)))
    return step, ("tick",)


PANDA_NAMES = ("panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4", "panda_joint5",
               "panda_joint6", "panda_joint7")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(calls=st.lists(server_calls(), max_size=40))
def test_any_call_sequence_raises_nothing_outputs_finite_within_limits_recovers(panda, calls):
    server, _ = make_server(**PANDA, stale_timeout=0.5, reference_timeout=0.0,
                            publish__coriolis=True, publish__residual=True)
    limits, now = panda.effort_limits, 1.0
    for step, call in calls:
        now += step
        if call[0] == "joint_state":
            result = feed(server, call[2], now, call[5], call[1], call[3], call[4], call[6],
                          listening=everyone_listens)
        elif call[0] == "reference":
            mask = np.ones(7, dtype=bool)
            result = server.set_reference(server.serving, *call[1:], mask, now)
        elif call[0] == "wrench":
            result = server.set_tip_wrench(call[1], call[2], now)
        else:
            result = server.tick(now)
        if type(result) is Outputs:
            for name in ("gravity", "inverse_dynamics"):
                torques = getattr(result, name)
                if torques is not None:
                    assert np.isfinite(torques).all() and (np.abs(torques) <= limits).all()
            for name in ("coriolis", "residual"):
                torques = getattr(result, name)
                assert torques is None or np.isfinite(torques).all()
        server.diagnostics(now)
    server.tick(now + 0.6)  # a stale period (or an idle one, if nothing was accepted)
    clock = 10**18
    outputs = feed(server, PANDA_READY, now + 0.61, clock, PANDA_NAMES, clock_ns=clock)
    assert type(outputs) is Outputs, outputs
    np.testing.assert_allclose(outputs.gravity, panda.gravity_torques(PANDA_READY), rtol=0,
                               atol=SAME_CORE)


# ------------------------------------------------------------------ in-process node
@pytest.mark.ros
def test_node_other_robot_ahead_blocks_nothing_and_old_data_after_a_stall_is_refused(
        ros_context, ros_rig):
    """A real DynamicsNode: its ROS clock judges stamps; a stall of this process is seen."""
    from rclpy.qos import QoSProfile
    import ros_test_utils
    from sensor_msgs.msg import JointState

    node = ros_test_utils.dynamics_node(ros_context, robot="panda",
                                        locked_joints=["panda_finger_joint1"],
                                        locked_positions=[0.02], stale_timeout=0.5)
    rig = ros_rig(node, "freshness_probe")
    gravity = rig.collect(JointState, "/robot_dynamics/gravity", QoSProfile(depth=100))
    publisher = rig.probe.create_publisher(JointState, "joint_states", 10)
    assert rig.spin_until(lambda: publisher.get_subscription_count() >= 1
                          and node.count_subscribers("/robot_dynamics/gravity") >= 1)
    clock = rig.probe.get_clock()

    def message(names, q, offset_ns=0):
        state = JointState(name=list(names), position=[float(x) for x in q])
        stamp_ns = clock.now().nanoseconds + offset_ns
        state.header.stamp.sec, state.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        return state

    publisher.publish(message(("other_a", "other_b"), [0.0, 0.0], HOUR_NS))
    rig.spin_for(0.1)
    publisher.publish(message(PANDA_NAMES, PANDA_READY))
    assert rig.spin_until(lambda: len(gravity) == 1), node.rejection_counts
    panda = RobotDynamics(load_model(robot="panda",
                                     locked_joints={"panda_finger_joint1": 0.02}))
    np.testing.assert_allclose(gravity[0].effort, panda.gravity_torques(PANDA_READY), rtol=0,
                               atol=SAME_CORE)
    # This process stalls 0.8 s (no spinning) with a message queued for the node.
    publisher.publish(message(PANDA_NAMES, PANDA_READY))
    time.sleep(0.8)
    assert rig.spin_until(lambda: node.rejection_counts.get("too_old", 0) == 1)
    rig.spin_for(0.1)
    assert len(gravity) == 1  # the 0.8 s old message did not become a torque
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    # At least the sleep less one stale-check period (0.25 s): the check may have been due
    # up to a period after the sleep began.
    assert int(values["stalls"]) >= 1 and float(values["longest_stall_s"]) >= 0.8 - 0.25
    age = float(values["last_rejection"].removeprefix("too_old: stamp is ").split(" s ")[0])
    assert age >= 0.8  # s: the sleep, plus the time to publish and spin
    publisher.publish(message(PANDA_NAMES, PANDA_READY))  # fresh data is served again
    assert rig.spin_until(lambda: len(gravity) == 2)
