"""CDR codec for the node's hot messages, without building Python message objects.

What ``rclpy`` hands a ``raw=True`` subscription and what ``Publisher.publish(bytes)`` sends is
the serialized message as Fast DDS (rmw_fastrtps) writes it: the 4-byte encapsulation header
``00 01 00 00`` (CDR / XCDR1, little-endian) followed by the payload. The rules this module
follows (checked against ``rclpy.serialization`` in ``test/test_cdr.py``):

* a primitive of size s is aligned to s bytes relative to the start of the payload (the byte
  after the header): ``uint32`` to 4, ``float64`` to 8 (so an 8-aligned double sits at a buffer
  offset ≡ 4 mod 8);
* a string is a ``uint32`` length that counts the terminating NUL, the UTF-8 bytes, the NUL;
* a sequence is a ``uint32`` element count and the elements; an empty ``float64[]`` has no
  alignment padding after its count (Fast CDR aligns only when there are elements);
* padding bytes are not read (Fast DDS leaves them uninitialised) and are written as zeros;
  bytes after the last field are ignored (``serialize_message`` leaves some there).

Decoding never reads outside the buffer and never allocates in proportion to a claimed length
before that length is checked against the bytes that remain: every count is first compared with
the smallest number of bytes its elements need. Malformed input raises :class:`CdrError` (a
``ValueError``) with the reason; a configured limit raises :class:`CdrLimitError`.

Message types covered (field order of the ROS 2 Jazzy ``.msg`` definitions):

``sensor_msgs/JointState`` in and out
    :class:`JointStateDecoder` (caches the name sequence), :class:`JointStateEncoder` (fixed
    names: per message only the stamp and ``effort`` change), :func:`encode_joint_state`.
``std_msgs/Float64MultiArray`` out
    :class:`Float64MultiArrayEncoder` (fixed layout, data per message).
``trajectory_msgs/JointTrajectory`` in and out
    :func:`read_trajectory_head` (header, names and the points count, no point read),
    :func:`decode_joint_trajectory` (points with equal field lengths are read as strided numpy
    views, no Python loop over points), :func:`encode_joint_trajectory`,
    :func:`encode_trajectory_response` (the request with its ``accelerations`` or ``effort``
    replaced).

Units are those of the messages: positions rad / m, velocities rad/s / m/s, accelerations
rad/s² / m/s², efforts N·m / N, stamps and durations in (s, ns) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
import struct

import numpy as np

#: Encapsulation header of a little-endian plain CDR (XCDR1) payload: id 0x0001, options 0.
ENCAPSULATION = b"\x00\x01\x00\x00"
_HEADER_SIZE = 4
_CDR_LE = ENCAPSULATION[:2]  # representation id 0x0001: plain CDR, little-endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time and Duration: int32 sec, uint32 nanosec
_F8 = np.dtype("<f8")
_U4 = np.dtype("<u4")
_I4 = np.dtype("<i4")
#: The fewest bytes a JointTrajectoryPoint occupies: four empty sequences and a Duration.
MIN_POINT_SIZE = 4 * 4 + 8
#: The point fields of JointTrajectoryPoint, in serialization order.
POINT_FIELDS = ("positions", "velocities", "accelerations", "effort")
_EMPTY = np.empty(0, dtype=_F8)
_EMPTY.flags.writeable = False


class CdrError(ValueError):
    """Bytes that are not a valid serialized message of the expected type; ``str()`` says why."""


class CdrLimitError(CdrError):
    """A valid-looking message beyond a configured limit (checked before it is decoded).

    :ivar what: what was counted (``"points"``, ``"names"``, ``"bytes"``).
    :ivar count: the claimed count.
    :ivar limit: the limit it exceeds.
    """

    def __init__(self, what: str, count: int, limit: int):
        super().__init__(f"{count} {what}, more than the limit of {limit}")
        self.what, self.count, self.limit = what, count, limit


# ------------------------------------------------------------------------------ reading
def _check_buffer(data, max_bytes: int | None) -> bytes | bytearray:
    """``data`` as bytes/bytearray after the size limit and the encapsulation header check."""
    if isinstance(data, memoryview):
        data = data.tobytes()
    elif not isinstance(data, (bytes, bytearray)):
        raise TypeError(f"expected bytes, got {type(data).__name__}")
    if max_bytes is not None and len(data) > max_bytes:
        raise CdrLimitError("bytes", len(data), max_bytes)
    if len(data) < _HEADER_SIZE:
        raise CdrError(f"{len(data)} bytes: shorter than the 4-byte encapsulation header")
    if data[0] != 0 or data[1] != 1:
        raise CdrError(f"encapsulation {bytes(data[:2]).hex(' ')} is not little-endian plain "
                       "CDR (00 01)")
    return data


def _align8(offset: int) -> int:
    """``offset`` (of the buffer) rounded up to 8-byte alignment of the payload."""
    return offset + ((_HEADER_SIZE - offset) & 7)


def _read_u32(data, offset: int, what: str) -> tuple[int, int]:
    """(value, offset after it) of the ``uint32`` at ``offset`` rounded up to 4 bytes."""
    offset = (offset + 3) & ~3
    if offset + 4 > len(data):
        raise CdrError(f"truncated at byte {offset}: {what} needs 4 bytes, the message has "
                       f"{len(data)}")
    return _U32.unpack_from(data, offset)[0], offset + 4


def _read_string(data, offset: int, what: str) -> tuple[str, int]:
    """(string, offset after it) of the CDR string at ``offset``."""
    length, offset = _read_u32(data, offset, f"the length of {what}")
    end = offset + length
    if end > len(data):
        raise CdrError(f"{what} claims {length} bytes at byte {offset}, only "
                       f"{len(data) - offset} remain")
    if length == 0:  # not written by Fast DDS (it always writes the NUL), accepted by it
        return "", end
    if data[end - 1] != 0:
        raise CdrError(f"{what} at byte {offset} is not NUL-terminated")
    raw = data[offset:end - 1]
    if 0 in raw:
        raise CdrError(f"{what} at byte {offset} contains a NUL byte")
    try:
        return raw.decode("utf-8"), end
    except UnicodeDecodeError as error:
        raise CdrError(f"{what} at byte {offset} is not UTF-8: {error.reason}") from None


def _read_strings(data, offset: int, what: str, max_count: int | None
                  ) -> tuple[tuple[str, ...], int]:
    """(strings, offset after them) of a ``string[]`` at ``offset``."""
    count, offset = _read_u32(data, offset, f"the count of {what}")
    if max_count is not None and count > max_count:
        raise CdrLimitError(what, count, max_count)
    if count > (len(data) - offset) // 4:  # every string needs at least its 4-byte length
        raise CdrError(f"{what}: {count} strings claimed, only {len(data) - offset} bytes "
                       "remain")
    strings = []
    for index in range(count):
        string, offset = _read_string(data, offset, f"{what}[{index}]")
        strings.append(string)
    return tuple(strings), offset


def _read_doubles(data, offset: int, what: str) -> tuple[np.ndarray, int]:
    """(read-only float64 view into ``data``, offset after it) of a ``float64[]``."""
    count, offset = _read_u32(data, offset, f"the count of {what}")
    if count == 0:
        return _EMPTY, offset
    offset = _align8(offset)
    if count > (len(data) - offset) // 8:
        raise CdrError(f"{what}: {count} values claimed at byte {offset}, only "
                       f"{max(len(data) - offset, 0)} bytes remain")
    values = np.frombuffer(data, _F8, count, offset)  # positional: faster
    return values, offset + 8 * count


def _read_stamp(data, offset: int, what: str) -> tuple[int, int, int]:
    """(sec, nanosec, offset after) of a Time/Duration at ``offset`` (4-byte aligned)."""
    offset = (offset + 3) & ~3
    if offset + 8 > len(data):
        raise CdrError(f"truncated at byte {offset}: {what} needs 8 bytes, the message has "
                       f"{len(data)}")
    sec, nanosec = _STAMP.unpack_from(data, offset)
    return sec, nanosec, offset + 8


# ------------------------------------------------------------------------------ writing
class _Writer:
    """Appends CDR fields to a buffer that starts with :data:`ENCAPSULATION`."""

    def __init__(self):
        self.buffer = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        self.buffer += bytes((_HEADER_SIZE - len(self.buffer)) % size)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buffer += _U32.pack(value)

    def stamp(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.buffer += _STAMP.pack(sec, nanosec)

    def string(self, value: str) -> None:
        raw = value.encode("utf-8")
        if b"\0" in raw:
            raise CdrError(f"string {value!r} contains a NUL character")
        self.u32(len(raw) + 1)
        self.buffer += raw + b"\0"

    def strings(self, values) -> None:
        self.u32(len(values))
        for value in values:
            self.string(value)

    def doubles(self, values) -> None:
        array = _as_f8(values)
        self.u32(array.size)
        if array.size:
            self.align(8)
            self.buffer += array.tobytes()


def _as_f8(values) -> np.ndarray:
    """``values`` as a flat little-endian float64 array (no copy when it already is one)."""
    return np.asarray(values, dtype=_F8).reshape(-1)


# ------------------------------------------------------------------------------ JointState
class JointStateMessage:
    """A decoded ``sensor_msgs/JointState``.

    ``position`` (rad / m), ``velocity`` (rad/s / m/s) and ``effort`` (N·m / N) are read-only
    float64 views into the received bytes (no copy; they may be unaligned in memory, which
    numpy handles), empty when the message has none. ``names`` is a tuple of str.
    """

    __slots__ = ("sec", "nanosec", "frame_id", "names", "position", "velocity", "effort")

    def __init__(self, sec, nanosec, frame_id, names, position, velocity, effort):
        self.sec, self.nanosec, self.frame_id = sec, nanosec, frame_id
        self.names, self.position, self.velocity, self.effort = names, position, velocity, effort

    @property
    def stamp_ns(self) -> int:
        """``header.stamp`` in ns (``sec * 1e9 + nanosec``)."""
        return self.sec * 1_000_000_000 + self.nanosec


class JointStateDecoder:
    """Decodes serialized ``sensor_msgs/JointState`` messages; caches the name sequence.

    A message whose name sequence has the same bytes as the previous message's (count, lengths,
    characters and padding, compared in place) reuses the previous names tuple instead of
    decoding the strings again; ``header.frame_id`` is cached the same way. ``cache_hits`` /
    ``cache_misses`` count how often the names were reused / decoded.

    :param max_names: refuse (:class:`CdrLimitError`) a message with more names, before
        they are decoded (None: only the buffer size limits them).
    :param max_bytes: refuse a serialized message longer than this (None: no limit).
    """

    __slots__ = ("max_names", "max_bytes", "_names_bytes", "_names", "_frame_bytes",
                 "_frame_id", "cache_hits", "cache_misses", "_layout", "layout_columns")

    def __init__(self, max_names: int | None = None, max_bytes: int | None = None):
        self.max_names, self.max_bytes = max_names, max_bytes
        self._names_bytes = self._frame_bytes = b""
        self._names: tuple[str, ...] = ()
        self._frame_id = ""
        self.cache_hits = self.cache_misses = 0
        #: The byte layout of the last decoded message, see :meth:`values_same_layout`.
        self._layout: tuple | None = None
        #: Where position, velocity and effort start in :meth:`values_same_layout`'s values
        #: (None: the field is empty); valid while it returns values.
        self.layout_columns: tuple[int, int | None, int | None] = (0, None, None)

    def decode(self, data: bytes) -> JointStateMessage:
        """The message in ``data`` (the bytes a ``raw=True`` subscription receives).

        :raises CdrError: malformed or truncated bytes (the reason is the message).
        :raises CdrLimitError: more than ``max_names`` names or ``max_bytes`` bytes.
        """
        message = self._decode_cached(data)
        if message is None:
            message = self._decode_checked(data)
        layout = self._layout
        if layout is None or layout[3] is not self._names or self.values_same_layout(data) is None:
            self._remember_layout(data, message)
        return message

    def forget_layout(self) -> None:
        """Make :meth:`values_same_layout` answer None until the next :meth:`decode`."""
        self._layout = None

    def values_same_layout(self, data) -> tuple[tuple[str, ...], tuple, int, int] | None:
        """``(names, values, sec, nanosec)`` of a message laid out as the last decoded one.

        The steady state of a joint_states stream: the same publisher, frame id, names and
        field lengths, only the stamp and the values change. Then every byte that is not a
        stamp or a value equals the last decoded message's (compared in place, 3-4 compares
        of a few hundred bytes), and the values are read in one ``struct`` call, as Python
        floats: ``values[c:c + len(names)]`` is position, velocity and effort for ``c`` in
        :attr:`layout_columns`. Between two fields lies one slot that is not a value (the
        next field's count and padding, read as a float). No numpy call: at 1 kHz each costs
        several µs cold (``frombuffer``, ``take``, ``tolist``: ~15 µs per message, measured
        against this). ``names`` is the tuple :meth:`decode` returned, the same object each
        time. Nothing else is checked: the values may be NaN, the names need not suit the
        reader.

        Example: after ``decode`` of a message with names ``("a", "b")``, position
        ``[1.0, 2.0]`` and velocity ``[3.0, 4.0]``, a message with the same layout gives
        ``values[0:2] == (1.0, 2.0)`` and ``values[3:5] == (3.0, 4.0)`` (``layout_columns``
        ``(0, 3, None)``).

        :return: None for anything else (another size, names, frame id or length; not
            ``bytes``; no message decoded yet); then :meth:`decode` decodes or refuses it.
        """
        layout = self._layout
        if layout is None or type(data) is not bytes or len(data) != layout[0]:
            return None
        for offset, expected in layout[1]:
            if not data.startswith(expected, offset):
                return None
        sec, nanosec = _STAMP.unpack_from(data, _HEADER_SIZE)
        return layout[3], layout[4].unpack_from(data, layout[2]), sec, nanosec

    def _remember_layout(self, data, message: JointStateMessage) -> None:
        """Record where the values of ``data`` (just decoded as ``message``) lie."""
        self._layout = None
        count = len(message.names)
        if type(data) is not bytes or not count or len(message.position) != count \
                or len(message.velocity) not in (0, count) \
                or len(message.effort) not in (0, count):
            return  # only messages the merger could accept whole are worth a layout
        offset = (12 + len(self._frame_bytes) + 3) & ~3
        offset += len(self._names_bytes)
        fixed, starts, previous_end = [(0, _CDR_LE)], [], 12
        for values in (message.position, message.velocity, message.effort):
            offset = ((offset + 3) & ~3) + 4  # the count
            if len(values):
                offset += (_HEADER_SIZE - offset) & 7
                fixed.append((previous_end, data[previous_end:offset]))
                starts.append(offset)
                offset += 8 * len(values)
                previous_end = offset
            else:
                starts.append(None)
        if previous_end < len(data):
            fixed.append((previous_end, data[previous_end:]))
        first = starts[0]
        self._layout = (len(data), tuple(fixed), first, self._names,
                        struct.Struct(f"<{(previous_end - first) // 8}d"))
        self.layout_columns = tuple(None if start is None else (start - first) // 8
                                    for start in starts)

    def _decode_cached(self, data) -> JointStateMessage | None:
        """The fast path, inlined: frame id and names as last time, every bound checked.

        Anything else (another type, header, frame id or names, any bound exceeded) gives None
        and :meth:`_decode_checked` decodes the message or says what is wrong with it.
        """
        names_bytes = self._names_bytes
        if type(data) is not bytes or not names_bytes or not data.startswith(_CDR_LE):
            return None
        size = len(data)
        if self.max_bytes is not None and size > self.max_bytes:
            return None
        frame_bytes = self._frame_bytes
        if size < 12 or not data.startswith(frame_bytes, 12):
            return None
        offset = (12 + len(frame_bytes) + 3) & ~3
        if not data.startswith(names_bytes, offset):
            return None
        offset += len(names_bytes)
        unpack, frombuffer = _U32.unpack_from, np.frombuffer
        arrays = []
        for _ in range(3):  # position, velocity, effort
            offset = (offset + 3) & ~3
            if offset + 4 > size:
                return None
            count = unpack(data, offset)[0]
            offset += 4
            if count:
                offset += (_HEADER_SIZE - offset) & 7
                end = offset + 8 * count
                if end > size:
                    return None
                arrays.append(frombuffer(data, _F8, count, offset))
                offset = end
            else:
                arrays.append(_EMPTY)
        sec, nanosec = _STAMP.unpack_from(data, _HEADER_SIZE)
        self.cache_hits += 1
        return JointStateMessage(sec, nanosec, self._frame_id, self._names, *arrays)

    def _decode_checked(self, data) -> JointStateMessage:
        """The careful path: every field read with its reason on failure; refills the caches."""
        data = _check_buffer(data, self.max_bytes)
        sec, nanosec, offset = _read_stamp(data, _HEADER_SIZE, "header.stamp")
        frame_start = offset
        frame_id, offset = _read_string(data, offset, "header.frame_id")
        frame_bytes = bytes(data[frame_start:offset])
        offset = (offset + 3) & ~3
        names_bytes = self._names_bytes
        reused = bool(names_bytes) and data.startswith(names_bytes, offset)
        if reused:  # e.g. only the frame id changed
            names = self._names
            offset += len(names_bytes)
        else:
            start = offset
            names, offset = _read_strings(data, offset, "names", self.max_names)
            names_bytes = bytes(data[start:offset])
        position, offset = _read_doubles(data, offset, "position")
        velocity, offset = _read_doubles(data, offset, "velocity")
        effort, offset = _read_doubles(data, offset, "effort")
        # Cached only once the whole message is valid.
        self._frame_bytes, self._frame_id = frame_bytes, frame_id
        self._names_bytes, self._names = names_bytes, names
        if reused:
            self.cache_hits += 1
        else:
            self.cache_misses += 1
        return JointStateMessage(sec, nanosec, frame_id, names, position, velocity, effort)


def encode_joint_state(sec: int, nanosec: int, frame_id: str, names, position=(),
                       velocity=(), effort=()) -> bytes:
    """The serialized ``sensor_msgs/JointState`` (general form, any field lengths)."""
    writer = _Writer()
    writer.stamp(sec, nanosec)
    writer.string(frame_id)
    writer.strings(names)
    for values in (position, velocity, effort):
        writer.doubles(values)
    return bytes(writer.buffer)


class JointStateEncoder:
    """Serializes JointState outputs with fixed names and only ``effort`` (N·m / N) filled.

    The bytes from the frame id to the effort count are built once; per message only the
    stamp and the effort values are joined to them, which is what the torque topics need.

    :param names: the joint names of every message.
    :param frame_id: ``header.frame_id`` of every message (the node publishes "").
    """

    __slots__ = ("names", "frame_id", "_middle", "_pack")

    def __init__(self, names, frame_id: str = ""):
        self.names, self.frame_id = tuple(names), frame_id
        self._pack = struct.Struct(f"<{len(self.names)}d").pack  # a list of floats
        writer = _Writer()
        writer.stamp(0, 0)
        writer.string(frame_id)
        writer.strings(self.names)
        writer.u32(0)  # position
        writer.u32(0)  # velocity
        writer.u32(len(self.names))  # effort
        if self.names:
            writer.align(8)
        self._middle = bytes(writer.buffer[_HEADER_SIZE + 8:])

    def encode(self, sec: int, nanosec: int, effort: np.ndarray | list[float]) -> bytes:
        """The serialized message with ``header.stamp = (sec, nanosec)`` and ``effort``.

        ``effort``: any float sequence; a float64 vector and a list of Python floats (the
        raw lane's) are packed without a numpy conversion.

        :raises ValueError: ``effort`` does not have one value per name.
        """
        values = effort
        if type(values) is list and len(values) == len(self.names):
            packed = self._pack(*values)
        else:
            if type(values) is not np.ndarray or values.dtype is not _F8 or values.ndim != 1:
                values = _as_f8(effort)  # a float64 vector (the 1 kHz case) skips 2 numpy calls
            if len(values) != len(self.names):
                raise ValueError(f"{values.size} effort values for {len(self.names)} names")
            packed = values.tobytes()
        return b"".join((ENCAPSULATION, _STAMP.pack(sec, nanosec), self._middle, packed))


# ------------------------------------------------------------------------------ Float64MultiArray
class Float64MultiArrayEncoder:
    """Serializes ``std_msgs/Float64MultiArray`` messages with a fixed layout.

    :param dims: ``(label, size, stride)`` of each ``layout.dim`` (empty: a plain vector, as the
        ``~/*/command`` topics publish).
    :param data_offset: ``layout.data_offset``.
    """

    __slots__ = ("dims", "data_offset", "_prefix", "_padding")

    def __init__(self, dims=(), data_offset: int = 0):
        self.dims, self.data_offset = tuple(dims), data_offset
        writer = _Writer()
        writer.u32(len(self.dims))
        for label, size, stride in self.dims:
            writer.string(label)
            writer.u32(size)
            writer.u32(stride)
        writer.u32(data_offset)
        writer.align(4)
        self._prefix = bytes(writer.buffer)
        # The data count is 4-aligned right after the prefix; the doubles then need padding
        # that depends only on where the prefix ends.
        self._padding = bytes((_HEADER_SIZE - (len(self._prefix) + 4)) % 8)

    def encode(self, data: np.ndarray | tuple[float, ...]) -> bytes:
        """The serialized message with ``data`` (flattened, float64).

        A tuple of Python floats (the raw lane's commands) is packed without numpy.
        """
        if type(data) is tuple and data:
            count, packed = len(data), struct.pack(f"<{len(data)}d", *data)
        else:
            values = _as_f8(data)
            if not values.size:
                return self._prefix + _U32.pack(0)
            count, packed = values.size, values.tobytes()
        return b"".join((self._prefix, _U32.pack(count), self._padding, packed))


# ------------------------------------------------------------------------------ JointTrajectory
@dataclass(frozen=True)
class _PointLayout:
    """Where the fields of one JointTrajectoryPoint are, relative to the point's start.

    ``counts`` and ``data`` hold, per field of :data:`POINT_FIELDS`, the offset of its count
    and of its first double; ``time`` the offset of ``time_from_start``; ``size`` the point's
    size up to the next point. The offsets depend on the start's alignment (mod 8).
    """

    counts: tuple[int, int, int, int]
    data: tuple[int, int, int, int]
    time: int
    size: int


def _point_layout(start: int, lengths) -> _PointLayout:
    """The layout of a point with field ``lengths`` starting at buffer offset ``start``."""
    offset, counts, data = start, [], []
    for length in lengths:
        counts.append(offset - start)
        offset += 4
        if length:
            offset = _align8(offset)
        data.append(offset - start)
        offset += 8 * length
    time = ((offset + 3) & ~3) - start
    return _PointLayout(tuple(counts), tuple(data), time, time + 8)


@dataclass(frozen=True)
class JointTrajectoryMessage:
    """A decoded ``trajectory_msgs/JointTrajectory``.

    ``fields`` maps each of :data:`POINT_FIELDS` to an (N, k) float64 array (C-contiguous,
    k = that field's length, the same in every point), or to None when the points disagree on
    that field's length; ``lengths`` then holds the (N,) lengths of every point for it.
    ``time_from_start`` is (N, 2) int64: ``sec`` and ``nanosec`` of each point.
    ``points_offset`` is the buffer offset of the points count: ``data[:points_offset]`` is
    the serialized header and joint names, reusable as the start of a response.
    """

    sec: int
    nanosec: int
    frame_id: str
    joint_names: tuple[str, ...]
    fields: dict
    lengths: dict
    time_from_start: np.ndarray
    points_offset: int

    @property
    def point_count(self) -> int:
        """The number of points N."""
        return len(self.time_from_start)

    @property
    def stamp_ns(self) -> int:
        """``header.stamp`` in ns."""
        return self.sec * 1_000_000_000 + self.nanosec

    def __getattr__(self, name):
        """``positions``, ``velocities``, ``accelerations``, ``effort``: the point field."""
        if name in POINT_FIELDS:
            return self.fields[name]
        raise AttributeError(name)


def _strided(data, dtype, start: int, stride: int, count: int, width: int | None = None):
    """A view of ``count`` items every ``stride`` bytes from ``start`` (rows of ``width``)."""
    if width is None:
        return np.ndarray((count,), dtype, buffer=data, offset=start, strides=(stride,))
    return np.ndarray((count, width), dtype, buffer=data, offset=start,
                      strides=(stride, dtype.itemsize))


def _walk_point(data, start: int, index: int) -> tuple[tuple[int, ...], int]:
    """(field lengths, offset after the point) of the point at ``start``, bounds-checked."""
    offset, lengths = start, []
    for field in POINT_FIELDS:
        count, offset = _read_u32(data, offset, f"the count of points[{index}].{field}")
        if count:
            offset = _align8(offset)
            if count > (len(data) - offset) // 8:
                raise CdrError(f"points[{index}].{field}: {count} values claimed at byte "
                               f"{offset}, only {max(len(data) - offset, 0)} bytes remain")
            offset += 8 * count
        lengths.append(count)
    _, _, offset = _read_stamp(data, offset, f"points[{index}].time_from_start")
    return tuple(lengths), offset


@dataclass(frozen=True)
class TrajectoryHead:
    """What precedes the points of a serialized JointTrajectory, and the points count.

    Read without touching a point (so a request with 10⁶ points costs no more than one with
    one). ``point_count`` is the claimed count, not yet checked against the buffer;
    ``data[:points_offset]`` is the serialized header and joint names.
    """

    data: bytes
    sec: int
    nanosec: int
    frame_id: str
    joint_names: tuple[str, ...]
    point_count: int
    points_offset: int

    def empty_copy(self) -> bytes:
        """The serialized JointTrajectory with this header and joint names and no points."""
        return bytes(self.data[:self.points_offset]) + _U32.pack(0)


def read_trajectory_head(data: bytes, max_names: int | None = None,
                         max_bytes: int | None = None) -> TrajectoryHead:
    """The header, joint names and claimed points count of a serialized JointTrajectory.

    :raises CdrError: malformed or truncated before the points.
    :raises CdrLimitError: more than ``max_names`` joint names or ``max_bytes`` bytes.
    """
    data = _check_buffer(data, max_bytes)
    sec, nanosec, offset = _read_stamp(data, _HEADER_SIZE, "header.stamp")
    frame_id, offset = _read_string(data, offset, "header.frame_id")
    joint_names, offset = _read_strings(data, offset, "joint_names", max_names)
    count, offset = _read_u32(data, offset, "the count of points")
    return TrajectoryHead(data, sec, nanosec, frame_id, joint_names, count, offset - 4)


def decode_joint_trajectory(data: bytes, max_points: int | None = None,
                            max_names: int | None = None,
                            max_bytes: int | None = None,
                            head: TrajectoryHead | None = None) -> JointTrajectoryMessage:
    """The JointTrajectory in ``data``, its points as (N, k) arrays.

    ``head``: :func:`read_trajectory_head` of ``data`` when the caller has already read it
    (then ``max_names`` and ``max_bytes`` were checked there).

    The point count is checked against ``max_points`` and against the bytes that remain
    (every point needs :data:`MIN_POINT_SIZE` bytes) before any point is read. When all points
    have the same field lengths (the usual case) the points after the first share one layout
    with a fixed stride: their counts are verified and their values copied out with strided
    numpy views, without a Python loop over points. Otherwise every point is walked once.

    :raises CdrError: malformed or truncated bytes.
    :raises CdrLimitError: more than ``max_points`` points, ``max_names`` joint names or
        ``max_bytes`` bytes.
    """
    if head is None:
        head = read_trajectory_head(data, max_names, max_bytes)
    data, count, points_offset = head.data, head.point_count, head.points_offset
    sec, nanosec, frame_id, joint_names = head.sec, head.nanosec, head.frame_id, head.joint_names
    offset = points_offset + 4
    if max_points is not None and count > max_points:
        raise CdrLimitError("points", count, max_points)
    if count > (len(data) - offset) // MIN_POINT_SIZE:
        raise CdrError(f"{count} points claimed, only {len(data) - offset} bytes remain "
                       f"({MIN_POINT_SIZE} bytes per point at least)")
    time_from_start = np.empty((count, 2), dtype=np.int64)
    if count == 0:
        empty = {field: np.empty((0, 0)) for field in POINT_FIELDS}
        return JointTrajectoryMessage(sec, nanosec, frame_id, joint_names, empty,
                                      {f: np.empty(0, np.int64) for f in POINT_FIELDS},
                                      time_from_start, points_offset)
    first_lengths, second = _walk_point(data, offset, 0)
    uniform = _uniform_points(data, offset, second, count, first_lengths)
    if uniform is not None:
        fields = uniform
        lengths = {field: np.full(count, length, dtype=np.int64)
                   for field, length in zip(POINT_FIELDS, first_lengths, strict=True)}
        _read_times(data, offset, first_lengths, count, time_from_start)
    else:
        fields, lengths = _walk_points(data, offset, count, time_from_start)
    return JointTrajectoryMessage(sec, nanosec, frame_id, joint_names, fields, lengths,
                                  time_from_start, points_offset)


def _uniform_points(data, first: int, second: int, count: int, lengths) -> dict | None:
    """The field arrays if every point has ``lengths`` (None if one differs), bounds-checked.

    Points 1..N-1 all start at the same alignment as point 1 (a point whose fields are
    aligned ends at an alignment fixed by its lengths), so they share one layout and stride.
    Their counts are checked with strided views; by induction each then starts where the
    stride says.
    """
    layout0 = _point_layout(first, lengths)
    layout = _point_layout(second, lengths)
    if second + (count - 1) * layout.size > len(data):
        return None  # not room for N-1 such points: different lengths, or truncated
    if count > 1:  # checked before anything in proportion to N is allocated
        for length, count_offset in zip(lengths, layout.counts, strict=True):
            if not (_strided(data, _U4, second + count_offset, layout.size, count - 1)
                    == length).all():
                return None
    fields = {field: np.empty((count, length))
              for field, length in zip(POINT_FIELDS, lengths, strict=True)}
    for field, length, data_offset in zip(POINT_FIELDS, lengths, layout0.data, strict=True):
        if length:
            fields[field][0] = np.frombuffer(data, _F8, length, first + data_offset)
    if count == 1:
        return fields
    for field, length, data_offset in zip(POINT_FIELDS, lengths, layout.data, strict=True):
        if length:
            fields[field][1:] = _strided(data, _F8, second + data_offset, layout.size,
                                         count - 1, length)
    return fields


def _read_times(data, first: int, lengths, count: int, out: np.ndarray) -> None:
    """Fill ``out`` (N, 2) with the ``time_from_start`` of uniform points."""
    layout0 = _point_layout(first, lengths)
    out[0] = _STAMP.unpack_from(data, first + layout0.time)
    if count > 1:
        second = first + layout0.size
        layout = _point_layout(second, lengths)
        start = second + layout.time
        out[1:, 0] = _strided(data, _I4, start, layout.size, count - 1)
        out[1:, 1] = _strided(data, _U4, start + 4, layout.size, count - 1)


def _walk_points(data, offset: int, count: int, time_from_start: np.ndarray):
    """Fields and lengths of points whose lengths differ: one bounds-checked walk per point.

    Only the lengths and the offsets of the values are kept while walking (8 bytes each per
    point and field); the values of the fields whose length is the same in every point are
    then gathered in one indexing operation.
    """
    lengths = {field: np.empty(count, dtype=np.int64) for field in POINT_FIELDS}
    starts = {field: np.empty(count, dtype=np.int64) for field in POINT_FIELDS}
    for index in range(count):
        for field in POINT_FIELDS:
            length, offset = _read_u32(data, offset, f"the count of points[{index}].{field}")
            if length:
                offset = _align8(offset)
                if length > (len(data) - offset) // 8:
                    raise CdrError(f"points[{index}].{field}: {length} values claimed at byte "
                                   f"{offset}, only {max(len(data) - offset, 0)} bytes remain")
            lengths[field][index], starts[field][index] = length, offset
            offset += 8 * length
        sec, nanosec, offset = _read_stamp(data, offset, f"points[{index}].time_from_start")
        time_from_start[index] = sec, nanosec
    # Every double is 8-aligned in the payload: the buffer from byte 4 as float64 holds them all.
    doubles = np.frombuffer(data, _F8, (len(data) - _HEADER_SIZE) // 8, _HEADER_SIZE)
    fields = {}
    for field in POINT_FIELDS:
        width = int(lengths[field][0])
        if lengths[field].min() != lengths[field].max():
            fields[field] = None
        elif width == 0:
            fields[field] = np.empty((count, 0))
        else:
            first = (starts[field] - _HEADER_SIZE) // 8
            fields[field] = doubles[first[:, None] + np.arange(width)]
    return fields, lengths


def _write_points(buffer: bytearray, start: int, fields, time_from_start: np.ndarray) -> None:
    """Write N uniform points from buffer offset ``start`` (the buffer is sized and zeroed)."""
    count = len(time_from_start)
    lengths = [values.shape[1] for values in fields]
    layout0 = _point_layout(start, lengths)
    second = start + layout0.size
    layout = _point_layout(second, lengths)
    for point_start, rows, lay in ((start, slice(0, 1), layout0),
                                   (second, slice(1, count), layout)):
        points = min(rows.stop, count) - rows.start
        if points <= 0:
            continue
        for values, length, count_offset, data_offset in zip(fields, lengths, lay.counts,
                                                            lay.data, strict=True):
            _strided(buffer, _U4, point_start + count_offset, lay.size, points)[:] = length
            if length:
                _strided(buffer, _F8, point_start + data_offset, lay.size, points,
                         length)[:] = values[rows]
        _strided(buffer, _I4, point_start + lay.time, lay.size, points)[:] = \
            time_from_start[rows, 0]
        _strided(buffer, _U4, point_start + lay.time + 4, lay.size, points)[:] = \
            time_from_start[rows, 1]


def _points_size(start: int, count: int, lengths) -> int:
    """The buffer offset after N uniform points with field ``lengths`` from ``start``."""
    if count == 0:
        return start
    layout0 = _point_layout(start, lengths)
    return start + layout0.size + (count - 1) * _point_layout(start + layout0.size,
                                                              lengths).size


def _prepare_points(positions, velocities, accelerations, effort, time_from_start):
    fields = []
    count = None
    for name, values in zip(POINT_FIELDS, (positions, velocities, accelerations, effort),
                            strict=True):
        array = np.asarray(values, dtype=_F8)
        if array.ndim != 2:
            raise ValueError(f"{name} must be (N, k), got shape {array.shape}")
        if count is None:
            count = array.shape[0]
        elif array.shape[0] != count:
            raise ValueError(f"{name} has {array.shape[0]} points, positions {count}")
        fields.append(array)
    times = (np.zeros((count, 2), dtype=np.int64) if time_from_start is None
             else np.asarray(time_from_start, dtype=np.int64))
    if times.shape != (count, 2):
        raise ValueError(f"time_from_start must be ({count}, 2), got shape {times.shape}")
    if count and (times[:, 0].min() < -2**31 or times[:, 0].max() >= 2**31
                  or times[:, 1].min() < 0 or times[:, 1].max() >= 2**32):
        raise ValueError("time_from_start outside the int32 sec / uint32 nanosec range")
    return fields, times


def encode_joint_trajectory(sec: int, nanosec: int, frame_id: str, joint_names,
                            positions, velocities, accelerations, effort,
                            time_from_start=None) -> bytes:
    """The serialized JointTrajectory whose points have the rows of the (N, k) arrays.

    :param positions: (N, k) rad / m (k may be 0); likewise ``velocities``,
        ``accelerations``, ``effort`` with their own widths and the same N.
    :param time_from_start: (N, 2) integer ``sec``, ``nanosec`` (None: zeros).
    """
    fields, times = _prepare_points(positions, velocities, accelerations, effort,
                                    time_from_start)
    writer = _Writer()
    writer.stamp(sec, nanosec)
    writer.string(frame_id)
    writer.strings(joint_names)
    writer.u32(len(times))
    return _finish_points(writer.buffer, fields, times)


def _finish_points(prefix: bytearray | bytes, fields, times) -> bytes:
    start = len(prefix)
    end = _points_size(start, len(times), [values.shape[1] for values in fields])
    buffer = bytearray(end)
    buffer[:start] = prefix
    _write_points(buffer, start, fields, times)
    return bytes(buffer)


def encode_trajectory_response(request_data: bytes, request: JointTrajectoryMessage,
                               accelerations: np.ndarray, field: str = "accelerations") -> bytes:
    """The request with every point's ``field`` (N, k) replaced, serialized.

    ``field`` is ``"accelerations"`` (a forward-dynamics response) or ``"effort"`` (a
    trajectory with efforts); ``accelerations`` holds its new values. Header and joint names
    are the request's bytes; the other fields and time_from_start are the request's values.

    :raises ValueError: the request's points disagree on another field's length, or the new
        values do not have one row per point.
    """
    if field not in POINT_FIELDS:
        raise ValueError(f"{field!r} is not a point field")
    replaced, fields = field, []
    for field in POINT_FIELDS:
        values = accelerations if field == replaced else request.fields[field]
        if values is None:
            raise ValueError(f"the request's points have different {field} lengths")
        fields.append(values)
    fields, times = _prepare_points(*fields, request.time_from_start)
    prefix = bytes(request_data[:request.points_offset]) + _U32.pack(len(times))
    return _finish_points(prefix, fields, times)
