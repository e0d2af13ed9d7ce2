"""The CDR codec (``ros/cdr.py``) against rclpy's own serialization as the oracle.

``rclpy.serialization.serialize_message`` / ``deserialize_message`` (the rmw_fastrtps type
support of the real message types) decide what is right: every decoded field must equal what
rclpy deserializes from the same bytes, and every encoded buffer must deserialize with rclpy to
the message it was built from. Floats are compared bit for bit (NaN payloads, signed zeros).
Malformed input must raise ``CdrError`` and nothing else.
"""

from array import array
import struct
import tracemalloc

from builtin_interfaces.msg import Duration
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.ros import cdr

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

texts = st.text(alphabet=st.characters(blacklist_characters="\x00",
                                       blacklist_categories=("Cs",)), max_size=12)
doubles = st.floats(allow_nan=True, allow_infinity=True, width=64)
int32s = st.integers(-2**31, 2**31 - 1)
uint32s = st.integers(0, 2**32 - 1)


def bits(values) -> bytes:
    """The float64 bytes of ``values`` (array('d'), numpy or list): bitwise comparison."""
    return np.asarray(values, dtype="<f8").tobytes()


def joint_state(sec, nanosec, frame_id, names, position, velocity, effort) -> JointState:
    message = JointState()
    message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
    message.header.frame_id = frame_id
    message.name = list(names)
    message.position, message.velocity, message.effort = (array("d", position),
                                                           array("d", velocity),
                                                           array("d", effort))
    return message


def assert_joint_state_equal(decoded: cdr.JointStateMessage, message: JointState) -> None:
    assert (decoded.sec, decoded.nanosec) == (message.header.stamp.sec,
                                              message.header.stamp.nanosec)
    assert decoded.frame_id == message.header.frame_id
    assert decoded.names == tuple(message.name)
    for mine, theirs in ((decoded.position, message.position),
                         (decoded.velocity, message.velocity),
                         (decoded.effort, message.effort)):
        assert bits(mine) == bits(theirs)


joint_states = st.builds(
    joint_state, int32s, uint32s, texts, st.lists(texts, max_size=8),
    st.lists(doubles, max_size=9), st.lists(doubles, max_size=9),
    st.lists(doubles, max_size=9))


# ------------------------------------------------------------------------------ JointState
@SETTINGS
@given(joint_states)
def test_joint_state_decode_matches_rclpy(message):
    data = serialize_message(message)
    decoded = cdr.JointStateDecoder().decode(data)
    assert_joint_state_equal(decoded, message)
    assert decoded.stamp_ns == message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


@SETTINGS
@given(joint_states)
def test_encode_joint_state_deserializes_to_the_same_message(message):
    data = cdr.encode_joint_state(message.header.stamp.sec, message.header.stamp.nanosec,
                                  message.header.frame_id, message.name, message.position,
                                  message.velocity, message.effort)
    assert_joint_state_equal(cdr.JointStateDecoder().decode(data), message)
    back = deserialize_message(data, JointState)
    assert back == message or bits(back.position + back.velocity + back.effort) == bits(
        message.position + message.velocity + message.effort)  # == fails on NaN only
    assert (back.name, back.header) == (message.name, message.header)


