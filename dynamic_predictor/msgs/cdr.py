# SPDX-License-Identifier: Apache-2.0
"""Primitives of little-endian plain CDR (the ROS 2 wire and bag format) for the codecs.

A serialized message is a 4-byte encapsulation header (``00 01``: plain CDR, little-endian)
and the CDR stream; offsets here count from the first byte of the header, and CDR aligns
each primitive to its size relative to the byte after the header. :class:`CdrReader` reads
one message with every length checked against the bytes there are, raising
:class:`MalformedMessage` (naming the message type, the field and what is wrong) instead of
an ``IndexError``/``struct.error`` or a silently shortened value; the ``put_*`` functions
write the same primitives.
"""

import struct

import numpy as np

from .conversions import InvalidInput

#: the encapsulation header of plain little-endian CDR (the only encoding the codecs read)
CDR_LE = b'\x00\x01\x00\x00'
#: the other encapsulation identifiers of RTPS serialized payloads (big-endian CDR;
#: parameter lists; XCDR2, which aligns 8-byte primitives to 4): declined, a full
#: deserializer reads them
_DECLINED_IDS = frozenset((0x00, 0x02, 0x03, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b))

_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


class MalformedMessage(InvalidInput):
    """A serialized message that does not parse; the text names the type and what is wrong."""


def align(pos, n):
    """CDR alignment of ``pos`` (after the 4-byte encapsulation header) to ``n`` bytes."""
    return 4 + ((pos - 4 + n - 1) & ~(n - 1))


