"""The ROS 2 managed-node (lifecycle) state machine, without rclpy.

The states, transitions, ids and labels are those of the ROS 2 managed-node design and of
``rcl_lifecycle``'s default state machine (``lifecycle_msgs/State`` and
``lifecycle_msgs/Transition`` constants; ``test/test_lifecycle_machine.py`` checks them against
the messages and against rclpy's own graph). The node layer serves the five lifecycle
services from it.

Why not rclpy's ``LifecycleNode``: its ``~/change_state`` service raises ``RCLError`` out of
the executor for a transition that is not valid in the current state (e.g. ``activate`` while
``unconfigured``), which ends the process; any peer on the graph can send that. Here every
request is answered: an invalid one with ``success=false`` and a logged reason.

Transition callbacks return :data:`SUCCESS`, :data:`FAILURE` or :data:`ERROR`; an exception
in a callback counts as ERROR (with its text as the reason), like a crashing ``on_configure``
in rclcpp. ERROR goes through ``errorprocessing`` and the ``on_error`` callback: SUCCESS →
``unconfigured``, anything else → ``finalized``.

>>> machine = LifecycleStateMachine({"configure": lambda: SUCCESS})
>>> machine.state_label
'unconfigured'
>>> machine.request(ACTIVATE).accepted            # not valid while unconfigured: refused
False
>>> machine.request(CONFIGURE).accepted, machine.state_label
(True, 'inactive')
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from robot_dynamics_ros.server.settings import ParamSpec, T

#: The lifecycle node's own parameter (the plain node says it is not one of its own).
ACTIVATION_RAMP = ParamSpec(
    "activation_ramp", 1.0, T.DOUBLE,
    "After activate, torque outputs ramp linearly from 0 to full over this time, s "
    "(0 = full at once).", float_range=(0.0, 60.0))

#: Primary and transition states (lifecycle_msgs/State ids).
UNKNOWN, UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 0, 1, 2, 3, 4
CONFIGURING, CLEANINGUP, SHUTTINGDOWN, ACTIVATING, DEACTIVATING, ERRORPROCESSING = range(10, 16)

STATE_LABELS = {
    UNKNOWN: "unknown", UNCONFIGURED: "unconfigured", INACTIVE: "inactive", ACTIVE: "active",
    FINALIZED: "finalized", CONFIGURING: "configuring", CLEANINGUP: "cleaningup",
    SHUTTINGDOWN: "shuttingdown", ACTIVATING: "activating", DEACTIVATING: "deactivating",
    ERRORPROCESSING: "errorprocessing",
}

#: Requestable transitions (lifecycle_msgs/Transition ids).
CONFIGURE, CLEANUP, ACTIVATE, DEACTIVATE = 1, 2, 3, 4
UNCONFIGURED_SHUTDOWN, INACTIVE_SHUTDOWN, ACTIVE_SHUTDOWN = 5, 6, 7

#: Callback results.
SUCCESS, FAILURE, ERROR = "success", "failure", "error"


@dataclass(frozen=True)
class Transition:
    """One requestable transition and where each callback result leads.

    ``callback`` names the transition callback (``configure``, ``cleanup``, ``activate``,
    ``deactivate``, ``shutdown``); the result ids are the ``lifecycle_msgs/Transition``
    ``TRANSITION_ON_*`` ids of rcl's graph.
    """

    id: int
    label: str
    start: int
    intermediate: int
    callback: str
    on_success: int
    on_failure: int


#: The default graph; the result transition ids are ``10 * id`` (+1 failure, +2 error),
#: shutdown's are 50/51/52. ERROR always leads to ``errorprocessing``.
TRANSITIONS: tuple[Transition, ...] = (
    Transition(CONFIGURE, "configure", UNCONFIGURED, CONFIGURING, "configure",
               INACTIVE, UNCONFIGURED),
    Transition(CLEANUP, "cleanup", INACTIVE, CLEANINGUP, "cleanup", UNCONFIGURED, INACTIVE),
    Transition(ACTIVATE, "activate", INACTIVE, ACTIVATING, "activate", ACTIVE, INACTIVE),
    Transition(DEACTIVATE, "deactivate", ACTIVE, DEACTIVATING, "deactivate", INACTIVE, ACTIVE),
    Transition(UNCONFIGURED_SHUTDOWN, "shutdown", UNCONFIGURED, SHUTTINGDOWN, "shutdown",
               FINALIZED, FINALIZED),
    Transition(INACTIVE_SHUTDOWN, "shutdown", INACTIVE, SHUTTINGDOWN, "shutdown",
               FINALIZED, FINALIZED),
    Transition(ACTIVE_SHUTDOWN, "shutdown", ACTIVE, SHUTTINGDOWN, "shutdown",
               FINALIZED, FINALIZED),
)

#: Result transitions of the graph, (id, label, start, goal), as ``get_transition_graph``
#: lists them after each requestable transition.
_RESULT_IDS = {CONFIGURE: 10, CLEANUP: 20, ACTIVATE: 30, DEACTIVATE: 40}


def result_transitions(transition: Transition) -> tuple[tuple[int, str, int, int], ...]:
    """The three result transitions that leave ``transition``'s intermediate state."""
    base = _RESULT_IDS.get(transition.id, 50)
    return (
        (base, "transition_success", transition.intermediate, transition.on_success),
        (base + 1, "transition_failure", transition.intermediate, transition.on_failure),
        (base + 2, "transition_error", transition.intermediate, ERRORPROCESSING),
    )