@SETTINGS
@given(joint_states, st.data())
def test_values_same_layout_gives_rclpys_values_at_the_columns(message, data):
    """After a decode, a message laid out alike: its stamp and values (floats, bit for bit)."""
    decoder = cdr.JointStateDecoder()
    decoder.decode(serialize_message(message))
    fields = (message.position, message.velocity, message.effort)
    same = joint_state(data.draw(int32s), data.draw(uint32s), message.header.frame_id,
                       message.name, *([data.draw(doubles) for _ in field] for field in fields))
    view = decoder.values_same_layout(serialize_message(same))
    count = len(message.name)
    if not count or len(message.position) != count or any(
            len(field) not in (0, count) for field in fields[1:]):
        assert view is None  # only a message the merger could take whole has a layout
        return
    names, values, sec, nanosec = view
    assert names == tuple(message.name) and (sec, nanosec) == (
        same.header.stamp.sec, same.header.stamp.nanosec)
    assert all(type(value) is float for value in values)
    sent = (same.position, same.velocity, same.effort)
    for column, field in zip(decoder.layout_columns, sent, strict=True):
        assert (column is None) == (len(field) == 0)
        if column is not None:
            assert bits(list(values[column:column + count])) == bits(list(field))
    other = joint_state(0, 0, message.header.frame_id + "x", message.name, *fields)
    assert decoder.values_same_layout(serialize_message(other)) is None  # another frame id


@settings(SETTINGS, max_examples=25)
@given(st.lists(joint_states, min_size=1, max_size=4), st.data())
def test_name_cache_gives_what_a_fresh_decoder_gives(messages, data):
    """A decoder reused over a sequence (names repeating, changing) never returns stale names."""
    sequence = [data.draw(st.sampled_from(messages)) for _ in range(8)]
    reused = cdr.JointStateDecoder()
    for message in sequence:
        assert_joint_state_equal(reused.decode(serialize_message(message)), message)
    assert reused.cache_hits + reused.cache_misses == len(sequence)


def test_name_cache_hits_for_the_same_names_and_misses_for_new_ones():
    decoder = cdr.JointStateDecoder()
    first = joint_state(1, 2, "", ["j1", "joint_two"], [0.1, 0.2], [], [])
    for _ in range(3):
        decoder.decode(cdr.encode_joint_state(1, 2, "", first.name, [0.1, 0.2]))
    assert (decoder.cache_hits, decoder.cache_misses) == (2, 1)
    # Same count and byte length, other names: must not be taken from the cache.
    other = decoder.decode(cdr.encode_joint_state(1, 2, "", ["j2", "joint_two"], [0.3, 0.4]))
    assert other.names == ("j2", "joint_two")
    assert list(other.position) == [0.3, 0.4]
    assert decoder.cache_misses == 2
    # Another frame id (the fast path's key) with the same names: still no string decoding.
    framed = decoder.decode(cdr.encode_joint_state(1, 2, "base", ["j2", "joint_two"], [0.5]))
    assert (framed.frame_id, framed.names, decoder.cache_misses) == ("base",
                                                                    ("j2", "joint_two"), 2)
    assert framed.names is other.names  # the same tuple: callers may key caches on it


def test_joint_state_arrays_are_views_of_the_received_bytes():
    message = joint_state(0, 0, "odd", ["a", "bcd", "efghi"], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0],
                          [])
    data = serialize_message(message)
    decoded = cdr.JointStateDecoder().decode(data)
    buffer = np.frombuffer(data, dtype=np.uint8)
    assert np.shares_memory(decoded.position, buffer)
    assert np.shares_memory(decoded.velocity, buffer)
    # 8-byte alignment is relative to the payload, i.e. the buffer offset is 4 mod 8.
    offset = data.index(struct.pack("<d", 1.0))
    assert offset % 8 == 4
    assert decoded.effort.size == 0 and not decoded.position.flags.writeable


@pytest.mark.parametrize("frame_id", ["", "a", "ab", "abc", "abcd", "abcde"])
@pytest.mark.parametrize("lengths", [(0, 0, 3), (2, 0, 0), (0, 1, 0), (3, 3, 3), (1, 0, 2)])
def test_joint_state_alignment_with_empty_and_mismatched_arrays(frame_id, lengths):
    """Empty arrays get no padding after their count; every frame_id length shifts them."""
    names = ["n" * (i + 1) for i in range(max(lengths))]
    values = [list(np.arange(n) + 0.5) for n in lengths]
    message = joint_state(-3, 999_999_999, frame_id, names, *values)
    data = serialize_message(message)
    assert_joint_state_equal(cdr.JointStateDecoder().decode(data), message)
    assert_joint_state_equal(
        cdr.JointStateDecoder().decode(cdr.encode_joint_state(-3, 999_999_999, frame_id,
                                                              names, *values)), message)


