"""The ROS-free lifecycle state machine against the managed-node design and rcl's own graph."""

import pytest

from robot_dynamics_ros.server import lifecycle
from robot_dynamics_ros.server.lifecycle import (
    ACTIVATE,
    ACTIVE,
    CLEANUP,
    CONFIGURE,
    DEACTIVATE,
    ERROR,
    FAILURE,
    FINALIZED,
    INACTIVE,
    SUCCESS,
    UNCONFIGURED,
    LifecycleStateMachine,
)


def machine_with(**results):
    """A machine whose callbacks return ``results[name]`` and record the calls."""
    calls = []

    def callback(name):
        def run():
            calls.append(name)
            outcome = results.get(name, SUCCESS)
            if isinstance(outcome, Exception):
                raise outcome
            return outcome
        return run

    names = ("configure", "cleanup", "activate", "deactivate", "shutdown", "error")
    return LifecycleStateMachine({name: callback(name) for name in names}), calls


def test_full_cycle_reaches_every_primary_state():
    machine, calls = machine_with()
    for transition, state in ((CONFIGURE, INACTIVE), (ACTIVATE, ACTIVE),
                              (DEACTIVATE, INACTIVE), (CLEANUP, UNCONFIGURED)):
        outcome = machine.request(transition)
        assert outcome.accepted and outcome.success
        assert machine.state == state
    assert calls == ["configure", "activate", "deactivate", "cleanup"]
    outcome = machine.request(0, "shutdown")
    assert outcome.success and machine.state == FINALIZED
    assert machine.available_transitions() == ()


@pytest.mark.parametrize("transition_id, label", [
    (ACTIVATE, ""), (DEACTIVATE, ""), (CLEANUP, ""), (99, ""), (-1, ""), (0, "activate"),
    (0, "no_such_label"), (lifecycle.ACTIVE_SHUTDOWN, ""),
])
def test_invalid_requests_are_refused_without_running_a_callback(transition_id, label):
    machine, calls = machine_with()
    outcome = machine.request(transition_id, label)
    assert not outcome.accepted and not outcome.success
    assert "not valid in state 'unconfigured'" in outcome.reason
    assert "configure (1)" in outcome.reason and "shutdown (5)" in outcome.reason
    assert machine.state == UNCONFIGURED and calls == []


def test_failure_returns_to_the_start_state():
    machine, _ = machine_with(configure=FAILURE)
    outcome = machine.request(CONFIGURE)
    assert outcome.accepted and not outcome.success and outcome.result == FAILURE
    assert machine.state == UNCONFIGURED
    assert [step[0] for step in outcome.steps] == [CONFIGURE, 11]


def test_error_or_exception_goes_through_errorprocessing():
    machine, calls = machine_with(activate=RuntimeError("drive offline"))
    machine.request(CONFIGURE)
    outcome = machine.request(ACTIVATE)
    assert outcome.result == ERROR and not outcome.success
    assert "on_activate raised RuntimeError: drive offline" in outcome.reason
    assert machine.state == UNCONFIGURED  # on_error succeeded
    assert calls == ["configure", "activate", "error"]
    assert [step[0] for step in outcome.steps] == [ACTIVATE, 32, 60]

    machine, _ = machine_with(configure=ERROR, error=FAILURE)
    machine.request(CONFIGURE)
    assert machine.state == FINALIZED


def test_a_callback_returning_garbage_is_an_error():
    machine, _ = machine_with(configure=None)
    outcome = machine.request(CONFIGURE)
    assert outcome.result == ERROR and "returned None" in outcome.reason


@pytest.mark.ros
def test_ids_labels_and_graph_equal_rcl(ros_context):
    """The constants are lifecycle_msgs', the graph is rcl_lifecycle's default graph."""
    from lifecycle_msgs.msg import State, Transition
    from rclpy.lifecycle import LifecycleNode

    assert (lifecycle.UNCONFIGURED, lifecycle.INACTIVE, lifecycle.ACTIVE, lifecycle.FINALIZED) \
        == (State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE,
            State.PRIMARY_STATE_ACTIVE, State.PRIMARY_STATE_FINALIZED)
    assert lifecycle.ERRORPROCESSING == State.TRANSITION_STATE_ERRORPROCESSING
    assert (CONFIGURE, CLEANUP, ACTIVATE, DEACTIVATE, lifecycle.ACTIVE_SHUTDOWN) == (
        Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_CLEANUP,
        Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_DEACTIVATE,
        Transition.TRANSITION_ACTIVE_SHUTDOWN)
    node = LifecycleNode("graph_probe", context=ros_context,
                         enable_communication_interface=False)
    try:
        # rclpy exposes the rcl graph only through its state-machine handle; reading it in a
        # test as the reference is fine (the product never touches it).
        rcl_graph = tuple((t[0], t[1], t[2], t[4]) for t in node._state_machine.transition_graph)
        rcl_states = dict(node._state_machine.available_states)
    finally:
        node.destroy_node()
    assert LifecycleStateMachine({}).transition_graph() == rcl_graph
    assert rcl_states == lifecycle.STATE_LABELS