#: errorprocessing's own results (on_error: success → unconfigured, else finalized).
ERROR_RESULTS = (
    (60, "transition_success", ERRORPROCESSING, UNCONFIGURED),
    (61, "transition_failure", ERRORPROCESSING, FINALIZED),
    (62, "transition_error", ERRORPROCESSING, FINALIZED),
)


@dataclass(frozen=True)
class TransitionOutcome:
    """What a transition request did.

    ``accepted`` False: refused before any callback ran (unknown id or label, or not valid in
    the current state); the state is unchanged. Otherwise ``result`` is the callback's result
    (SUCCESS, FAILURE or ERROR) and ``success`` is True only for SUCCESS (the ChangeState
    response). ``reason`` says why in words; ``steps`` lists the (transition id, label, start
    state, goal state) the machine went through, for ``~/transition_event``.
    """

    accepted: bool
    success: bool
    result: str = ""
    reason: str = ""
    steps: tuple[tuple[int, str, int, int], ...] = ()


class LifecycleStateMachine:
    """The managed-node state machine driving user callbacks.

    :param callbacks: transition callback name (``configure``, ``cleanup``, ``activate``,
        ``deactivate``, ``shutdown``, ``error``) → callable returning SUCCESS, FAILURE or
        ERROR. A missing callback counts as SUCCESS (rclpy's default).
    """

    def __init__(self, callbacks: dict[str, Callable[[], str]]):
        self._callbacks = dict(callbacks)
        self._state = UNCONFIGURED

    @property
    def state(self) -> int:
        """The current state id (lifecycle_msgs/State)."""
        return self._state

    @property
    def state_label(self) -> str:
        """The current state's label, e.g. ``'inactive'``."""
        return STATE_LABELS[self._state]

    def available_transitions(self) -> tuple[Transition, ...]:
        """The transitions that can be requested in the current state."""
        return tuple(t for t in TRANSITIONS if t.start == self._state)

    def find(self, transition_id: int, label: str = "") -> Transition | str:
        """The transition a ChangeState request asks for, or the reason it is not valid.

        A non-empty ``label`` wins over the id (as in rclpy); ``shutdown`` names the shutdown
        transition of the current state.
        """
        available = self.available_transitions()
        if label:
            matches = [t for t in available if t.label == label]
        else:
            matches = [t for t in available if t.id == transition_id]
        if matches:
            return matches[0]
        asked = f"label {label!r}" if label else f"id {transition_id}"
        known = ", ".join(f"{t.label} ({t.id})" for t in available) or "none"
        return (f"transition {asked} is not valid in state {self.state_label!r}; "
                f"available: {known}")

    def _run(self, name: str) -> tuple[str, str]:
        callback = self._callbacks.get(name)
        if callback is None:
            return SUCCESS, ""
        try:
            result = callback()
        except Exception as error:  # noqa: BLE001 - a failing callback is an ERROR result
            return ERROR, f"on_{name} raised {type(error).__name__}: {error}"
        if result not in (SUCCESS, FAILURE, ERROR):
            return ERROR, f"on_{name} returned {result!r}"
        return result, ""

    def request(self, transition_id: int, label: str = "") -> TransitionOutcome:
        """Run one requested transition (its callback, and on_error after an ERROR)."""
        transition = self.find(transition_id, label)
        if isinstance(transition, str):
            return TransitionOutcome(False, False, reason=transition)
        steps = [(transition.id, transition.label, self._state, transition.intermediate)]
        self._state = transition.intermediate
        result, reason = self._run(transition.callback)
        success_step, failure_step, error_step = result_transitions(transition)
        step = {SUCCESS: success_step, FAILURE: failure_step, ERROR: error_step}[result]
        steps.append(step)
        self._state = step[3]
        if result == ERROR:
            error_result, error_reason = self._run("error")
            error_step = ERROR_RESULTS[0] if error_result == SUCCESS else ERROR_RESULTS[
                1 if error_result == FAILURE else 2]
            steps.append(error_step)
            self._state = error_step[3]
            reason = "; ".join(r for r in (reason, error_reason) if r)
        return TransitionOutcome(True, result == SUCCESS, result, reason, tuple(steps))

    def transition_graph(self) -> tuple[tuple[int, str, int, int], ...]:
        """Every transition of the graph as (id, label, start, goal), rcl's order."""
        graph = []
        for transition in TRANSITIONS:
            graph.append((transition.id, transition.label, transition.start,
                          transition.intermediate))
            if transition.id < UNCONFIGURED_SHUTDOWN or transition.id == ACTIVE_SHUTDOWN:
                graph.extend(result_transitions(transition))
        graph.extend(ERROR_RESULTS)
        return tuple(graph)
