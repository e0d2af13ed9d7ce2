"""``lifecycle_dynamics_node``: the dynamics node ``robot_dynamics`` as a managed (lifecycle) node.

Same topics and parameters as :mod:`robot_dynamics_ros.ros.dynamics_node` (the same
:class:`~robot_dynamics_ros.ros.dynamics_node.DynamicsTransport` and serving core, created on
an rclpy ``LifecycleNode``), plus ``activation_ramp`` and the standard lifecycle services
(``~/change_state``, ``~/get_state``, ...), so it can be brought up by a lifecycle manager next
to ros2_control:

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
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from robot_dynamics_ros.ros.dynamics_node import NODE_NAME, DynamicsFacade, DynamicsTransport
from robot_dynamics_ros.ros.spinning import main_with_executor
from robot_dynamics_ros.server.settings import ParamSpec, T

ACTIVATION_RAMP = ParamSpec(
    "activation_ramp", 1.0, T.DOUBLE,
    "After activate, torque outputs ramp linearly from 0 to full over this time, s "
    "(0 = full at once).", float_range=(0.0, 60.0))

#: Time the process keeps spinning after shutdown so the ChangeState response goes out, s.
_FINAL_SPIN = 0.5


class LifecycleDynamicsNode(DynamicsFacade, LifecycleNode):
    """An rclpy ``LifecycleNode`` carrying a :class:`DynamicsTransport` (module docstring).

    The lifecycle state is tracked here from the transitions that succeeded (rclpy has no
    public accessor for it).
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        # see DynamicsNode: the user-named parameters are read from the declared overrides
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(node_name, **kwargs)
        self._finalized = False
        self._state_label = "unconfigured"
        self.transport = DynamicsTransport(self, active=False, configured=False,
                                           extra_specs=(ACTIVATION_RAMP,))
        self._server = self.transport.server
        self.transport.on_parameters_applied = self._parameters_applied
        self.transport.decorate_status = self._decorate_status

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load and check the model; FAILURE (stay unconfigured) with the reason logged."""
        server, now = self._server, time.monotonic()
        server.loading = True
        if server.settings.has_model_source:
            server.load_initial(now)
        elif server.description is not None:
            server.set_robot_description(server.description, now)
        else:
            server.model_error = "no model parameter set and no robot_description received"
            self.get_logger().error(f"configure failed: {server.model_error}")
        if server.serving is None:
            self._release()
            return TransitionCallbackReturn.FAILURE
        return self._entered("inactive", super().on_configure(state))

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start the torque outputs, ramped in over ``activation_ramp``."""
        ramp = float(self.get_parameter(ACTIVATION_RAMP.name).value)
        self._server.activate(time.monotonic(), ramp)
        self.get_logger().info(f"active: torque outputs ramp in over {ramp} s")
        return self._entered("active", super().on_activate(state))

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the torque outputs (a JointGroupEffortController then holds its last command)."""
        self._server.deactivate()
        self.get_logger().info("inactive: torque outputs stopped")
        return self._entered("inactive", super().on_deactivate(state))

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release the model and the stored inputs."""
        self._release()
        return self._entered("unconfigured", super().on_cleanup(state))

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything; :func:`main` exits once the node is finalized."""
        self._release()
        self._finalized = True
        return self._entered("finalized", super().on_shutdown(state))

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Recover to unconfigured with nothing loaded."""
        self._release()
        return self._entered("unconfigured", TransitionCallbackReturn.SUCCESS)

    def _entered(self, label: str, result: TransitionCallbackReturn) -> TransitionCallbackReturn:
        if result == TransitionCallbackReturn.SUCCESS:
            self._state_label = label
        return result

    def _release(self) -> None:
        self._server.release()
        self._server.loading = False

    @property
    def finalized(self) -> bool:
        """True after the shutdown transition."""
        return self._finalized

    def _parameters_applied(self, parameters) -> None:
        for parameter in parameters:  # applies to a ramp in progress too
            if parameter.name == ACTIVATION_RAMP.name:
                self._server.set_ramp(float(parameter.value))

    def _decorate_status(self, status: DiagnosticStatus) -> None:
        label = self._state_label
        if label != "active" and status.level == DiagnosticStatus.OK:
            status.message = f"{label}: torque outputs off"
        status.values.append(KeyValue(key="lifecycle_state", value=label))


def main(args: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM or the shutdown transition (``lifecycle_dynamics_node``)."""
    return main_with_executor(LifecycleDynamicsNode, "lifecycle_dynamics_node", args,
                              default="single", done=lambda node: node.finalized,
                              linger=_FINAL_SPIN)


if __name__ == "__main__":
    sys.exit(main())