@SETTINGS
@given(st.lists(texts, max_size=10), texts, int32s, uint32s, st.data())
def test_joint_state_encoder_with_fixed_names(names, frame_id, sec, nanosec, data):
    encoder = cdr.JointStateEncoder(names, frame_id)
    for _ in range(2):
        effort = data.draw(st.lists(doubles, min_size=len(names), max_size=len(names)))
        back = deserialize_message(encoder.encode(sec, nanosec, np.array(effort)), JointState)
        assert back.name == names and back.header.frame_id == frame_id
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nanosec)
        assert len(back.position) == len(back.velocity) == 0
        assert bits(back.effort) == bits(effort)


def test_joint_state_encoder_refuses_a_wrong_effort_length():
    with pytest.raises(ValueError, match="2 effort values for 3 names"):
        cdr.JointStateEncoder(["a", "b", "c"]).encode(0, 0, np.zeros(2))


# ------------------------------------------------------------------------------ Float64MultiArray
@SETTINGS
@given(st.lists(st.tuples(texts, uint32s, uint32s), max_size=3), uint32s,
       st.lists(doubles, max_size=12))
def test_float64_multi_array_encoder(dims, data_offset, values):
    data = cdr.Float64MultiArrayEncoder(dims, data_offset).encode(np.array(values))
    back = deserialize_message(data, Float64MultiArray)
    expected = Float64MultiArray()
    expected.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                           for label, size, stride in dims]
    expected.layout.data_offset = data_offset
    assert back.layout == expected.layout
    assert bits(back.data) == bits(values)


def test_float64_multi_array_matches_rclpy_bytes():
    """Same bytes as rclpy apart from padding (which Fast DDS leaves uninitialised)."""
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label="rows", size=2, stride=4),
                          MultiArrayDimension(label="cols", size=2, stride=2)]
    message.data = [1.0, 2.0, 3.0, 4.0]
    ours = cdr.Float64MultiArrayEncoder([("rows", 2, 4), ("cols", 2, 2)]).encode(
        np.array([1.0, 2.0, 3.0, 4.0]))
    theirs = serialize_message(message)[:len(ours)]
    assert len(ours) == 4 + 4 + (4 + 5 + 3 + 4 + 4) * 2 + 4 + 4 + 4 + 32
    differ = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in differ)  # only padding bytes may differ


# ------------------------------------------------------------------------------ JointTrajectory
def trajectory(sec, nanosec, frame_id, names, points) -> JointTrajectory:
    message = JointTrajectory()
    message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
    message.header.frame_id = frame_id
    message.joint_names = list(names)
    for fields, (tsec, tnsec) in points:
        point = JointTrajectoryPoint(time_from_start=Duration(sec=tsec, nanosec=tnsec))
        for field, values in zip(cdr.POINT_FIELDS, fields, strict=True):
            setattr(point, field, array("d", values))
        message.points.append(point)
    return message


def assert_trajectory_equal(decoded: cdr.JointTrajectoryMessage, message: JointTrajectory):
    assert (decoded.sec, decoded.nanosec) == (message.header.stamp.sec,
                                              message.header.stamp.nanosec)
    assert decoded.frame_id == message.header.frame_id
    assert decoded.joint_names == tuple(message.joint_names)
    assert decoded.point_count == len(message.points)
    times = [(p.time_from_start.sec, p.time_from_start.nanosec) for p in message.points]
    assert decoded.time_from_start.tolist() == [list(t) for t in times]
    for field in cdr.POINT_FIELDS:
        chunks = [getattr(point, field) for point in message.points]
        lengths = [len(chunk) for chunk in chunks]
        assert decoded.lengths[field].tolist() == lengths
        if len(set(lengths)) <= 1:
            values = decoded.fields[field]
            assert values.shape == (len(chunks), lengths[0] if chunks else 0)
            assert values.flags.c_contiguous
            assert bits(values) == b"".join(bits(chunk) for chunk in chunks)
        else:
            assert decoded.fields[field] is None


