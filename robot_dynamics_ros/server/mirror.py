"""A second :class:`DynamicsServer` that serves what a first one serves (the FD worker's).

The forward-dynamics worker process (``ros/fd_worker.py``) answers batch requests with a server
of its own. The node's server stays the authority: after every change it sends a
:class:`ServingState` (its parameter values, the URDF of the model it serves, whether it is
active), and :class:`ServerMirror` brings its server to the same state through the public API
only. The URDF text is the model source on the mirror's side (the parameters that name a model
are cleared there), so the mirror never reads a file or a package again and gets exactly the
model the node serves, whether it came from ``robot``, ``urdf_path``, ``robot_description`` or
the topic. On the mirror's side it is the ``robot_description`` parameter, so that new settings
and a new model are applied as one change, as on the node: a parameter set that swaps the robot
and sets its per-joint arrays (``robot: ur5`` with six ``torque_offsets``) is valid only as a
whole. (Applied one after the other, each half was refused against the other half's old
state, and the worker kept serving the old robot for good: found by a hostile review.) Models
are built, then swapped (the server's own rule), on both sides.

Example::

    >>> from robot_dynamics_ros.core.example_models import planar_2r_urdf
    >>> main = DynamicsServer(settings_from_values({"robot_description": planar_2r_urdf()}))
    >>> main.load_initial(0.0)
    True
    >>> mirror = ServerMirror(serving_state(main, {"robot_description": planar_2r_urdf()}))
    >>> mirror.server.serving.joint_names == main.serving.joint_names
    True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import time

from robot_dynamics_ros.server.dynamics_server import DynamicsServer
from robot_dynamics_ros.server.settings import settings_from_values

#: The parameters that name a model: on the mirror's side the served URDF text replaces them.
MODEL_NAMING = ("robot", "urdf_path", "robot_description")


def _no_log(level: str, text: str) -> None:
    """Drop a log line (the default sink)."""


@dataclass(frozen=True)
class ServingState:
    """What a server serves: enough for a mirror to serve the same (sent over a pipe).

    ``values``: every parameter's value (name → Python value); ``urdf``: the URDF text of the
    model being served (None: no model); ``active``: the lifecycle gate.
    """

    values: dict
    urdf: str | None
    active: bool


def serving_state(server: DynamicsServer, values: dict) -> ServingState:
    """The :class:`ServingState` of ``server`` whose parameters have ``values``."""
    serving = server.serving
    return ServingState(dict(values), None if serving is None else serving.loaded.urdf_xml,
                        server.active)


def _mirrored_values(values: dict, urdf: str | None) -> dict:
    """The node's parameter values with the served URDF as the one model source."""
    return {**values, **dict.fromkeys(MODEL_NAMING, ""), "robot_description": urdf or ""}


class ServerMirror:
    """A :class:`DynamicsServer` kept in the :class:`ServingState` it is given.

    :param state: the first state (the server is built from it).
    :param log: ``log(level, text)`` sink of the mirror's server.
    """

    def __init__(self, state: ServingState, log: Callable[[str, str], None] = _no_log,
                 now: float | None = None):
        now = time.monotonic() if now is None else now
        self._values = _mirrored_values(state.values, None)
        self.server = DynamicsServer(settings_from_values(self._values), log, False, now)
        self.apply(state, now)

    def apply(self, state: ServingState, now: float | None = None) -> str | None:
        """Bring the server to ``state``; None, or why it was refused.

        Settings and model in one change (a new URDF is built with the new settings and
        swapped in; no URDF drops the model), then the gate. A refused change leaves the
        mirror as it was, and the next state tries the whole of it again.
        """
        now = time.monotonic() if now is None else now
        server, reason = self.server, None
        if state.urdf is None and server.serving is not None:
            server.release()
        values = _mirrored_values(state.values, state.urdf)
        changed = {name for name in values.keys() | self._values.keys()
                   if values.get(name) != self._values.get(name)}
        if state.urdf is not None and server.serving is None:
            changed.add("robot_description")  # no model yet (a refusal before): build it
        if changed:
            reason = server.apply(settings_from_values(values), changed, now)
            if reason is None:
                self._values = values
        if state.active and not server.active:
            server.activate(now)
        elif not state.active and server.active:
            server.deactivate()
        return reason
