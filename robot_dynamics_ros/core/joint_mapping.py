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

from dataclasses import dataclass
import math

import numpy as np

from robot_dynamics_ros.core.model_loading import LoadedModel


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
        """Independent generalised forces Gᵀ·τ (N·m / N) from Pinocchio-space forces (nv)."""
        if self.is_identity:
            return full_forces
        if self._unit_coupling:
            return np.bincount(self.source_index, weights=full_forces, minlength=self.dof)
        return self._coupling_transposed @ full_forces


@dataclass
class JointStateUpdate:
    """Outcome of :meth:`JointStateMerger.update`.

    ``accepted`` False means the message was rejected as a whole and ``reason`` (a short
    machine-readable code) and ``detail`` (human text) say why; ``unknown_names`` lists names the
    model does not have (ignored, not an error); ``matched`` counts the model joints merged.
    """

    accepted: bool
    reason: str = ""
    detail: str = ""
    unknown_names: tuple[str, ...] = ()
    #: How many of the message's names are independent joints of the model (0: a message of
    #: another robot only, which says nothing new about this one).
    matched: int = 0


class JointStateMerger:
    """Merge joint_states-style messages (any order, partial) into one full joint state.

    Keeps the last accepted position, velocity and effort of every independent joint. A message
    is validated as a whole before anything is merged, so a bad message never corrupts the state.
    Names of mimic followers and locked joints are accepted and ignored (they are derived).

    :param joint_names: independent joint names, the order of the state vectors.
    :param ignored_names: names that are known but not independent (mimic followers, locked).
    :param max_names: messages with more names are refused without inspecting them.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        ignored_names: tuple[str, ...] = (),
        max_names: int = 4096,
    ):
        self.joint_names = tuple(joint_names)
        self.index_of = {name: i for i, name in enumerate(self.joint_names)}
        self.ignored_names = frozenset(ignored_names)
        self.max_names = max_names
        dof = len(self.joint_names)
        self.positions = np.zeros(dof)
        self.velocities = np.zeros(dof)
        self.efforts = np.zeros(dof)
        self.known = np.zeros(dof, dtype=bool)
        self._complete = False
        #: Newest accepted stamp over all joints (ns): the ordering check of a message that
        #: names every joint, without a numpy reduction.
        self._newest_stamp_ns = 0
        self.efforts_known = np.zeros(dof, dtype=bool)
        self.last_stamp_ns = np.zeros(dof, dtype=np.int64)
        self._index_cache: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, tuple]] = {}

    @property
    def complete(self) -> bool:
        """True once every independent joint has had a position."""
        if not self._complete:  # ``known`` only ever gains joints: once True, stays True
            self._complete = bool(self.known.all())
        return self._complete

    def missing_names(self) -> list[str]:
        """Independent joints that have never had a position."""
        return [name for name, known in zip(self.joint_names, self.known, strict=True)
                if not known]

    def _indices(self, names: tuple[str, ...]):
        cached = self._index_cache.get(names)
        if cached is not None:
            return cached
        message_positions, state_positions, unknown = [], [], []
        for position, name in enumerate(names):
            index = self.index_of.get(name)
            if index is not None:
                message_positions.append(position)
                state_positions.append(index)
            elif name not in self.ignored_names:
                unknown.append(name)
        # Everything that depends only on the names is computed once per name tuple: the index
        # arrays, the unknown and duplicate names, and the (read-only) accepted outcome.
        duplicates = (tuple(sorted({name for name in names if names.count(name) > 1}))
                      if len(set(names)) != len(names) else ())
        dof = len(self.joint_names)
        entry = (
            np.array(message_positions, dtype=np.intp),
            np.array(state_positions, dtype=np.intp),
            tuple(unknown),
            duplicates,
            JointStateUpdate(True, unknown_names=tuple(unknown), matched=len(state_positions)),
            # exactly the model's joints in the model's order: copied without index arrays
            message_positions == list(range(dof)) == state_positions and len(names) == dof,
        )
        if len(self._index_cache) > 64:  # bounded: publishers with ever-changing name sets
            self._index_cache.clear()
        self._index_cache[names] = entry
        return entry

    def update(
        self,
        names,
        positions,
        velocities=(),
        efforts=(),
        stamp_ns: int = 0,
    ) -> JointStateUpdate:
        """Validate and merge one message.

        :param names: joint names (sequence of str).
        :param positions: rad / m, same length as ``names``.
        :param velocities: rad/s / m/s, empty or same length as ``names``.
        :param efforts: N·m / N, empty or same length as ``names``.
        :param stamp_ns: header stamp in ns (0 = unstamped: no ordering check).
        :return: a :class:`JointStateUpdate`; the state is untouched unless ``accepted``.
        """
        count = len(names)
        if count == 0:
            return JointStateUpdate(False, "empty", "message has no joint names")
        if count > self.max_names:
            return JointStateUpdate(
                False, "too_many_names", f"{count} names (more than {self.max_names})"
            )
        for label, values in (("position", positions), ("velocity", velocities),
                              ("effort", efforts)):
            if len(values) not in ((0, count) if label != "position" else (count,)):
                return JointStateUpdate(
                    False,
                    "length_mismatch",
                    f"{len(values)} {label} values for {count} names",
                )
        names = tuple(names)
        message_index, state_index, _, duplicates, accepted, in_order = self._indices(names)
        if duplicates:
            return JointStateUpdate(
                False, "duplicate_names", f"duplicate joint names: {', '.join(duplicates)}"
            )
        has_velocity = len(velocities) == count
        has_effort = len(efforts) == count
        # Finiteness with builtin sum over the message arrays (no numpy call): a finite sum proves
        # every value finite. Only a non-finite sum is examined value by value, and only the
        # model's joints count (a NaN of another robot's joint does not reject the message).
        total = sum(positions) + (sum(velocities) if has_velocity else 0.0)
        if not math.isfinite(total):
            bad = [names[i] for i in message_index.tolist()
                   if not math.isfinite(positions[i])
                   or (has_velocity and not math.isfinite(velocities[i]))]
            if bad:
                return JointStateUpdate(
                    False, "non_finite", f"non-finite position/velocity for {', '.join(bad)}"
                )
        if stamp_ns:
            # A message naming every joint is checked against the newest stamp (a Python int);
            # a partial one against the newest stamp of its own joints.
            newest = (self._newest_stamp_ns if accepted.matched == len(self.joint_names)
                      else int(self.last_stamp_ns[state_index].max(initial=0)))
            if stamp_ns < newest:
                return JointStateUpdate(
                    False,
                    "stamp_backwards",
                    f"stamp {stamp_ns} ns is older than the last accepted {newest} ns for "
                    "these joints",
                )
        if in_order:
            self.positions[:] = positions
            if has_velocity:
                self.velocities[:] = velocities
        else:
            self.positions[state_index] = np.asarray(positions, dtype=float)[message_index]
            if has_velocity:
                self.velocities[state_index] = np.asarray(velocities, dtype=float)[message_index]
        if has_effort:
            selected_efforts = np.asarray(efforts, dtype=float)[message_index]
            finite = np.isfinite(selected_efforts)
            self.efforts[state_index[finite]] = selected_efforts[finite]
            self.efforts_known[state_index] = finite
        if not self._complete:
            self.known[state_index] = True
        if stamp_ns:
            self.last_stamp_ns[state_index] = stamp_ns
            self._newest_stamp_ns = max(self._newest_stamp_ns, stamp_ns)
        return accepted

    def reset_stamps(self) -> None:
        """Forget the stamps seen so far (a restarted source may begin with older ones)."""
        self.last_stamp_ns[:] = 0
        self._newest_stamp_ns = 0

    def copy_state_from(self, other: JointStateMerger) -> None:
        """Take over the merged state of ``other`` (same joint names), e.g. on a model swap."""
        self.positions[:], self.velocities[:] = other.positions, other.velocities
        self.efforts[:], self.known[:] = other.efforts, other.known
        self.efforts_known[:], self.last_stamp_ns[:] = other.efforts_known, other.last_stamp_ns
        self._newest_stamp_ns = other._newest_stamp_ns