def uniform_trajectories(max_points=12):
    """Trajectories whose points all have the same field lengths (each 0..4 values)."""
    @st.composite
    def build(draw):
        lengths = draw(st.tuples(*[st.integers(0, 4)] * 4))
        count = draw(st.integers(0, max_points))
        points = [(tuple(draw(st.lists(doubles, min_size=n, max_size=n)) for n in lengths),
                   (draw(int32s), draw(uint32s))) for _ in range(count)]
        return trajectory(draw(int32s), draw(uint32s), draw(texts),
                          draw(st.lists(texts, max_size=5)), points)
    return build()


ragged_points = st.lists(
    st.tuples(st.tuples(*[st.lists(doubles, max_size=3)] * 4), st.tuples(int32s, uint32s)),
    max_size=6)
ragged_trajectories = st.builds(trajectory, int32s, uint32s, texts,
                                st.lists(texts, max_size=4), ragged_points)


@SETTINGS
@given(uniform_trajectories())
def test_trajectory_decode_matches_rclpy(message):
    assert_trajectory_equal(cdr.decode_joint_trajectory(serialize_message(message)), message)


@SETTINGS
@given(ragged_trajectories)
def test_trajectory_with_different_point_lengths_matches_rclpy(message):
    assert_trajectory_equal(cdr.decode_joint_trajectory(serialize_message(message)), message)


@SETTINGS
@given(uniform_trajectories())
def test_encode_joint_trajectory_deserializes_to_the_same_message(message):
    decoded = cdr.decode_joint_trajectory(serialize_message(message))
    width = {f: decoded.fields[f] for f in cdr.POINT_FIELDS}
    data = cdr.encode_joint_trajectory(decoded.sec, decoded.nanosec, decoded.frame_id,
                                       decoded.joint_names, *width.values(),
                                       decoded.time_from_start)
    back = deserialize_message(data, JointTrajectory)
    assert_trajectory_equal(cdr.decode_joint_trajectory(serialize_message(back)), message)
    assert_trajectory_equal(cdr.decode_joint_trajectory(data), message)


@settings(SETTINGS, max_examples=40)
@given(uniform_trajectories(), st.integers(0, 5), st.data())
def test_trajectory_response_replaces_only_the_accelerations(message, width, data):
    request_data = serialize_message(message)
    request = cdr.decode_joint_trajectory(request_data)
    count = len(message.points)
    accelerations = np.array(data.draw(st.lists(doubles, min_size=count * width,
                                                max_size=count * width))).reshape(count, width)
    back = deserialize_message(cdr.encode_trajectory_response(request_data, request,
                                                              accelerations), JointTrajectory)
    for point in message.points:
        point.accelerations = array("d")
    for point, row in zip(message.points, accelerations, strict=True):
        point.accelerations = array("d", row.tolist())
    assert_trajectory_equal(cdr.decode_joint_trajectory(serialize_message(back)), message)


def test_big_trajectory_is_read_without_a_loop_and_matches_rclpy():
    count, width = 10_000, 7
    generator = np.random.default_rng(3)
    values = {field: generator.normal(size=(count, width)) for field in cdr.POINT_FIELDS}
    values["accelerations"] = np.zeros((count, 0))
    times = np.stack([np.arange(count), np.arange(count) * 1000], axis=1)
    data = cdr.encode_joint_trajectory(1, 2, "req-7", [f"j{i}" for i in range(width)],
                                       *values.values(), times)
    back = deserialize_message(data, JointTrajectory)
    assert len(back.points) == count
    assert bits(back.points[9_876].positions) == bits(values["positions"][9_876])
    assert bits(back.points[-1].effort) == bits(values["effort"][-1])
    assert back.points[999].time_from_start == Duration(sec=999, nanosec=999_000)
    decoded = cdr.decode_joint_trajectory(serialize_message(back), max_points=count)
    for field in cdr.POINT_FIELDS:
        assert bits(decoded.fields[field]) == bits(values[field])
    assert (decoded.time_from_start == times).all()


