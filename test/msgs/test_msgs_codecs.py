# SPDX-License-Identifier: Apache-2.0
"""The hand-written CDR codecs of dynamic_predictor.msgs against rclpy, and fuzzed.

Every decoder reads what rclpy's own deserializer reads (bit-exact), from the bytes rosbags
writes into bags (exact lengths) and from the bytes rclpy serializes (which end in the
unwritten slack of its size estimate); every encoder's bytes deserialize in rclpy to the
message they stand for. The fuzz tests damage the exact bytes of seeded random messages:
a cut at every byte, appended bytes, every 4-aligned word set to a length past the end or
one more than it was, strings without their NUL, other encapsulation headers, random byte
flips. Each damage must raise :class:`MalformedMessage` with a text that names the type and
what is wrong -- never an IndexError/struct.error, never a wrong value: where the decoder
returns a message, it equals rclpy's deserialization of the same damaged bytes; where rclpy
reads a message and the decoder refuses it, the reason is one where the decoder is stricter
than rclpy on purpose (a string without its NUL or not UTF-8, bytes after the last field).
tf2_msgs has no rclpy wheel here: TFMessage is compared with rosbags' deserializer.
"""

import array
import dataclasses
import re
import struct

import numpy as np
import pytest

from dynamic_predictor.msgs.cdr import MalformedMessage
from dynamic_predictor.msgs.codecs import (FastJointCommand, Float64MultiArrayDecoder,
                                           JointStateDecoder, JointStateEncoder,
                                           JointTrajectoryDecoder, OdometryDecoder,
                                           OdometryEncoder, PredictionErrorEncoder,
                                           TFMessageDecoder, odometry_fields_from_cdr)
from dynamic_predictor.replay.reader import make_typestore
from dynamic_predictor.replay.writer import (float64_multi_array_msg, joint_command_msg,
                                             joint_state_msg, joint_trajectory_msg, odometry_msg,
                                             tf_message_msg, transform_stamped)

STORE = make_typestore()
#: the refusals where a decoder is stricter than rclpy, which reads these bytes: a string
#: without its NUL (rclpy takes the last byte as a character), with a NUL inside (rclpy cuts
#: it there), bytes after the last field (ignored), and a sequence length past the end inside
#: a nested message (rosidl_typesupport_fastrtps_c drops the nested failure: a
#: Float64MultiArray whose layout.dim count runs past the end deserializes as empty)
STRICTER = re.compile(r'without its terminating NUL|with a NUL before its end|is not UTF-8|'
                      r'bytes after the last field|^\w+: \S*[.[]\S*: \d+ elements of ')
#: the refusals of data cut short
TRUNCATED = re.compile(r'the message ends inside|runs? past the end|shorter than the 4-byte')


def _word(rng, prefix):
    return prefix + ''.join(rng.choice(list('abcdefgh'), size=int(rng.integers(0, 9))))


def _arrays(rng, n, count):
    """``count`` float arrays of 0 or ``n`` entries (empty ones shift the alignment)."""
    return [rng.normal(size=int(rng.choice([0, n]))) for _ in range(count)]


def _stamp_ns(rng):
    return int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))


def make_joint_state(rng):
    n = int(rng.integers(0, 5))
    names = [_word(rng, f'j{i}_') for i in range(n)]
    pos, vel, eff = _arrays(rng, n, 3)
    msg = joint_state_msg(STORE, _stamp_ns(rng), names, rng.normal(size=n), vel, eff)
    msg.header.frame_id = _word(rng, 'F')
    return msg


def make_joint_command(rng):
    n = int(rng.integers(0, 5))
    names = [_word(rng, f'j{i}_') for i in range(n)]
    msg = joint_command_msg(STORE, _stamp_ns(rng), names, *_arrays(rng, n, 5))
    msg.header.frame_id = _word(rng, 'F')
    return msg


def make_odometry(rng):
    msg = odometry_msg(STORE, _stamp_ns(rng), rng.normal(size=7), rng.normal(size=6),
                       frame_id=_word(rng, 'F'), child_frame_id=_word(rng, 'C'))
    msg.pose.covariance[:] = rng.normal(size=36)
    msg.twist.covariance[:] = rng.normal(size=36)
    return msg


def make_joint_trajectory(rng):
    n = int(rng.integers(0, 4))
    names = [_word(rng, f'j{i}_') for i in range(n)]
    points = [(float(rng.uniform(0, 3)), *_arrays(rng, n, 4))
              for _ in range(int(rng.integers(0, 4)))]
    msg = joint_trajectory_msg(STORE, _stamp_ns(rng), names, points)
    msg.header.frame_id = _word(rng, 'F')
    return msg


