"""Read recorded joint states (rosbag2 or CSV) into arrays in the model's joint order (no ROS).

Two sources, both returning a :class:`JointRecording`:

* **rosbag2** (a bag directory with ``metadata.yaml``, or a single ``.mcap`` / ``.db3`` file),
  sqlite3 or MCAP storage, read with the maintained pure-Python reader ``rosbags``
  (``rosbags.rosbag2.Reader`` and the Jazzy type store); no ROS installation is needed. Every
  ``sensor_msgs/msg/JointState`` message of one topic (default ``/joint_states``) is used. The
  sample time is the message's header stamp, or the bag's receive time when the stamp is 0.
* **CSV** (any other file), one row per sample, a header row naming the columns::

      t,panda_joint1.position,panda_joint1.velocity,panda_joint1.effort,panda_joint2.position,...

  ``t`` is the sample time in s; then ``<joint>.position`` (rad or m), ``<joint>.velocity``
  (rad/s or m/s, optional: estimated by central differences of the positions when absent) and
  ``<joint>.effort`` (N·m or N) for every joint of the model. Column order is free; extra
  columns (other joints, other data) are ignored; ``#`` starts a comment line.

A sample must carry a position and an effort for every model joint (a message of other joints
only, or without efforts, is skipped and counted in :attr:`JointRecording.skipped`). Positions,
velocities and efforts come out as (N, dof) arrays in the order of the ``joint_names`` asked for,
sorted by time. Of samples with the same time (closer than :data:`MIN_STEP_FRACTION` of the
median step) only the first is kept, counted in :attr:`JointRecording.repeated_times`:
derivatives need time steps that are not ~0. A jump back in time of more than
:data:`MAX_BACKWARD_STEPS` median steps (a clock reset, two recordings joined) is refused.

Example (a CSV of one joint ``j1`` without velocities: they are estimated, one-sided at the
ends, central inside: ``(0.1 − 0) / 0.1``, ``(0.3 − 0) / 0.2``, ``(0.3 − 0.1) / 0.1``)::

    >>> import csv, pathlib, tempfile
    >>> folder = tempfile.TemporaryDirectory()
    >>> path = pathlib.Path(folder.name) / "calib.csv"
    >>> with open(path, "w", newline="") as stream:
    ...     csv.writer(stream).writerows([["t", "j1.position", "j1.effort"],
    ...                                   [0.0, 0.0, 1.0], [0.1, 0.1, 1.5], [0.2, 0.3, 2.0]])
    >>> recording = read_recording(path, ("j1",))
    >>> recording.efforts.shape, recording.velocities_recorded
    ((3, 1), False)
    >>> recording.velocities.ravel().round(6).tolist()
    [1.0, 1.5, 2.0]
    >>> folder.cleanup()
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Samples closer in time than this fraction of the median time step count as one time:
#: a republished message, or a copy whose time differs by float rounding. A central
#: difference over such a step divides by ~0 (4.4e-16 s gave velocities of 8e15 rad/s).
MIN_STEP_FRACTION = 0.01
#: A step back in time (in the order read) longer than this many median steps is a clock
#: reset or two recordings joined: refused. Rows slightly out of order are sorted.
MAX_BACKWARD_STEPS = 10.0


class RecordingError(ValueError):
    """The recording cannot be read or does not hold the joints needed; says why."""


@dataclass(frozen=True)
class JointRecording:
    """Joint-state samples in model joint order.

    :param times: (N,) sample times, s, increasing.
    :param joint_names: the dof joint names, order of the columns.
    :param positions: (N, dof) rad / m.
    :param velocities: (N, dof) rad/s / m/s (estimated from positions when not recorded).
    :param efforts: (N, dof) measured joint torques, N·m / N.
    :param velocities_recorded: False when :attr:`velocities` were estimated.
    :param skipped: messages/rows not usable (missing joints, no efforts, non-finite values).
    :param source: what was read (path and topic).
    :param repeated_times: samples dropped because an earlier one has the same time (within
        :data:`MIN_STEP_FRACTION` of the median step: a republished message, a copy):
        q̇ and q̈ are estimated from time differences, which must not be ~0. The first
        sample of a time is kept.
    """

    times: np.ndarray
    joint_names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray
    velocities_recorded: bool
    skipped: int
    source: str
    repeated_times: int = 0

    @property
    def count(self) -> int:
        """Number of usable samples."""
        return int(self.times.size)


def central_difference(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Time derivative of (N, k) ``values`` sampled at (N,) ``times`` (s), per column.

    Central differences inside, one-sided at both ends (``numpy.gradient`` with the sample
    times, exact for quadratics on uneven spacing). Fewer than 2 samples give zeros.
    """
    if times.size < 2:
        return np.zeros_like(values)
    return np.gradient(values, times, axis=0)