class CdrStamp:
    """``builtin_interfaces/Time`` (or ``Duration``) of a decoded message."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec, nanosec):
        self.sec, self.nanosec = sec, nanosec


class CdrHeader:
    """``std_msgs/Header`` of a decoded message."""

    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp, frame_id):
        self.stamp, self.frame_id = stamp, frame_id


class CdrReader:
    """Bounds-checked reader of one serialized message (little-endian plain CDR).

    ``CdrReader.open(data, what)`` checks the encapsulation header and returns a reader at
    the first field, or None for another encoding (big-endian, XCDR2: the caller's full
    deserializer reads those); ``what`` (e.g. ``'JointState'``) starts every error text.
    Each read advances ``pos``; :meth:`finish` checks that nothing but padding follows the
    last field.

    Raises
    ------
    MalformedMessage
        From any method, on data that does not hold what the definition says: the message
        ends inside a field, a sequence or string length runs past the end, a string lacks
        its terminating NUL, holds another NUL or is not UTF-8, bytes follow the last field,
        or the encapsulation header is short or of an encoding not read here.
    """

    __slots__ = ('data', 'pos', 'size', 'what', 'slack')

    def __init__(self, data, what, pos=4):
        self.data, self.what, self.pos, self.size = data, what, pos, len(data)
        self.slack = 0

    @classmethod
    def open(cls, data, what):
        """Return a reader after the encapsulation header, or None for another encoding."""
        if len(data) < 4:
            raise MalformedMessage(f'{what}: {len(data)} bytes, shorter than the 4-byte '
                                   'encapsulation header')
        if data[0] == 0:
            if data[1] == 1:
                return cls(data, what)
            if data[1] in _DECLINED_IDS:
                return None
        raise MalformedMessage(f'{what}: {bytes(data[0:2]).hex()} is not an encapsulation '
                               'identifier of serialized ROS messages')

    def error(self, text):
        """Return the :class:`MalformedMessage` ``'<what>: <text>'``."""
        return MalformedMessage(f'{self.what}: {text}')

    def _need(self, pos, n, field):
        if pos + n > self.size:
            raise self.error(f'the message ends inside {field} (byte {pos} + {n} of '
                             f'{self.size})')

    def uint32(self, field):
        """Read a ``uint32`` (4-aligned)."""
        pos = 4 + ((self.pos - 1) & ~3)                          # align(pos, 4)
        if pos + 4 > self.size:
            self._need(pos, 4, field)
        self.pos = pos + 4
        return _U32.unpack_from(self.data, pos)[0]

    def stamp(self, field):
        """Read a ``builtin_interfaces/Time`` or ``Duration`` as a :class:`CdrStamp`."""
        pos = align(self.pos, 4)
        self._need(pos, 8, field)
        self.pos = pos + 8
        return CdrStamp(*_STAMP.unpack_from(self.data, pos))

    def length(self, field, item_size):
        """Read a sequence length whose ``item_size``-byte items must fit in the message."""
        k = self.uint32(field)
        if k * item_size > self.size - self.pos:
            raise self.error(f'{field}: {k} elements of at least {item_size} bytes run past '
                             f'the end of the message (byte {self.pos} of {self.size})')
        return k

    def string(self, field):
        """Read a ``string`` (length with its NUL, the bytes, the NUL)."""
        n = self.uint32(field)
        pos = self.pos
        if n == 0:     # (not written by ROS 2 serializers, which count the NUL; read as '')
            return ''
        if n > self.size - pos:
            raise self.error(f'{field}: a string of {n} bytes runs past the end of the '
                             f'message (byte {pos} of {self.size})')
        data = self.data
        if data[pos + n - 1] != 0:
            raise self.error(f'{field}: string without its terminating NUL')
        raw = bytes(data[pos:pos + n - 1])
        if b'\0' in raw:                        # (C readers would cut the string there)
            raise self.error(f'{field}: string with a NUL before its end')
        self.pos = pos + n
        try:
            return raw.decode()
        except UnicodeDecodeError as exc:
            raise self.error(f'{field}: string is not UTF-8 ({exc.reason} at byte '
                             f'{pos + exc.start})') from None

    def strings(self, field):
        """Read a ``string[]``."""
        return [self.string(f'{field}[{i}]') for i in range(self.length(field, 4))]

    def header(self, field='header'):
        """Read a ``std_msgs/Header`` as a :class:`CdrHeader`."""
        stamp = self.stamp(f'{field}.stamp')
        return CdrHeader(stamp, self.string(f'{field}.frame_id'))

    def doubles(self, field):
        """Read a ``float64[]`` as a read-only array viewing the message bytes."""
        # (the hot path of 1 kHz joint states: uint32, length and slack checks written out)
        data, size = self.data, self.size
        pos = 4 + ((self.pos - 1) & ~3)                          # align(pos, 4)
        if pos + 4 > size:
            self._need(pos, 4, field)
        (k,) = _U32.unpack_from(data, pos)
        start = pos + 4
        if k:
            if 8 * k > size - start:
                raise self.error(f'{field}: {k} elements of at least 8 bytes run past the '
                                 f'end of the message (byte {start} of {size})')
            pos = 4 + ((start + 3) & ~7)                         # align(start, 8)
            self._need(pos, 8 * k, field)
        else:
            pos = start
        est = start + self.slack                                  # (see _track_slack)
        self.slack += 4 + ((est + 3) & ~7) - est - (pos - start)
        self.pos = pos + 8 * k
        return np.frombuffer(data, dtype='<f8', count=k, offset=pos)

    def fixed_doubles(self, n, field):
        """Skip ``n`` consecutive ``float64`` (8-aligned); return the offset of the first."""
        start = self.pos
        pos = align(start, 8)
        self._need(pos, 8 * n, field)
        self._track_slack(start, pos)
        self.pos = pos + 8 * n
        return pos

    def _track_slack(self, start, pos):
        # rclpy's serialize_message sizes the message by the type support's estimate, which
        # pads every float64 field to 8 at its own running offset, also before an empty
        # sequence (where nothing is written); the bytes it did not write stay at the end.
        est = start + self.slack
        self.slack += (align(est, 8) - est) - (pos - start)

    def finish(self):
        """Raise unless only padding follows the last field.

        Padding: the unwritten slack of rclpy's size estimate (:meth:`_track_slack`), and
        up to 3 bytes that fill the message to a multiple of 4 (RTPS serialized payloads).
        """
        rest = self.size - self.pos
        if rest == 0 or rest == self.slack:
            return
        pad4 = rest - self.slack if rest > self.slack else rest
        if pad4 < 4 and self.size % 4 == 0:
            return
        raise self.error(f'{rest} bytes after the last field (another definition of the '
                         'type, or damage)')


class StringListCache:
    """Read a ``string[]`` that repeats from message to message (the joint names) once.

    :meth:`read` compares the bytes at the reader's position with those of the list last
    decoded and reuses its strings when they are equal (a 1 kHz stream repeats its names).
    """

    __slots__ = ('_bytes', '_names')

    def __init__(self):
        self._bytes = None
        self._names = None

    def read(self, reader, field):
        """Return the ``string[]`` at ``reader`` as a new list (``reader`` advances)."""
        start = align(reader.pos, 4)
        cached = self._bytes
        if cached is not None and reader.data[start:start + len(cached)] == cached:
            reader.pos = start + len(cached)
            return list(self._names)
        names = reader.strings(field)
        self._bytes, self._names = bytes(reader.data[start:reader.pos]), names
        return list(names)


def message_start():
    """Return a new serialized message: the little-endian CDR encapsulation header."""
    return bytearray(CDR_LE)


def pad(out, n):
    """Pad ``out`` (encapsulation header included) with zeros to ``n``-byte alignment."""
    rem = (len(out) - 4) % n
    if rem:
        out += bytes(n - rem)


def put_string(out, text):
    """Append a ``string``."""
    raw = text.encode()
    pad(out, 4)
    out += _U32.pack(len(raw) + 1)
    out += raw
    out += b'\0'


def put_header(out, sec, nanosec, frame_id):
    """Append a ``std_msgs/Header``."""
    pad(out, 4)
    out += _STAMP.pack(sec, nanosec)
    put_string(out, frame_id)


def put_doubles(out, values):
    """Append a ``float64[]`` of ``values``."""
    arr = np.asarray(values, dtype='<f8').reshape(-1)
    pad(out, 4)
    out += _U32.pack(arr.size)
    if arr.size:
        pad(out, 8)
        out += arr.tobytes()
