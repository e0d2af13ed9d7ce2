"""``lifecycle_dynamics_node``: the dynamics node ``robot_dynamics`` as a managed (lifecycle) node.

Same topics and parameters as :mod:`robot_dynamics_ros.ros.dynamics_node` (the same
:class:`~robot_dynamics_ros.ros.dynamics_node.DynamicsTransport` and serving core), plus
``activation_ramp`` and the standard lifecycle interface (services ``~/change_state``,
``~/get_state``, ``~/get_available_states``, ``~/get_available_transitions``,
``~/get_transition_graph`` and the topic ``~/transition_event``, lifecycle_msgs types), so it
can be brought up by a lifecycle manager (``ros2 lifecycle``, nav2's lifecycle manager) next to
ros2_control. The state machine is :mod:`robot_dynamics_ros.server.lifecycle` (rcl's graph),
served on a plain node: a request that is not valid in the current state (e.g. ``activate``
while ``unconfigured``) is answered ``success=false`` with the reason logged, where rclpy's
``LifecycleNode`` raises out of the executor and ends the process.

``unconfigured`` → **configure**
    loads and checks the model the parameters name (or, with no model parameter, the latest
    URDF received on ``robot_description``). Failure (unknown robot, bad URDF, parameters that
    do not fit the model) → the transition fails with the reason logged and the node stays
    ``unconfigured``; fix the parameters and configure again. While unconfigured, parameter
    changes are validated and stored but load nothing.
``inactive`` → **activate**
    starts the torque outputs with a linear ramp-in (the server's output gain): every torque
    output is multiplied by ``min(1, (t - t_activate) / activation_ramp)``, so an effort
    controller that was holding zero sees no torque step.
``active`` → **deactivate**
    stops every output (the server's gate; forward-dynamics requests are answered "not
    active"). A downstream ``effort_controllers/JointGroupEffortController`` has no command
    timeout: it keeps writing the **last command it received** (the last ``g(q)``) for as long
    as it is itself active; only deactivating that controller writes 0. Deactivate or switch
    the controller first if the arm must not keep that torque.
**cleanup** / **shutdown**
    release the model and every stored input (joint state, reference, tip wrench). After
    shutdown (state ``finalized``) the process exits by itself.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.node import Node

from robot_dynamics_ros.ros.dynamics_node import NODE_NAME, DynamicsFacade, DynamicsTransport
from robot_dynamics_ros.ros.lifecycle_interface import LifecycleInterface
from robot_dynamics_ros.ros.parameters import AcceptsUntypedOverrides
from robot_dynamics_ros.ros.spinning import destroyed_on_error, main_with_executor
from robot_dynamics_ros.server import lifecycle
from robot_dynamics_ros.server.lifecycle import (
    ACTIVATION_RAMP,
    FAILURE,
    SUCCESS,
    LifecycleStateMachine,
    TransitionOutcome,
)
from robot_dynamics_ros.server.settings import SettingsError

#: Time the process keeps spinning after shutdown so the ChangeState response goes out, s.
_FINAL_SPIN = 0.5


class LifecycleDynamicsNode(DynamicsFacade, AcceptsUntypedOverrides, Node):
    """A node carrying a :class:`DynamicsTransport` behind the managed-node interface.

    The transitions drive the transport's server: configure loads the model, activate opens
    the gate with the ramp, deactivate closes it, cleanup/shutdown release everything.
    ``trigger_configure()`` ... ``trigger_shutdown()`` run a transition from code (as rclpy's
    ``LifecycleNode`` methods of the same names) and return its
    :class:`~robot_dynamics_ros.server.lifecycle.TransitionOutcome`.
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        # see DynamicsNode: the user-named parameters are read from the declared overrides
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(node_name, **kwargs)
        with destroyed_on_error(self):
            self.transport = DynamicsTransport(self, active=False, configured=False,
                                               extra_specs=(ACTIVATION_RAMP,))
        with destroyed_on_error(self, self.transport.close):
            self._server = self.transport.server
            self.transport.on_parameters_applied = self._parameters_applied
            self.transport.decorate_status = self._decorate_status
            self._machine = LifecycleStateMachine({
                label: self._then_tell_the_worker(callback) for label, callback in {
                    "configure": self._on_configure, "activate": self._on_activate,
                    "deactivate": self._on_deactivate, "cleanup": self._release_all,
                    "shutdown": self._release_all, "error": self._release_all}.items()})
            self._interface = LifecycleInterface(self, self._machine)

    def _then_tell_the_worker(self, callback):
        """``callback``, then the new model or gate to the forward-dynamics worker at once.

        And the stale check planned again: planned while inactive, it could come up to
        ``stale_timeout``/2 after an activation that finds the joint_states old already.
        """
        def transition():
            try:
                return callback()
            finally:
                self.transport.state_changed()
                self.transport.plan_stale_check()
        return transition

    # ------------------------------------------------------------------ transitions
    def request_transition(self, transition_id: int, label: str = "") -> TransitionOutcome:
        """Run one transition by id or label, as a ChangeState request would."""
        return self._interface.request(transition_id, label)

    def trigger_configure(self) -> TransitionOutcome:
        """Request ``configure``."""
        return self.request_transition(lifecycle.CONFIGURE)

    def trigger_activate(self) -> TransitionOutcome:
        """Request ``activate``."""
        return self.request_transition(lifecycle.ACTIVATE)

    def trigger_deactivate(self) -> TransitionOutcome:
        """Request ``deactivate``."""
        return self.request_transition(lifecycle.DEACTIVATE)

    def trigger_cleanup(self) -> TransitionOutcome:
        """Request ``cleanup``."""
        return self.request_transition(lifecycle.CLEANUP)

    def trigger_shutdown(self) -> TransitionOutcome:
        """Request the ``shutdown`` of the current state."""
        return self.request_transition(0, "shutdown")

    @property
    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, ...)."""
        return self._machine.state_label

    @property
    def finalized(self) -> bool:
        """True after the shutdown transition (:func:`main` then exits)."""
        return self._machine.state == lifecycle.FINALIZED

    def _on_configure(self) -> str:
        server, now = self._server, time.monotonic()
        server.loading = True
        if server.settings.has_model_source:
            if not server.load_initial(now):
                self.get_logger().error(f"configure failed: {server.model_error}")
        elif server.description is not None:
            server.set_robot_description(server.description, now)
        else:
            server.model_error = "no model parameter set and no robot_description received"
            self.get_logger().error(f"configure failed: {server.model_error}")
        if server.serving is None:
            self._release_all()
            return FAILURE
        return SUCCESS

    def _on_activate(self) -> str:
        ramp = float(self.get_parameter(ACTIVATION_RAMP.name).value)
        self._server.activate(time.monotonic(), ramp)
        self.get_logger().info(f"active: torque outputs ramp in over {ramp} s")
        return SUCCESS

    def _on_deactivate(self) -> str:
        self._server.deactivate()
        self.get_logger().info("inactive: torque outputs stopped")
        return SUCCESS

    def _release_all(self) -> str:
        self._server.release()
        self._server.loading = False
        return SUCCESS

    # ------------------------------------------------------------------ transport hooks
    def _parameters_applied(self, parameters) -> None:
        for parameter in parameters:  # applies to a ramp in progress too
            if parameter.name == ACTIVATION_RAMP.name:
                self._server.set_ramp(float(parameter.value))

    def _decorate_status(self, status: DiagnosticStatus) -> None:
        label = self._machine.state_label
        if label != "active" and status.level == DiagnosticStatus.OK:
            status.message = f"{label}: torque outputs off"
        status.values.append(KeyValue(key="lifecycle_state", value=label))



def main(args: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM or the shutdown transition (``lifecycle_dynamics_node``)."""
    return main_with_executor(LifecycleDynamicsNode, "lifecycle_dynamics_node", args,
                              default="single", done=lambda node: node.finalized,
                              linger=_FINAL_SPIN, setup_errors=(SettingsError,))


if __name__ == "__main__":
    sys.exit(main())
