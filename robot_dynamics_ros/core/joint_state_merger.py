"""Merge joint_states-style messages (any order, partial) into one full joint state.

Pure numpy (no ROS): :class:`JointStateMerger` validates a message as a whole (names,
lengths, finiteness, stamp order) before it merges anything, and keeps the last accepted
position (rad / m), velocity (rad/s / m/s) and effort (N·m / N) of every independent joint, in
model order. :class:`JointStateUpdate` is the outcome, with a reason code when refused.

Freshness is per joint and per field: the merger records when (receive time, s, passed in)
each joint's velocity and effort were last given, and :meth:`JointStateMerger.age_out` (and
:meth:`JointStateMerger.age_out_efforts`) forget
the ones older than a bound (velocity → 0 as if never received, effort → unknown), so a field
that messages stop carrying does not keep feeding old values. Only messages that name a joint
of this model take part in the stamp ordering.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from robot_dynamics_ros.core.listing import listed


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
        # One block, so that update_all merges a whole message with one copy.
        self._state = np.zeros((3, dof))
        self.positions, self.velocities, self.efforts = self._state  # row views
        self._state_flat = self._state.reshape(-1)  # a view: positions, velocities, efforts
        self.known = np.zeros(dof, dtype=bool)
        self._complete = False
        #: Newest accepted stamp over all joints (ns): the ordering check of a message that
        #: names every joint, without a numpy reduction.
        self._newest_stamp_ns = 0
        #: Stamp of the newest message that named every joint (ns): with ``last_stamp_ns``
        #: (the joints' own, from partial messages) the newest stamp of each joint.
        self._full_stamp_ns = 0
        self.efforts_known = np.zeros(dof, dtype=bool)
        self._efforts_all_known = False  # every entry of efforts_known is True
        self.last_stamp_ns = np.zeros(dof, dtype=np.int64)
        #: When each joint's velocity / effort was last given (receive time, s; -inf: never).
        self.velocity_received = np.full(dof, -np.inf)
        self.effort_received = np.full(dof, -np.inf)
        #: Receive time of the last message that gave every joint's velocity (the fast path of
        #: :meth:`age_out`: while it is recent, no velocity can be too old).
        self._all_velocities_at = -math.inf
        #: The same for efforts: the last message that gave every joint a finite effort.
        self._all_efforts_at = -math.inf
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
        received: float = 0.0,
        clock_ns: int = 0,
        max_stamp_age_ns: int = 0,
    ) -> JointStateUpdate:
        """Validate and merge one message.

        Messages that name none of the model's joints are accepted (``matched`` 0) and change
        nothing, not even the stamp ordering.

        :param names: joint names (sequence of str).
        :param positions: rad / m, same length as ``names``.
        :param velocities: rad/s / m/s, empty or same length as ``names``.
        :param efforts: N·m / N, empty or same length as ``names``.
        :param stamp_ns: header stamp in ns (0 = unstamped: no ordering or age check).
        :param received: receive time, s (any monotonic clock; used by :meth:`age_out`).
        :param clock_ns: the receiver's clock (same time base as the stamps), ns; with
            ``max_stamp_age_ns`` a stamp more than that older (``too_old``) or newer
            (``future_stamp``) than ``clock_ns`` is refused. 0 in either: no age check.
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
                False, "duplicate_names", f"duplicate joint names: {listed(duplicates)}"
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
        if stamp_ns and clock_ns and max_stamp_age_ns and accepted.matched:
            age_ns = clock_ns - stamp_ns
            if age_ns > max_stamp_age_ns or -age_ns > max_stamp_age_ns:
                older = age_ns > 0
                return JointStateUpdate(
                    False,
                    "too_old" if older else "future_stamp",
                    f"stamp is {abs(age_ns) * 1e-9:.3f} s {'older' if older else 'newer'} than "
                    f"this node's clock (limit {max_stamp_age_ns * 1e-9:g} s = stale_timeout; "
                    "clocks not synchronised?)",
                )
        if stamp_ns:
            # A message naming every joint is checked against the newest stamp (a Python int);
            # a partial one against the newest stamp of its own joints.
            if accepted.matched == len(self.joint_names):
                newest = self._newest_stamp_ns
            elif accepted.matched:
                newest = max(self._full_stamp_ns, int(self.last_stamp_ns[state_index].max()))
            else:
                newest = 0  # none of the model's joints: no ordering
            if stamp_ns < newest:
                return JointStateUpdate(
                    False,
                    "stamp_backwards",
                    f"stamp {stamp_ns} ns is older than the last accepted {newest} ns for "
                    "these joints",
                )
        if not accepted.matched:
            return accepted  # another robot's joints only: nothing to merge, no ordering
        if in_order:
            self.positions[:] = positions
            if has_velocity:
                self.velocities[:] = velocities
        else:
            self.positions[state_index] = np.asarray(positions, dtype=float)[message_index]
            if has_velocity:
                self.velocities[state_index] = np.asarray(velocities, dtype=float)[message_index]
        if has_velocity:
            if accepted.matched == len(self.joint_names):
                self._all_velocities_at = received
            else:
                self.velocity_received[state_index] = received
        if has_effort:
            selected_efforts = np.asarray(efforts, dtype=float)[message_index]
            finite = np.isfinite(selected_efforts)
            self.efforts[state_index[finite]] = selected_efforts[finite]
            self.efforts_known[state_index] = finite
            self._efforts_all_known = False  # maybe not; update_all finds out
            self.effort_received[state_index[finite]] = received
        if not self._complete:
            self.known[state_index] = True
        if stamp_ns:
            if accepted.matched == len(self.joint_names):
                self._full_stamp_ns = stamp_ns  # not older than any joint's: checked above
            else:
                self.last_stamp_ns[state_index] = stamp_ns
            self._newest_stamp_ns = max(self._newest_stamp_ns, stamp_ns)
        return accepted

    def unknown_names(self, names) -> tuple[str, ...]:
        """The names of ``names`` that are neither the model's joints nor known and ignored."""
        return self._indices(tuple(names))[2]

    def gather_index(self, names, columns) -> np.ndarray | None:
        """Where :meth:`update_all` finds each joint's values in a message's flat values, or None.

        :param names: the message's joint names (a tuple; the index is cached per tuple).
        :param columns: where position, velocity and effort start in the flat values
            (None: the message has none), e.g. ``(0, 10, 20)`` for three fields of 9 names.
        :return: the (k, dof) flat indices, k = fields present, rows in model order; None
            when the message does not name every joint of the model, names one twice or
            has more than ``max_names`` names (then only :meth:`update` can take it).
        """
        names = tuple(names)
        if len(names) > self.max_names:
            return None
        message_index, state_index, _, duplicates, accepted, _ = self._indices(names)
        if duplicates or accepted.matched != len(self.joint_names):
            return None
        order = np.empty(len(self.joint_names), dtype=np.intp)
        order[state_index] = message_index
        return np.stack([order + start for start in columns if start is not None])

    def update_all(self, gathered, has_velocity: bool, has_effort: bool,
                   stamp_ns: int = 0, received: float = 0.0, clock_ns: int = 0,
                   max_stamp_age_ns: int = 0) -> bool:
        """Merge a message that names every joint, values already in model order.

        The fast form of :meth:`update` for the steady state of a stream (the raw lane):
        ``gathered`` is a flat sequence of Python floats, the positions, then the velocities
        and efforts if the message has them, each in model order (the message's values
        picked by :meth:`gather_index`, row by row). It merges only a message that
        :meth:`update` would accept with every value finite, with the same effect.

        :return: True: merged. False: the state is untouched and :meth:`update` must judge
            the message (a non-finite value, a stamp out of order or too old or new).
        """
        # A Python float sum: finite iff every value is, unless finite values overflow it
        # (|sum| > 1.8e308), which only sends the message to update(). No numpy ufunc: at
        # 1 kHz each costs ~10-25 us cold (isfinite + all measured +25 us per message), and
        # numpy's sum warns on hostile values (1e308, inf - inf) where Python's does not.
        if not math.isfinite(sum(gathered)):
            return False
        if stamp_ns:
            if clock_ns and max_stamp_age_ns and abs(clock_ns - stamp_ns) > max_stamp_age_ns:
                return False
            if stamp_ns < self._newest_stamp_ns:
                return False
            self._newest_stamp_ns = self._full_stamp_ns = stamp_ns
        if has_effort and not has_velocity:  # positions and efforts: rows 0 and 2
            dof = len(self.joint_names)
            self.positions[:] = gathered[:dof]
            self.efforts[:] = gathered[dof:]
        else:  # rows 0, 0-1 or 0-2: one copy
            self._state_flat[:len(gathered)] = gathered
        if has_velocity:
            self._all_velocities_at = received
        if has_effort:
            self._all_efforts_at = received
            if not self._efforts_all_known:
                self.efforts_known[:] = True
                self._efforts_all_known = True
        if not self._complete:
            self.known[:] = True
        return True

    def age_out(self, now: float, max_age: float) -> None:
        """Forget velocities last given more than ``max_age`` s before ``now``: they become 0.

        0 is what a joint whose velocity was never received gets. Positions are not touched
        (their freshness is the caller's staleness rule). Scalar work only while full messages
        with velocities keep coming.
        """
        oldest = now - max_age
        if self._all_velocities_at < oldest:
            received = np.maximum(self.velocity_received, self._all_velocities_at)
            self.velocities[received < oldest] = 0.0

    def age_out_efforts(self, now: float, max_age: float) -> None:
        """Mark efforts last given more than ``max_age`` s before ``now`` unknown."""
        oldest = now - max_age
        if self._all_efforts_at < oldest:
            received = np.maximum(self.effort_received, self._all_efforts_at)
            old = received < oldest
            if old.any():
                self.efforts_known[old] = False
                self._efforts_all_known = False

    def forget(self) -> None:
        """Forget every position, velocity and effort (after a stale period: all are old).

        The state is incomplete again until each joint has had a new position. The stamp
        ordering is kept (:meth:`reset_stamps` forgets it).
        """
        self.known[:] = False
        self._complete = False
        self.velocities[:] = 0.0
        self.efforts_known[:] = False
        self._efforts_all_known = False
        self.velocity_received[:] = -np.inf
        self.effort_received[:] = -np.inf
        self._all_velocities_at = self._all_efforts_at = -math.inf

    def reset_stamps(self) -> None:
        """Forget the stamps seen so far (a restarted source may begin with older ones)."""
        self.last_stamp_ns[:] = 0
        self._newest_stamp_ns = self._full_stamp_ns = 0

    def copy_state_from(self, other: JointStateMerger) -> None:
        """Take over the merged state of ``other`` (same joint names), e.g. on a model swap."""
        self.positions[:], self.velocities[:] = other.positions, other.velocities
        self.efforts[:], self.known[:] = other.efforts, other.known
        self.efforts_known[:], self.last_stamp_ns[:] = other.efforts_known, other.last_stamp_ns
        self._newest_stamp_ns = other._newest_stamp_ns
        self._full_stamp_ns = other._full_stamp_ns
        self.velocity_received[:] = other.velocity_received
        self.effort_received[:] = other.effort_received
        self._all_velocities_at = other._all_velocities_at
        self._all_efforts_at = other._all_efforts_at
        self._efforts_all_known = other._efforts_all_known