# ------------------------------------------------------------------------------ malformed input
def small_messages():
    state = cdr.encode_joint_state(5, 6, "base", ["j1", "joint_2"], [0.5, -0.5], [],
                                   [1.0, 2.0])
    points = np.arange(6.0).reshape(2, 3)
    request = cdr.encode_joint_trajectory(1, 2, "id", ["a", "bb", "ccc"], points, points,
                                          np.zeros((2, 0)), points, [[0, 1], [2, 3]])
    return state, request


def test_every_truncation_is_refused_with_a_reason():
    state, request = small_messages()
    cold, warm = cdr.JointStateDecoder(), cdr.JointStateDecoder()
    warm.decode(state)  # names and frame id cached: the fast path must check bounds too
    for end in range(len(state)):
        for decoder in (cold, warm):
            with pytest.raises(cdr.CdrError, match=r"\S"):
                decoder.decode(state[:end])
    assert warm.decode(state).names == cold.decode(state).names == ("j1", "joint_2")
    assert warm.cache_hits == 1
    for end in range(len(request)):
        with pytest.raises(cdr.CdrError, match=r"\S"):
            cdr.decode_joint_trajectory(request[:end])
    assert cdr.decode_joint_trajectory(request).point_count == 2


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
@example(b"")
@example(b"\x00\x01\x00\x00" + b"\xff" * 40)
def test_random_garbage_is_refused_or_decoded_never_crashes(garbage):
    for payload in (garbage, cdr.ENCAPSULATION + garbage):
        for decode in (cdr.JointStateDecoder(max_names=64).decode,
                       lambda d: cdr.decode_joint_trajectory(d, max_points=1000)):
            try:
                decode(payload)
            except cdr.CdrError:
                pass


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_corrupted_valid_messages_are_refused_or_decoded(data):
    """One u32 of a valid message replaced by a hostile value: CdrError or a consistent decode."""
    state, request = small_messages()
    for message in (state, request):
        at = data.draw(st.integers(4, len(message) - 4))
        value = data.draw(st.sampled_from([0, 1, 3, 7, 2**31, 2**32 - 1, 0x7FFF_FFF0]))
        corrupted = message[:at] + struct.pack("<I", value) + message[at + 4:]
        try:
            if message is state:
                decoded = cdr.JointStateDecoder().decode(corrupted)
                assert len(decoded.names) <= len(corrupted) // 4
            else:
                decoded = cdr.decode_joint_trajectory(corrupted)
                assert decoded.point_count <= len(corrupted) // cdr.MIN_POINT_SIZE
        except cdr.CdrError:
            pass


@pytest.mark.parametrize("field_offset, reason", [
    (20, "names: 4294967295 strings claimed"),
])
def test_huge_name_count_is_refused_without_allocating(field_offset, reason):
    data = bytearray(cdr.encode_joint_state(0, 0, "", ["a"], [1.0]))
    data[field_offset:field_offset + 4] = struct.pack("<I", 2**32 - 1)
    with pytest.raises(cdr.CdrError, match=reason):
        cdr.JointStateDecoder().decode(bytes(data))


