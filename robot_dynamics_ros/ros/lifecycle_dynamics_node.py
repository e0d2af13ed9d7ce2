"""``lifecycle_dynamics_node``: the dynamics node ``robot_dynamics`` as a managed (lifecycle) node.

Same topics and parameters as :mod:`robot_dynamics_ros.ros.dynamics_node`, plus ``activation_ramp``
and the standard lifecycle services (``~/change_state``, ``~/get_state``, ...), so it can be
brought up by a lifecycle manager next to ros2_control:

``unconfigured`` → **configure**
    loads and checks the model the parameters name (or, with no model parameter, the latest
    URDF received on ``robot_description``). Failure (unknown robot, bad URDF, parameters that
    do not fit the model) → the transition fails with the reason logged and the node stays
    ``unconfigured``; fix the parameters and configure again. While unconfigured, parameter
    changes are validated and stored but load nothing.
``inactive`` → **activate**
    starts the torque outputs with a linear ramp-in: every torque output is multiplied by
    ``min(1, (t - t_activate) / activation_ramp)``, so an effort controller that was holding
    zero sees no torque step.
``active`` → **deactivate**
    stops every torque output (``~/gravity``, ``~/inverse_dynamics``, ``~/*/command``; the
    forward-dynamics service and ``~/trajectory_with_effort`` keep answering). What a downstream
    ``effort_controllers/JointGroupEffortController`` then does: it has no command timeout, so
    it keeps writing the **last command it received** (the last ``g(q)``) for as long as it is
    itself active; only deactivating that controller writes 0. Deactivate or switch the
    controller first if the arm must not keep that torque.
**cleanup** / **shutdown**
    release the model and every stored input (joint state, reference, tip wrench). After
    shutdown (state ``finalized``) the process exits by itself.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import String

from robot_dynamics_ros.ros.dynamics_node import NODE_NAME, DynamicsNode, declare_from_spec
from robot_dynamics_ros.ros.spinning import main_with_executor
from robot_dynamics_ros.server.parameters import ParamSpec, T

ACTIVATION_RAMP = ParamSpec(
    "activation_ramp", 1.0, T.DOUBLE,
    "After activate, torque outputs ramp linearly from 0 to full over this time, s "
    "(0 = full at once).", float_range=(0.0, 60.0))

#: Time the process keeps spinning after shutdown so the ChangeState response goes out, s.
_FINAL_SPIN = 0.5


class LifecycleDynamicsNode(DynamicsNode, LifecycleNode):
    """:class:`DynamicsNode` under the lifecycle state machine (see the module docstring).

    MRO: ``DynamicsNode.__init__`` calls ``super().__init__(node_name, **kwargs)``, which is
    ``LifecycleNode.__init__``: it builds the plain ``Node`` and then the lifecycle state machine
    and services, before DynamicsNode declares its parameters and topics.
    """

    load_model_at_start = False

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        # Set first: the parameter callbacks installed by DynamicsNode.__init__ read them.
        self._configured = False
        self._finalized = False
        self._activated_at: float | None = None
        self._activation_ramp = 0.0
        self._description: str | None = None  # latest robot_description received
        super().__init__(node_name, **kwargs)
        self._outputs_enabled = False
        declare_from_spec(self, ACTIVATION_RAMP)

    # ------------------------------------------------------------------ lifecycle transitions
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load and check the model; FAILURE (stay unconfigured) with the reason logged."""
        if self._settings.has_model_source:
            loaded = self.load_initial_model()
        elif self._description is not None:
            DynamicsNode.robot_description_callback(self, String(data=self._description))
            loaded = self._serving is not None
        else:
            self._model_error = "no model parameter set and no robot_description received"
            self._logger.error(f"configure failed: {self._model_error}")
            loaded = False
        if not loaded:
            self._release()
            return TransitionCallbackReturn.FAILURE
        self._configured = True
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start the torque outputs, ramped in over ``activation_ramp``."""
        self._activation_ramp = float(self.get_parameter(ACTIVATION_RAMP.name).value)
        self._activated_at = time.monotonic()
        self._outputs_enabled = True
        self._logger.info(f"active: torque outputs ramp in over {self._activation_ramp} s")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the torque outputs (a JointGroupEffortController then holds its last command)."""
        self._outputs_enabled = False
        self._activated_at = None
        self._logger.info("inactive: torque outputs stopped")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release the model and the stored inputs."""
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything; :func:`main` exits once the node is finalized."""
        self._release()
        self._finalized = True
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Recover to unconfigured with nothing loaded."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        self._outputs_enabled = False
        self._configured = False
        self._activated_at = None
        self._serving = None
        self._pending = None
        self._reference = None
        self._tip_wrench = None
        self._last_joint_state_time = None
        self._stale = False

    @property
    def finalized(self) -> bool:
        """True after the shutdown transition."""
        return self._finalized

    # ------------------------------------------------------------------ DynamicsNode hooks
    def output_gain(self, now: float) -> float:
        """Linear ramp 0 → 1 over ``activation_ramp`` s from the activation time ``now`` (s)."""
        if self._activated_at is None:
            return 0.0
        if self._activation_ramp <= 0.0:
            return 1.0
        return min(1.0, max(0.0, (now - self._activated_at) / self._activation_ramp))

    def apply_parameters_callback(self, parameters) -> None:
        """Apply accepted parameters; while unconfigured store them without loading a model."""
        if not self._configured and self._pending is not None:
            self._pending = (self._pending[0], None)
        for parameter in parameters:  # applies to a ramp in progress too
            if parameter.name == ACTIVATION_RAMP.name:
                self._activation_ramp = float(parameter.value)
        super().apply_parameters_callback(parameters)

    def robot_description_callback(self, message: String) -> None:
        """Keep the URDF for configure while unconfigured; afterwards replace the model.

        The latest URDF is kept in every state, so a cleanup + configure uses the newest one.
        """
        self._description = message.data
        if not self._configured:
            return
        super().robot_description_callback(message)

    def stale_check_callback(self) -> None:
        """Stale handling only while active (an inactive node publishes nothing, not even 0)."""
        if self._outputs_enabled:
            super().stale_check_callback()

    def diagnostics_status(self) -> DiagnosticStatus:
        """The dynamics node's status plus the lifecycle state."""
        status = super().diagnostics_status()
        label = self._state_machine.current_state[1]
        if label != "active" and status.level == DiagnosticStatus.OK:
            status.message = f"{label}: torque outputs off"
        status.values.append(KeyValue(key="lifecycle_state", value=label))
        return status


def main(args: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM or the shutdown transition (``lifecycle_dynamics_node``)."""
    return main_with_executor(LifecycleDynamicsNode, "lifecycle_dynamics_node", args,
                              default="single", done=lambda node: node.finalized,
                              linger=_FINAL_SPIN)


if __name__ == "__main__":
    sys.exit(main())