def _finish(times, positions, velocities, efforts, joint_names, skipped, source,
            velocities_recorded) -> JointRecording:
    if not times:
        raise RecordingError(f"{source}: no sample carries a position and an effort for every "
                             f"joint of the model ({', '.join(joint_names)}); {skipped} skipped")
    times = np.asarray(times, dtype=float)
    order = np.argsort(times, kind="stable")
    steps = np.diff(times[order])
    positive = steps[steps > 0]
    median_step = float(np.median(positive)) if positive.size else 0.0
    read_steps = np.diff(times)
    back = np.flatnonzero(read_steps < -MAX_BACKWARD_STEPS * median_step) if median_step else ()
    if len(back):
        at = int(back[0]) + 1
        raise RecordingError(
            f"{source}: time goes back by {-read_steps[at - 1]:.3f} s at sample {at} (of the "
            f"usable ones, in the order read; the median step is {median_step:.4g} s): a "
            "clock reset or two recordings joined, whose samples would interleave once sorted. "
            "Split the recording there, or fix its times")
    # Of samples with the same time (closer than MIN_STEP_FRACTION of the median step), the
    # first read is kept: a stable sort keeps their order.
    first = np.concatenate(([True], steps > MIN_STEP_FRACTION * median_step))
    repeated = int(order.size - np.count_nonzero(first))
    order = order[first]
    times = times[order]
    positions = np.asarray(positions, dtype=float)[order]
    efforts = np.asarray(efforts, dtype=float)[order]
    if velocities_recorded:
        velocities = np.asarray(velocities, dtype=float)[order]
    else:
        velocities = central_difference(times, positions)
    return JointRecording(times, tuple(joint_names), positions, velocities, efforts,
                          velocities_recorded, skipped, source, repeated)


