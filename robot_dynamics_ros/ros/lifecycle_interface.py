"""The ROS 2 managed-node interface of a lifecycle state machine, on any rclpy node.

The machine is :class:`~robot_dynamics_ros.server.lifecycle.LifecycleStateMachine`.

Serves, on any rclpy node, the five lifecycle services (``~/change_state``, ``~/get_state``,
``~/get_available_states``, ``~/get_available_transitions``, ``~/get_transition_graph``) and
publishes ``~/transition_event`` (lifecycle_msgs types, as rclpy's ``LifecycleNode`` and
rclcpp's do), so ``ros2 lifecycle`` and lifecycle managers drive it. Unlike rclpy's
``LifecycleNode``, a request that is not valid in the current state is answered
``success=false`` with the reason logged; no request can end the process.
"""

from __future__ import annotations

from lifecycle_msgs.msg import State, TransitionDescription, TransitionEvent
from lifecycle_msgs.msg import Transition as TransitionMessage
from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
from rclpy.node import Node

from robot_dynamics_ros.server.lifecycle import (
    STATE_LABELS,
    LifecycleStateMachine,
    TransitionOutcome,
)


def _state_message(state_id: int) -> State:
    return State(id=state_id, label=STATE_LABELS[state_id])


def _description(step: tuple[int, str, int, int]) -> TransitionDescription:
    transition_id, label, start, goal = step
    return TransitionDescription(transition=TransitionMessage(id=transition_id, label=label),
                                 start_state=_state_message(start),
                                 goal_state=_state_message(goal))


class LifecycleInterface:
    """The lifecycle services and transition events of ``machine`` on ``node``."""

    def __init__(self, node: Node, machine: LifecycleStateMachine):
        self._node, self._machine = node, machine
        self._transition_event_pub = node.create_publisher(TransitionEvent,
                                                           "~/transition_event", 10)
        for service_type, name, callback in (
                (ChangeState, "~/change_state", self._change_state_callback),
                (GetState, "~/get_state", self._get_state_callback),
                (GetAvailableStates, "~/get_available_states", self._available_states_callback),
                (GetAvailableTransitions, "~/get_available_transitions",
                 self._available_transitions_callback),
                (GetAvailableTransitions, "~/get_transition_graph",
                 self._transition_graph_callback)):
            node.create_service(service_type, name, callback)

    def request(self, transition_id: int, label: str = "") -> TransitionOutcome:
        """Run one transition by id or label; refused (logged) when not valid now."""
        logger, outcome = self._node.get_logger(), self._machine.request(transition_id, label)
        if not outcome.accepted:
            logger.warning(f"lifecycle request refused: {outcome.reason}")
            return outcome
        if outcome.reason:
            logger.error(f"lifecycle transition failed: {outcome.reason}")
        stamp = self._node.get_clock().now().nanoseconds
        for step in outcome.steps:
            description = _description(step)
            self._transition_event_pub.publish(TransitionEvent(
                timestamp=stamp, transition=description.transition,
                start_state=description.start_state, goal_state=description.goal_state))
        logger.info(f"lifecycle state: {self._machine.state_label}")
        return outcome

    def _change_state_callback(self, request, response):
        try:
            transition = request.transition
            response.success = self.request(transition.id, transition.label).success
        except Exception as error:  # noqa: BLE001 - any peer may call this: never end the node
            self._node.get_logger().error(f"change_state: {type(error).__name__}: {error}")
            response.success = False
        return response

    def _get_state_callback(self, request, response):
        response.current_state = _state_message(self._machine.state)
        return response

    def _available_states_callback(self, request, response):
        response.available_states = [_state_message(state) for state in STATE_LABELS]
        return response

    def _available_transitions_callback(self, request, response):
        response.available_transitions = [
            _description((t.id, t.label, t.start, t.intermediate))
            for t in self._machine.available_transitions()]
        return response

    def _transition_graph_callback(self, request, response):
        response.available_transitions = [_description(step)
                                          for step in self._machine.transition_graph()]
        return response