def test_hostile_counts_allocate_nothing_in_proportion():
    """Counts of 2**32-1 points / values / bytes are refused before anything big exists."""
    names = cdr.encode_joint_trajectory(0, 0, "", ["a"], np.zeros((0, 1)), np.zeros((0, 0)),
                                        np.zeros((0, 0)), np.zeros((0, 0)))
    huge_points = names[:-4] + struct.pack("<I", 2**32 - 1) + bytes(200)
    one_point = cdr.encode_joint_trajectory(0, 0, "", ["a"], np.zeros((1, 1)),
                                            np.zeros((1, 0)), np.zeros((1, 0)),
                                            np.zeros((1, 0)))
    offset = one_point.index(struct.pack("<I", 1), len(names))  # the positions count
    huge_values = (one_point[:offset] + struct.pack("<I", 2**32 - 1) + one_point[offset + 4:])
    # Many points of many values each: room for neither; N × k must not be allocated.
    square = bytearray(cdr.encode_joint_trajectory(
        0, 0, "", ["a"], np.zeros((2, 5000)), np.zeros((2, 0)), np.zeros((2, 0)),
        np.zeros((2, 0))))
    square[len(names) - 4:len(names)] = struct.pack("<I", (len(square) - len(names)) // 24)
    tracemalloc.start()
    try:
        for data, reason in ((huge_points, "4294967295 points claimed"),
                             (huge_values, "4294967295 values claimed"),
                             (bytes(square), "truncated at byte")):
            with pytest.raises(cdr.CdrError, match=reason):
                cdr.decode_joint_trajectory(data)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000  # bytes; the inputs are < 100 kB, N × k would be > 100 MB


def test_limits_are_checked_before_decoding():
    _, request = small_messages()
    with pytest.raises(cdr.CdrLimitError, match="2 points, more than the limit of 1") as error:
        cdr.decode_joint_trajectory(request, max_points=1)
    assert (error.value.what, error.value.count, error.value.limit) == ("points", 2, 1)
    with pytest.raises(cdr.CdrLimitError, match="bytes"):
        cdr.decode_joint_trajectory(request, max_bytes=len(request) - 1)
    with pytest.raises(cdr.CdrLimitError, match="3 joint_names"):
        cdr.decode_joint_trajectory(request, max_names=2)
    many = cdr.encode_joint_state(0, 0, "", [f"j{i}" for i in range(100)], np.zeros(100))
    with pytest.raises(cdr.CdrLimitError, match="100 names, more than the limit of 99"):
        cdr.JointStateDecoder(max_names=99).decode(many)
    with pytest.raises(cdr.CdrLimitError, match="bytes"):
        cdr.JointStateDecoder(max_bytes=100).decode(many)


@pytest.mark.parametrize("name_bytes, reason", [
    (b"\xff\xfe", "not UTF-8"),
    (b"a\x00", "contains a NUL"),
])
def test_bad_strings_are_refused(name_bytes, reason):
    raw = name_bytes + b"\x00"
    data = (cdr.ENCAPSULATION + struct.pack("<iI", 0, 0) + struct.pack("<I", 1) + b"\x00"
            + bytes(3) + struct.pack("<II", 1, len(raw)) + raw)
    data += bytes(-len(data) % 4) + bytes(12)  # pad, then three empty arrays
    with pytest.raises(cdr.CdrError, match=reason):
        cdr.JointStateDecoder().decode(data)


def test_unterminated_string_and_wrong_encapsulation_are_refused():
    good = cdr.encode_joint_state(0, 0, "ab", ["j"], [0.0])
    unterminated = bytearray(good)
    unterminated[18] = ord("x")  # the NUL of "ab" (its length 3 at byte 12)
    with pytest.raises(cdr.CdrError, match="not NUL-terminated"):
        cdr.JointStateDecoder().decode(bytes(unterminated))
    for header in (b"\x00\x00\x00\x00", b"\x00\x07\x00\x00", b"\x01\x01\x00\x00"):
        with pytest.raises(cdr.CdrError, match="not little-endian plain CDR"):
            cdr.JointStateDecoder().decode(header + good[4:])
    with pytest.raises(TypeError):
        cdr.JointStateDecoder().decode("not bytes")
