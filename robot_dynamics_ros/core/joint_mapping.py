"""Map joint-space vectors between the user's joint order and Pinocchio's (q, v) coordinates.

Users speak one scalar per independent joint (an angle in rad for revolute and continuous
joints, a displacement in m for prismatic joints), ordered like ``JointLayout.joint_names``.
Pinocchio speaks ``q ∈ R^nq`` (a continuous joint is ``(cos θ, sin θ)``, nq = 2, nv = 1) and
``v ∈ R^nv``. Mimic followers get ``θ_f = multiplier·θ_leader + offset``; generalised forces of
the followers are folded back onto their leaders through the transposed coupling (virtual work).

Everything here precomputes index arrays once so the per-message path is a handful of numpy
fancy-indexing operations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from operator import itemgetter

import numpy as np

from robot_dynamics_ros.core.model_loading import LoadedModel


def tuple_getter(indices: Sequence[int]) -> Callable[[Sequence], tuple]:
    """``pick(values)``: the items of ``values`` at ``indices``, as a tuple (one C call).

    ``operator.itemgetter`` without its one exception: of a single index it returns the item
    itself, this a 1-tuple. For the 1 kHz path, where one ``itemgetter`` call costs far less
    cold than a numpy ``take``.

    :raises ValueError: ``indices`` is empty.

    Example::

        >>> tuple_getter([2, 0])((10.0, 20.0, 30.0))
        (30.0, 10.0)
        >>> tuple_getter([1])((10.0, 20.0))
        (20.0,)
    """
    indices = list(indices)
    if not indices:
        raise ValueError("tuple_getter needs at least one index")
    if len(indices) == 1:
        only = indices[0]
        return lambda values: (values[only],)
    return itemgetter(*indices)


class JointLayout:
    """Index maps between independent joint vectors (length ``dof``) and Pinocchio q/v.

    :param loaded: the loaded model (mimic and locked joints already resolved).

    Example: Kinova (3 continuous joints) has ``dof == nv == 6`` and ``nq == 9``;
    ``configuration(zeros)`` puts ``(1, 0)`` in each continuous joint's q slots.
    """

    def __init__(self, loaded: LoadedModel):
        model = loaded.model
        self.nq = model.nq
        self.nv = model.nv
        self.joint_names: tuple[str, ...] = loaded.independent_joint_names
        self.dof = len(self.joint_names)
        self.index_of: dict[str, int] = {name: i for i, name in enumerate(self.joint_names)}
        mimic_by_name = {mimic.name: mimic for mimic in loaded.mimic_joints}

        # For every Pinocchio velocity index: which independent joint drives it, and how.
        self.source_index = np.zeros(self.nv, dtype=np.intp)
        self.multiplier = np.ones(self.nv)
        self.offset = np.zeros(self.nv)
        simple_q, simple_v, cos_q, cont_v = [], [], [], []
        #: Pinocchio velocity index of every independent joint.
        self.independent_v_index = np.zeros(self.dof, dtype=np.intp)
        for joint_id in range(1, model.njoints):
            joint = model.joints[joint_id]
            name = model.names[joint_id]
            mimic = mimic_by_name.get(name)
            if mimic is None:
                self.source_index[joint.idx_v] = self.index_of[name]
                self.independent_v_index[self.index_of[name]] = joint.idx_v
            else:
                self.source_index[joint.idx_v] = self.index_of[mimic.leader]
                self.multiplier[joint.idx_v] = mimic.multiplier
                self.offset[joint.idx_v] = mimic.offset
            if joint.nq == 2:
                cos_q.append(joint.idx_q)
                cont_v.append(joint.idx_v)
            else:
                simple_q.append(joint.idx_q)
                simple_v.append(joint.idx_v)
        self.has_mimic = bool(mimic_by_name)
        self.is_identity = not self.has_mimic and np.array_equal(
            self.source_index, np.arange(self.nv)
        )
        self._simple_q = np.array(simple_q, dtype=np.intp)
        self._simple_v = np.array(simple_v, dtype=np.intp)
        self._cos_q = np.array(cos_q, dtype=np.intp)
        self._sin_q = self._cos_q + 1
        self._cont_v = np.array(cont_v, dtype=np.intp)
        self.has_continuous = bool(cont_v)
        #: Coupling matrix G (nv × dof): v = G·v_independent.
        self.coupling = np.zeros((self.nv, self.dof))
        self.coupling[np.arange(self.nv), self.source_index] = self.multiplier
        self._coupling_transposed = np.ascontiguousarray(self.coupling.T)
        #: Every follower copies its leader (multiplier 1, offset 0, e.g. the Panda's fingers):
        #: the mapping is a pure gather, the projection a pure scatter-add.
        self._unit_coupling = bool((self.multiplier == 1.0).all() and not self.offset.any())
        continuous = set()
        for joint_id in range(1, model.njoints):
            if model.joints[joint_id].nq == 2:
                continuous.add(model.names[joint_id])
        #: Boolean mask over ``joint_names``: True for continuous joints.
        self.continuous_mask = np.array([name in continuous for name in self.joint_names])

    def full_angles(self, positions: np.ndarray) -> np.ndarray:
        """Joint coordinates of every Pinocchio joint (last axis nv) from independent positions.

        Works on one state (dof,) and on a batch (N, dof) alike.
        """
        if self.is_identity:
            return np.asarray(positions, dtype=float)
        if self._unit_coupling:
            return positions[..., self.source_index]
        return positions[..., self.source_index] * self.multiplier + self.offset

    def full_velocities(self, velocities: np.ndarray) -> np.ndarray:
        """Pinocchio v (last axis nv) from independent velocities (also accelerations, batches)."""
        if self.is_identity:
            return np.asarray(velocities, dtype=float)
        if self._unit_coupling:
            return velocities[..., self.source_index]
        return velocities[..., self.source_index] * self.multiplier

    def configuration(self, positions: np.ndarray) -> np.ndarray:
        """Pinocchio q (length nq) from independent positions (rad / m)."""
        angles = self.full_angles(positions)
        if not self.has_continuous and self.nq == self.nv:
            # a gather already made a new array; only the identity view needs a copy
            return np.array(angles, dtype=float) if self.is_identity else angles
        q = np.empty(self.nq)
        q[self._simple_q] = angles[self._simple_v]
        continuous_angles = angles[self._cont_v]
        q[self._cos_q] = np.cos(continuous_angles)
        q[self._sin_q] = np.sin(continuous_angles)
        return q

    def configurations(self, positions: np.ndarray) -> np.ndarray:
        """Batch version of :meth:`configuration`: (N, dof) → (nq, N), Fortran-friendly."""
        positions = np.asarray(positions, dtype=float)
        angles = self.full_angles(positions)
        q = np.empty((self.nq, positions.shape[0]))
        q[self._simple_q] = angles[:, self._simple_v].T
        if self.has_continuous:
            continuous_angles = angles[:, self._cont_v].T
            q[self._cos_q] = np.cos(continuous_angles)
            q[self._sin_q] = np.sin(continuous_angles)
        return q

    def positions_from_configuration(self, q: np.ndarray) -> np.ndarray:
        """Independent positions from a Pinocchio q (continuous joints via atan2)."""
        angles = np.empty(self.nv)
        angles[self._simple_v] = q[self._simple_q]
        angles[self._cont_v] = np.arctan2(q[self._sin_q], q[self._cos_q])
        if self.is_identity:
            return angles
        return angles[self.independent_v_index]

    def project_forces(self, full_forces: np.ndarray) -> np.ndarray:
        """Independent generalised forces Gᵀ·τ (N·m / N) from Pinocchio-space forces.

        ``full_forces``: an nv vector, or an nv × k matrix (k columns at once, e.g. a
        regressor's: each column folded like a vector). The result has ``dof`` rows.
        """
        if self.is_identity:
            return full_forces
        if self._unit_coupling and full_forces.ndim == 1:  # bincount takes vectors only
            return np.bincount(self.source_index, weights=full_forces, minlength=self.dof)
        return self._coupling_transposed @ full_forces
