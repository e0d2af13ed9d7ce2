"""The raw lane (``on_steady_joint_state``) against the full path, message by message.

The raw node takes a joint_states message laid out as the previous one straight from its bytes
(:meth:`JointStateDecoder.values_same_layout` → :meth:`DynamicsServer.on_steady_joint_state`)
and falls back to the full path (:meth:`JointStateDecoder.decode` →
:meth:`DynamicsServer.on_joint_state`) for anything the lane does not take. It is only an
optimisation: for every message it must give what the full path alone gives.

Two servers with the same settings see the same stream, one through the full path only, one
through the lane with its fallback, both fed from the same CDR bytes (ROS-free: the bytes come
from :func:`cdr.encode_joint_state`). The stream is mostly the steady case (same names, new
values) broken by what a real stream has: NaN and inf in each field, stamps backwards, equal,
too old or in the future, gaps longer than ``stale_timeout`` (the server goes stale), new name
orders, velocities or efforts appearing and going, other robots' names, a partial message,
duplicates, a deactivation with an activation ramp, references in measured mode, positions
beyond the URDF limits and torques beyond the effort limits (clamped). Every return value must
be equal, arrays bit for bit (the same doubles go through the same arithmetic), and so must
the merged state, the counts and the diagnostics at the end. The lane must have taken most
messages, or the test would prove nothing.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
from server_harness import make_server

from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros import cdr
from robot_dynamics_ros.server.dynamics_server import Outputs, Rejection
from robot_dynamics_ros.server.settings import settings_from_values

ARM = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")  # locked, and its mimic follower
OTHER_ROBOT = ("ur_shoulder_pan_joint", "ur_elbow_joint")
STALE_TIMEOUT = 0.05  # s
PANDA = dict(robot="panda", locked_joints=["panda_finger_joint1"], locked_positions=[0.02],
             stale_timeout=STALE_TIMEOUT, reference_timeout=0.05)  # references expire
CONFIGURATIONS = {
    "defaults": {},
    "measured_clamped_scaled": dict(
        feedforward__state="measured", clamp_to_effort_limits=True,
        torque_scales=[1.0, 6.0, 1.0, 6.0, 1.0, 1.5, 1.0],  # joint 2 and 4 beyond 87 N·m
        torque_offsets=[0.1, -0.2, 0.0, 0.3, 0.0, 0.05, -0.05],
        command_joints=list(ARM[:6]), command_groups__wrist=list(ARM[4:])),
    "no_stamp_check": dict(stamp_check=False, clamp_to_effort_limits=True),
    "reference_mode_beyond_effort_limits": dict(
        feedforward__state="reference", clamp_to_effort_limits=True,
        torque_scales=[1.0, 6.0, 1.0, 6.0, 1.0, 1.5, 1.0], command_joints=list(ARM[1:])),
    # ~/gravity/command from the lane's floats (no scales: the one-call gravity)
    "command_joints": dict(command_joints=[ARM[5], ARM[0], ARM[3]]),
    "one_command_joint": dict(command_joints=[ARM[2]]),
}
LAYOUTS = (
    (ARM + FINGERS, True, False),  # what the benchmark sends
    (ARM + FINGERS, True, True),  # ros2_control's joint_state_broadcaster: all three
    (tuple(reversed(ARM)), True, True),
    (ARM, False, False),  # positions only
    (ARM, False, True),
    (ARM + OTHER_ROBOT, True, False),  # another robot's joints in the same message
    (ARM[:4], True, False),  # partial: never the lane
    (ARM + ARM[:1], True, False),  # a duplicate: refused by both
)


class Feeds:
    """The two ways into a server: the full path, and the lane with the full path behind it."""

    def __init__(self, configuration: dict):
        self.full, _ = make_server(**PANDA, **configuration)
        self.laned, _ = make_server(**PANDA, **configuration)
        self.full_decoder, self.lane_decoder = cdr.JointStateDecoder(), cdr.JointStateDecoder()
        self.taken = self.messages = 0

    def joint_state(self, data: bytes, now: float, clock_ns: int, listening):
        self.messages += 1
        message = self.full_decoder.decode(data)
        expected = self.full.on_joint_state(
            message.names, message.position.tolist(), message.velocity.tolist(),
            message.effort.tolist(), message.stamp_ns, now, listening, clock_ns)
        view = self.lane_decoder.values_same_layout(data)
        result = None
        if view is not None:
            names, values, sec, nanosec = view
            result = self.laned.on_steady_joint_state(
                names, values, self.lane_decoder.layout_columns,
                sec * 1_000_000_000 + nanosec, now, listening, clock_ns)
        if result is None:
            message = self.lane_decoder.decode(data)
            result = self.laned.on_joint_state(
                message.names, message.position.tolist(), message.velocity.tolist(),
                message.effort.tolist(), message.stamp_ns, now, listening, clock_ns)
        else:
            self.taken += 1
        return expected, result

    def both(self, method: str, *arguments):
        return (getattr(self.full, method)(*arguments),
                getattr(self.laned, method)(*arguments))


def assert_same_result(expected, result, step: int) -> None:
    assert type(result) is type(expected), (step, expected, result)
    if isinstance(expected, Rejection):
        assert (result.reason, result.detail) == (expected.reason, expected.detail), step
    if not isinstance(expected, Outputs):
        return
    for field in fields(Outputs):
        want, got = getattr(expected, field.name), getattr(result, field.name)
        if isinstance(want, dict):
            assert want.keys() == got.keys(), (step, field.name)
            pairs = [(want[key], got[key]) for key in want]
        elif isinstance(want, np.ndarray):
            if isinstance(got, (list, tuple)):  # the lane's ~/gravity: Python floats
                assert all(type(value) is float for value in got), (step, field.name, got)
                got = np.array(got)
            pairs = [(want, got)]
        else:
            assert got == want, (step, field.name, want, got)
            continue
        for want_values, got_values in pairs:
            assert got_values.shape == want_values.shape, (step, field.name)
            assert np.array_equal(got_values, want_values, equal_nan=True), (
                step, field.name, want_values, got_values)


def message_values(rng, layout, lower, upper):
    """Random positions within the limits (sometimes beyond), velocities, efforts."""
    names, with_velocity, with_effort = layout
    count = len(names)
    margin = 0.2 if rng.random() < 0.05 else 0.0  # now and then beyond the URDF limits
    position = rng.uniform(lower - margin, upper + margin, count)
    velocity = rng.uniform(-1.0, 1.0, count) if with_velocity else np.empty(0)
    effort = rng.uniform(-20.0, 20.0, count) if with_effort else np.empty(0)
    return position, velocity, effort


@pytest.mark.parametrize("configuration", sorted(CONFIGURATIONS))
def test_the_lane_gives_what_the_full_path_gives_message_by_message(configuration):
    feeds = Feeds(CONFIGURATIONS[configuration])
    loaded = load_model(robot="panda")
    limit = {name: loaded.limits[name] for name in ARM}
    rng = np.random.default_rng(12)
    layout, now, stamp_ns = LAYOUTS[0], 1.0, 1_000_000_000
    faults = ("nan_position", "nan_velocity", "nan_effort", "inf_position", "backwards",
              "equal", "too_old", "future", "gap", "stall", "layout", "deactivate",
              "activate", "reference", "garbage_names")
    subscribed: set[str] = set()
    for step in range(4000):
        if step % 400 == 0:  # ~/coriolis, ~/residual, ~/mass_matrix subscribers come and go
            subscribed = {output for output in ("coriolis", "residual", "mass_matrix")
                          if rng.random() < 0.5}
        now += 0.001
        stamp_ns += 1_000_000
        clock_ns = stamp_ns + int(rng.integers(0, 200_000))  # the stamp is 0-0.2 ms old
        fault = faults[rng.integers(len(faults))] if rng.random() < 0.08 else None
        if fault == "layout":
            layout = LAYOUTS[rng.integers(len(LAYOUTS))]
        elif fault in ("gap", "stall"):  # a stall: this node did not even tick meanwhile
            now += 3 * STALE_TIMEOUT
            stamp_ns += int(3 * STALE_TIMEOUT * 1e9)
            clock_ns = stamp_ns
            if fault == "gap":
                ticks = feeds.both("tick", now)
                assert (ticks[0] is None) == (ticks[1] is None), step
        elif fault == "deactivate":
            feeds.both("deactivate")
        elif fault == "activate":
            feeds.both("activate", now, 0.005)  # outputs ramp up over 5 ms
        elif fault == "reference" and feeds.full.serving is not None:
            q = np.array([(limit[name].lower + limit[name].upper) / 2 for name in ARM])
            accelerations = rng.uniform(-1.0, 1.0, len(ARM))
            for server in (feeds.full, feeds.laned):
                server.set_reference(server.serving, q, np.zeros(len(ARM)), accelerations,
                                     np.ones(len(ARM), dtype=bool), now)
        names = layout[0]
        lower = np.array([limit[name].lower if name in limit else -1.0 for name in names])
        upper = np.array([limit[name].upper if name in limit else 1.0 for name in names])
        position, velocity, effort = message_values(rng, layout, lower, upper)
        stamp = stamp_ns
        if fault == "nan_position":
            position[rng.integers(len(names))] = np.nan
        elif fault == "inf_position":
            position[rng.integers(len(names))] = np.inf
        elif fault == "nan_velocity" and velocity.size:
            velocity[rng.integers(len(names))] = np.nan
        elif fault == "nan_effort" and effort.size:
            effort[rng.integers(len(names))] = np.nan
        elif fault == "backwards":
            stamp = stamp_ns - 5_000_000
        elif fault == "equal":
            stamp = stamp_ns - 1_000_000  # the previous message's stamp
        elif fault == "too_old":
            stamp = clock_ns - int(2 * STALE_TIMEOUT * 1e9)
        elif fault == "future":
            stamp = clock_ns + int(2 * STALE_TIMEOUT * 1e9)
        if fault == "garbage_names":
            data = cdr.encode_joint_state(0, 0, "", ["a" * 10] * 3, [0.0])  # 1 value, 3 names
        else:
            data = cdr.encode_joint_state(stamp // 1_000_000_000, stamp % 1_000_000_000, "",
                                          names, position, velocity, effort)
        expected, result = feeds.joint_state(data, now, clock_ns, subscribed.__contains__)
        assert_same_result(expected, result, step)
        if step % 20 == 0:
            ticks = feeds.both("tick", now)
            assert (ticks[0] is None) == (ticks[1] is None), step

    # The lane must have been exercised, and must have left everything as the full path did.
    assert feeds.taken > 0.25 * feeds.messages, (feeds.taken, feeds.messages)
    full, laned = feeds.full, feeds.laned
    assert laned.rejection_counts == full.rejection_counts
    assert len(full.rejection_counts) >= 5, full.rejection_counts  # the faults did happen
    for attribute in ("positions", "velocities", "efforts", "known", "efforts_known"):
        assert np.array_equal(getattr(laned.serving.merger, attribute),
                              getattr(full.serving.merger, attribute)), attribute
    laned.serving.merger.age_out_efforts(now + 1.0, STALE_TIMEOUT)
    full.serving.merger.age_out_efforts(now + 1.0, STALE_TIMEOUT)
    assert not laned.serving.merger.efforts_known.any()
    assert np.array_equal(laned.serving.saturation_counts, full.serving.saturation_counts)
    want, got = full.diagnostics(now), laned.diagnostics(now)
    assert (got.level, got.message) == (want.level, want.message)
    unmeasured = {key for key in want.values if key.startswith("compute_latency")}  # NaN
    assert {key: value for key, value in got.values.items() if key not in unmeasured} == {
        key: value for key, value in want.values.items() if key not in unmeasured}


def test_the_lane_takes_the_steady_stream_and_gives_it_back_after_a_change_of_names():
    """A steady stream takes the lane from its second message on, also after new names.

    A new name order is decoded once, then taken again; the lane's outputs are the model's
    g(q).
    """
    server, _ = make_server(**PANDA)
    decoder = cdr.JointStateDecoder()
    rng = np.random.default_rng(3)
    taken = []
    for index, names in enumerate([ARM + FINGERS] * 50 + [tuple(reversed(ARM))] * 50):
        q = rng.uniform(-1.0, 1.0, len(names))
        stamp_ns = (index + 1) * 1_000_000
        data = cdr.encode_joint_state(0, stamp_ns, "", names, q, np.zeros(len(names)))
        now = 1.0 + index * 0.001
        view = decoder.values_same_layout(data)
        outputs = None if view is None else server.on_steady_joint_state(
            view[0], view[1], decoder.layout_columns, stamp_ns, now)
        taken.append(outputs is not None)
        if outputs is None:
            message = decoder.decode(data)
            outputs = server.on_joint_state(message.names, message.position.tolist(),
                                            message.velocity.tolist(), [], stamp_ns, now)
        order = [names.index(name) for name in ARM]
        model_q = q[order]
        np.testing.assert_allclose(outputs.gravity,
                                   server.serving.dynamics.gravity_torques(model_q),
                                   rtol=0, atol=1e-12)  # the same core twice: roundings only
    assert taken == [False] + [True] * 49 + [False] + [True] * 49


@pytest.mark.parametrize("new_timeout", [10.0, 0.0])
def test_a_stale_node_whose_stale_timeout_changes_is_made_fresh_by_the_full_path(new_timeout):
    """A stale node is made fresh by the full path, also after stale_timeout changed.

    Stale, then ``stale_timeout`` raised (or disabled) at runtime: the next messages are
    within the new timeout, so no gap sends them to the full path; the lane must still leave
    them to it while stale, which makes the node fresh again (found by review: the lane kept
    the node stale for good, diagnostics ERROR while torques were published).
    """
    feeds = Feeds({})
    names, now, stamp_ns = ARM + FINGERS, 1.0, 1_000_000_000
    q = np.zeros(len(names))
    q[3], q[5] = -1.5, 1.5  # within the Panda's limits

    def send():
        data = cdr.encode_joint_state(stamp_ns // 10**9, stamp_ns % 10**9, "", names, q,
                                      np.zeros(len(names)))
        expected, result = feeds.joint_state(data, now, stamp_ns, lambda output: False)
        assert_same_result(expected, result, feeds.messages)

    for _ in range(3):
        now, stamp_ns = now + 0.001, stamp_ns + 1_000_000
        send()
    now, stamp_ns = now + 4 * STALE_TIMEOUT, stamp_ns + int(4 * STALE_TIMEOUT * 1e9)
    feeds.both("tick", now)
    assert feeds.full.stale and feeds.laned.stale
    values = {name.replace("__", "."): value for name, value in PANDA.items()}
    values["stale_timeout"] = new_timeout
    for server in (feeds.full, feeds.laned):
        assert server.apply(settings_from_values(values), {"stale_timeout"}, now) is None
    for _ in range(5):
        now, stamp_ns = now + 0.001, stamp_ns + 1_000_000
        send()
    assert not feeds.full.stale and not feeds.laned.stale
    assert feeds.taken >= 6  # before the stale period, and after the first fresh message
    want, got = feeds.full.diagnostics(now), feeds.laned.diagnostics(now)
    assert (got.level, got.message) == (want.level, want.message)