def make_float64_multi_array(rng):
    labels = [_word(rng, f'L{i}') for i in range(int(rng.integers(0, 3)))]
    msg = float64_multi_array_msg(STORE, rng.normal(size=int(rng.integers(0, 6))), labels)
    msg.layout.data_offset = int(rng.integers(0, 5))
    return msg


def make_tf_message(rng):
    return tf_message_msg(STORE, [
        transform_stamped(STORE, _stamp_ns(rng), _word(rng, 'P'), _word(rng, 'C'),
                          rng.normal(size=7)) for _ in range(int(rng.integers(0, 4)))])


def _rclpy_class(name):
    if name == 'tf2_msgs/msg/TFMessage':
        return None
    import importlib
    pkg, _, cls = name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


@dataclasses.dataclass
class Codec:
    """A decoder under test: its ROS type, the name in its errors, a message factory."""

    type_name: str
    label: str
    decoder: object
    make: object

    def reference(self, data):
        """rclpy's deserialization of ``data`` (rosbags' for types rclpy lacks here)."""
        cls = _rclpy_class(self.type_name)
        if cls is None:
            return STORE.deserialize_cdr(data, self.type_name)
        from rclpy.serialization import deserialize_message
        return deserialize_message(data, cls)


CODECS = [Codec('sensor_msgs/msg/JointState', 'JointState', JointStateDecoder,
                make_joint_state),
          Codec('dynamic_predictor_interfaces/msg/JointCommand', 'JointCommand',
                lambda: JointStateDecoder(FastJointCommand), make_joint_command),
          Codec('nav_msgs/msg/Odometry', 'Odometry', OdometryDecoder, make_odometry),
          Codec('trajectory_msgs/msg/JointTrajectory', 'JointTrajectory',
                JointTrajectoryDecoder, make_joint_trajectory),
          Codec('std_msgs/msg/Float64MultiArray', 'Float64MultiArray',
                Float64MultiArrayDecoder, make_float64_multi_array),
          Codec('tf2_msgs/msg/TFMessage', 'TFMessage', TFMessageDecoder, make_tf_message)]
IDS = [c.label for c in CODECS]


def _fields(msg):
    if hasattr(msg, 'get_fields_and_field_types'):
        return list(msg.get_fields_and_field_types())
    return [f.name for f in dataclasses.fields(msg) if not f.name.startswith('__')]


def same(ref, got, path='msg'):
    """Assert that the decoded ``got`` has every field of the message ``ref``, bit-exact."""
    if isinstance(got, tuple):       # Float64MultiArrayDecoder's (label, size, stride)
        assert got == (ref.label, ref.size, ref.stride), path
    elif hasattr(ref, 'get_fields_and_field_types') or dataclasses.is_dataclass(ref):
        for f in _fields(ref):
            same(getattr(ref, f), getattr(got, f), f'{path}.{f}')
    elif isinstance(ref, (array.array, np.ndarray)):
        assert np.asarray(got).dtype == np.float64, path
        assert np.asarray(ref, dtype='<f8').tobytes() == np.asarray(got).tobytes(), path
    elif isinstance(ref, list):
        assert len(ref) == len(got), path
        for i, (r, g) in enumerate(zip(ref, got)):
            same(r, g, f'{path}[{i}]')
    elif isinstance(ref, float):
        assert struct.pack('<d', ref) == struct.pack('<d', got), path
    else:
        assert ref == got, path


def _refused(exc, codec):
    """The error text of a refusal, checked to name the message type."""
    text = str(exc.value if hasattr(exc, 'value') else exc)
    assert text.startswith(f'{codec.label}: '), text
    return text


def decode_or_refuse(codec, decode, data):
    """Decode damaged ``data``: a refusal, or the same message as the reference reads.

    Returns the refusal's text ('' when decoded). A decoder that returns a message where
    the reference fails, returns a different message, or raises anything but
    MalformedMessage fails the test.
    """
    try:
        want = codec.reference(data)
    except Exception:                    # rclpy's RMWError, rosbags' errors
        want = None
    try:
        got = decode(data)
    except MalformedMessage as exc:
        text = _refused(exc, codec)
        assert want is None or STRICTER.search(text), (text, data.hex())
        return text
    assert got is not None, 'declined a little-endian message'
    assert want is not None, f'decoded what the reference refuses: {data.hex()}'
    same(want, got)
    return ''


def _samples(codec, count, seed):
    rng = np.random.default_rng(seed)
    return [bytes(STORE.serialize_cdr(codec.make(rng), codec.type_name))
            for _ in range(count)]