def read_rosbag(path, joint_names, topic: str = "/joint_states") -> JointRecording:
    """Read ``sensor_msgs/msg/JointState`` messages of ``topic`` from a rosbag2 (sqlite3/MCAP).

    :param path: bag directory, or a single ``.mcap`` / ``.db3`` file.
    :param joint_names: model joint names, the column order of the arrays.
    :param topic: the joint-states topic in the bag.
    :raises RecordingError: unreadable bag, no such topic, or no usable message.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    joint_names = tuple(joint_names)
    times, positions, velocities, efforts = [], [], [], []
    skipped = 0
    all_velocities = True
    try:
        with Reader(path) as reader:
            connections = [c for c in reader.connections
                           if c.topic == topic and c.msgtype == "sensor_msgs/msg/JointState"]
            if not connections:
                found = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
                raise RecordingError(f"{path}: no sensor_msgs/msg/JointState on {topic!r}; "
                                     f"the bag has: {', '.join(found) or 'nothing'}")
            for connection, timestamp, raw in reader.messages(connections=connections):
                message = typestore.deserialize_cdr(raw, connection.msgtype)
                row = _select(joint_names, list(message.name), message.position,
                              message.velocity, message.effort)
                if row is None:
                    skipped += 1
                    continue
                stamp = message.header.stamp
                stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
                times.append((stamp_ns or timestamp) * 1e-9)
                positions.append(row[0])
                velocities.append(row[1])
                efforts.append(row[2])
                all_velocities &= row[1] is not None
    except RecordingError:
        raise
    except Exception as error:  # noqa: BLE001 - rosbags raises many types for a bad file
        raise RecordingError(f"cannot read rosbag2 {path}: {type(error).__name__}: "
                             f"{error}") from error
    return _finish(times, positions, velocities, efforts, joint_names, skipped,
                   f"{path} [{topic}]", all_velocities)


def write_rosbag(path, joint_names, stamps_ns, positions, velocities, efforts,
                 topic: str = "/joint_states", storage: str = "mcap"):
    """Write ``sensor_msgs/msg/JointState`` messages on ``topic`` to a new rosbag2 directory.

    The inverse of :func:`read_rosbag` (which reads them back); ``rosbags`` writes it, no ROS
    installation is needed. Row ``k`` of the arrays is one message stamped (header and bag
    time) ``stamps_ns[k]`` ns.

    :param path: bag directory to create (must not exist).
    :param joint_names: names of the columns, in order.
    :param positions: rad / m; ``velocities`` rad/s / m/s; ``efforts`` N·m / N; each
        (messages × joints).
    :param storage: ``"mcap"`` or ``"sqlite3"``.
    :return: ``path``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header = store.types["std_msgs/msg/Header"]
    stamp_type = store.types["builtin_interfaces/msg/Time"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    names = list(joint_names)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connection = writer.add_connection(topic, joint_state.__msgtype__, typestore=store)
        for stamp, q, v, effort in zip(stamps_ns, positions, velocities, efforts, strict=True):
            stamp = int(stamp)
            message = joint_state(
                header=header(stamp=stamp_type(sec=stamp // 10**9, nanosec=stamp % 10**9),
                              frame_id=""),
                name=names, position=np.asarray(q, dtype=float),
                velocity=np.asarray(v, dtype=float), effort=np.asarray(effort, dtype=float))
            writer.write(connection, stamp, store.serialize_cdr(message, joint_state.__msgtype__))
    return path


def _select(joint_names, names, position, velocity, effort):
    """(positions, velocities or None, efforts) of one message in model order, or None."""
    count = len(names)
    if len(position) != count or len(effort) != count or len(velocity) not in (0, count):
        return None
    index = {name: i for i, name in enumerate(names)}
    try:
        columns = np.array([index[name] for name in joint_names], dtype=np.intp)
    except KeyError:
        return None
    q = np.asarray(position, dtype=float)[columns]
    tau = np.asarray(effort, dtype=float)[columns]
    v = np.asarray(velocity, dtype=float)[columns] if len(velocity) else None
    if not (np.isfinite(q).all() and np.isfinite(tau).all()
            and (v is None or np.isfinite(v).all())):
        return None
    return q, v, tau


def read_csv(path, joint_names) -> JointRecording:
    """Read the CSV format described in the module docstring.

    :raises RecordingError: missing ``t``/position/effort columns or no usable row.
    """
    joint_names = tuple(joint_names)
    with open(path, newline="", encoding="utf-8") as stream:
        rows = csv.reader(line for line in stream if line.strip() and not line.startswith("#"))
        try:
            header = [cell.strip() for cell in next(rows)]
        except StopIteration:
            raise RecordingError(f"{path}: empty CSV") from None
        column = {name: i for i, name in enumerate(header)}
        needed = ["t"] + [f"{joint}.{field}" for joint in joint_names
                          for field in ("position", "effort")]
        missing = [name for name in needed if name not in column]
        if missing:
            raise RecordingError(f"{path}: missing CSV columns {', '.join(missing)} (expected "
                                 "t, <joint>.position, [<joint>.velocity], <joint>.effort)")
        has_velocity = all(f"{joint}.velocity" in column for joint in joint_names)
        q_columns = [column[f"{joint}.position"] for joint in joint_names]
        tau_columns = [column[f"{joint}.effort"] for joint in joint_names]
        v_columns = [column[f"{joint}.velocity"] for joint in joint_names] if has_velocity \
            else []
        times, positions, velocities, efforts = [], [], [], []
        skipped = 0
        for cells in rows:
            try:
                values = [float(cell) for cell in cells]
                sample = (values[column["t"]], [values[i] for i in q_columns],
                          [values[i] for i in v_columns], [values[i] for i in tau_columns])
            except (ValueError, IndexError):
                skipped += 1
                continue
            if not all(np.isfinite(np.concatenate([[sample[0]], *sample[1:]]))):
                skipped += 1
                continue
            times.append(sample[0])
            positions.append(sample[1])
            velocities.append(sample[2])
            efforts.append(sample[3])
    return _finish(times, positions, velocities, efforts, joint_names, skipped, str(path),
                   has_velocity)


def read_recording(path, joint_names, topic: str = "/joint_states") -> JointRecording:
    """Read a rosbag2 (directory, ``.mcap``, ``.db3``) or a CSV file (anything else).

    :raises RecordingError: the file is missing, unreadable, or holds no usable sample.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file or directory")
    if path.is_dir() or path.suffix in (".mcap", ".db3"):
        return read_rosbag(path, joint_names, topic)
    return read_csv(path, joint_names)