# ------------------------------------------------------------------------------------------
# round trips
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_decoders_read_what_the_reference_reads(codec):
    """Exact bytes (rosbags, the bag writer) and rclpy's own bytes (with their slack)."""
    decode = codec.decoder()
    for data in _samples(codec, 60, 1):
        ref = codec.reference(data)
        same(ref, decode(data))
        if _rclpy_class(codec.type_name) is not None:
            from rclpy.serialization import serialize_message
            own = serialize_message(ref)
            assert len(own) >= len(data)       # rclpy's size estimate: never less
            same(ref, decode(own))


@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_decoders_decline_other_encodings(codec):
    """Big-endian and XCDR2 payloads are declined (None): the full deserializer reads them."""
    decode = codec.decoder()
    data = _samples(codec, 1, 2)[0]
    big = bytes(STORE.serialize_cdr(codec.make(np.random.default_rng(2)), codec.type_name,
                                    little_endian=False))
    assert decode(big) is None
    for ident in (0x03, 0x07, 0x09):
        assert decode(bytes([0, ident]) + data[2:]) is None
    for head in (b'\x01\x01', b'\x00\x10', b'\xff\xff'):
        with pytest.raises(MalformedMessage) as exc:
            decode(head + data[2:])
        assert 'is not an encapsulation identifier' in _refused(exc, codec)


def test_odometry_fields_equal_the_decoder():
    from rclpy.serialization import deserialize_message
    from nav_msgs.msg import Odometry
    codec = CODECS[2]
    for data in _samples(codec, 20, 3):
        ref = deserialize_message(data, Odometry)
        sec, nanosec, frame_id, child, pose, twist = odometry_fields_from_cdr(data)
        p, o = ref.pose.pose.position, ref.pose.pose.orientation
        lin, ang = ref.twist.twist.linear, ref.twist.twist.angular
        assert (sec, nanosec, frame_id, child) == (ref.header.stamp.sec,
                                                   ref.header.stamp.nanosec,
                                                   ref.header.frame_id, ref.child_frame_id)
        assert pose == (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        assert twist == (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
        with pytest.raises(MalformedMessage, match='^Odometry: the message ends inside'):
            odometry_fields_from_cdr(data[:-1])


def test_encoders_round_trip_through_rclpy():
    """Each encoder's bytes deserialize in rclpy to the message, and decode back alike."""
    from rclpy.serialization import deserialize_message
    from dynamic_predictor_interfaces.msg import PredictionError
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    rng = np.random.default_rng(4)
    for _ in range(40):
        n = int(rng.integers(0, 6))
        names = [_word(rng, 'j') for _ in range(n)]
        frame = _word(rng, '')
        sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
        arrays = _arrays(rng, n, 3)
        data = JointStateEncoder(names)(sec, nanosec, frame, *arrays)
        ref = deserialize_message(data, JointState)
        assert (ref.header.stamp.sec, ref.header.stamp.nanosec) == (sec, nanosec)
        assert ref.header.frame_id == frame and list(ref.name) == names
        for got, want in zip((ref.position, ref.velocity, ref.effort), arrays):
            assert np.asarray(got).tobytes() == want.tobytes()
        same(ref, JointStateDecoder()(data))

        pose, twist = rng.normal(size=7), rng.normal(size=6)
        child = _word(rng, '')
        data = OdometryEncoder(frame, child)(sec, nanosec, pose, twist)
        ref = deserialize_message(data, Odometry)
        assert ref.child_frame_id == child and ref.header.frame_id == frame
        p, o = ref.pose.pose.position, ref.pose.pose.orientation
        assert [p.x, p.y, p.z, o.x, o.y, o.z, o.w] == pose.tolist()
        assert [ref.twist.twist.linear.x, ref.twist.twist.angular.z] == [twist[0], twist[5]]
        same(ref, OdometryDecoder()(data))

        offsets = [int(x) for x in rng.integers(0, 3 * 10**9, size=n)]
        eq, ev = rng.uniform(0, 1e-3, size=n), rng.uniform(0, 1e-1, size=n)
        data = PredictionErrorEncoder()(sec, nanosec, frame, offsets, eq, ev)
        ref = deserialize_message(data, PredictionError)
        assert [d.sec * 10**9 + d.nanosec for d in ref.time_from_start] == offsets
        assert np.asarray(ref.position_error).tobytes() == eq.tobytes()
        assert np.asarray(ref.velocity_error).tobytes() == ev.tobytes()


# ------------------------------------------------------------------------------------------
# fuzz: each damage gets the clear error, never a wrong message
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_every_truncation_is_refused(codec):
    decode = codec.decoder()
    for data in _samples(codec, 12, 5):
        decode(data)                    # (the name caches hold this message's names)
        for cut in range(len(data)):
            with pytest.raises(MalformedMessage) as exc:
                decode(data[:cut])
            assert TRUNCATED.search(_refused(exc, codec)), (cut, str(exc.value))


def _padding_allowed(data, extra, slack):
    """Whether ``extra`` appended bytes are padding a decoder must accept (cdr.finish)."""
    if extra == slack:                   # the unwritten end of rclpy's size estimate
        return True
    fill = extra - slack if extra > slack else extra
    return fill < 4 and (len(data) + extra) % 4 == 0      # RTPS: to a multiple of 4


@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_trailing_bytes_are_refused(codec):
    rng = np.random.default_rng(6)
    decode = codec.decoder()
    cls = _rclpy_class(codec.type_name)
    for data in _samples(codec, 20, 6):
        if cls is not None:
            from rclpy.serialization import serialize_message
            slack = len(serialize_message(codec.reference(data))) - len(data)
        else:
            slack = 0
        for extra in range(1, 25):
            damaged = data + rng.integers(0, 256, size=extra, dtype=np.uint8).tobytes()
            if _padding_allowed(data, extra, slack):
                same(codec.reference(data), decode(damaged))
                continue
            with pytest.raises(MalformedMessage) as exc:
                decode(damaged)
            assert f'{extra} bytes after the last field' in _refused(exc, codec)


@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_corrupted_lengths_are_refused(codec):
    """Every 4-aligned word set to the message length (past the end) and to one more.

    Where the reference refuses a word past the end (a length field), the decoder refuses
    it as running past the end; elsewhere both read the same message (or the decoder
    refuses for a stricter reason).
    """
    decode = codec.decoder()
    lengths = 0
    for data in _samples(codec, 6, 7):
        for pos in range(4, len(data) - 3, 4):
            (word,) = struct.unpack_from('<I', data, pos)
            for value in (len(data), word + 1):
                damaged = bytearray(data)
                struct.pack_into('<I', damaged, pos, value)
                text = decode_or_refuse(codec, decode, bytes(damaged))
                if value == len(data) and text and not STRICTER.search(text):
                    assert TRUNCATED.search(text), text
                    lengths += 1
    assert lengths > 0


def _strings(data, msg):
    """Offsets of the length fields of the message's non-empty strings (found by content)."""
    found = []
    texts = []

    def walk(m):
        if isinstance(m, str):
            texts.append(m)
        elif isinstance(m, list):
            for x in m:
                walk(x)
        elif dataclasses.is_dataclass(m):
            for f in _fields(m):
                walk(getattr(m, f))
    walk(msg)
    for text in texts:
        if text:
            raw = text.encode()
            pos = data.find(struct.pack('<I', len(raw) + 1) + raw + b'\0')
            assert pos >= 4
            found.append((pos, len(raw)))
    return found


@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_strings_without_their_nul_are_refused(codec):
    rng = np.random.default_rng(8)
    decode = codec.decoder()
    checked = 0
    for _ in range(20):
        msg = codec.make(rng)
        data = bytes(STORE.serialize_cdr(msg, codec.type_name))
        for pos, n in _strings(data, msg):
            end = pos + 4 + n                    # the NUL
            replaced = data[:end] + b'x' + data[end + 1:]
            removed = bytearray(data[:end] + data[end + 1:])
            struct.pack_into('<I', removed, pos, n)      # the length without the NUL
            for damaged in (replaced, bytes(removed)):
                with pytest.raises(MalformedMessage) as exc:
                    decode(damaged)
                assert 'string without its terminating NUL' in _refused(exc, codec)
            checked += 1
    assert checked > 20


@pytest.mark.parametrize('codec', CODECS, ids=IDS)
def test_random_byte_flips_decode_as_the_reference_or_are_refused(codec):
    rng = np.random.default_rng(9)
    decode = codec.decoder()
    outcomes = {'decoded': 0, 'refused': 0}
    for data in _samples(codec, 25, 10):
        for _ in range(40):
            damaged = bytearray(data)
            for pos in rng.integers(2, len(data), size=int(rng.integers(1, 4))):
                damaged[pos] ^= int(rng.integers(1, 256))
            if damaged[1] != 1:
                damaged[1] = 1                   # (other encodings: declined, tested above)
            text = decode_or_refuse(codec, decode, bytes(damaged))
            outcomes['refused' if text else 'decoded'] += 1
    assert min(outcomes.values()) > 0, outcomes
