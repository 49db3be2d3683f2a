# SPDX-License-Identifier: Apache-2.0
"""Primitives of little-endian plain CDR (the ROS 2 wire and bag format) shared by the codecs.

Offsets are positions in the serialized message, the 4-byte encapsulation header included:
CDR aligns relative to the byte after it.
"""

import struct

import numpy as np

from .conversions import InvalidInput


def align(pos, n):
    """CDR alignment of ``pos`` (after the 4-byte encapsulation header) to ``n`` bytes."""
    return 4 + ((pos - 4 + n - 1) & ~(n - 1))


def cdr_string(data, pos):
    """Return ``(text, end)`` of a CDR string at ``pos`` (4-aligned relative to byte 4).

    Raises ``struct.error`` past the end of ``data`` and :class:`InvalidInput` for a string
    without its terminating NUL.
    """
    pos = 4 + ((pos - 4 + 3) & ~3)
    (n,) = struct.unpack_from('<I', data, pos)
    pos += 4
    if n == 0:
        return '', pos
    if pos + n > len(data) or data[pos + n - 1] != 0:
        raise InvalidInput('CDR string without its terminating NUL')
    return bytes(data[pos:pos + n - 1]).decode(), pos + n



def cdr_doubles(data, pos):
    """Return ``(array, end)`` of a CDR ``float64[]`` at ``pos`` (a read-only view)."""
    pos = 4 + ((pos - 4 + 3) & ~3)
    (k,) = struct.unpack_from('<I', data, pos)
    pos += 4
    if k:
        pos = 4 + ((pos - 4 + 7) & ~7)
        if pos + 8 * k > len(data):
            raise ValueError('CDR sequence runs past the message')
    return np.frombuffer(data, dtype='<f8', count=k, offset=pos), pos + 8 * k


def check_end(data, pos):
    """Raise unless the decoded fields fill the message (else: not the definition assumed)."""
    if not 0 <= len(data) - pos < 8:
        raise ValueError(f'{len(data) - pos} bytes after the decoded fields')


def pad(out, align):
    """Pad ``out`` (encapsulation header included) to ``align`` bytes after the header."""
    rem = (len(out) - 4) % align
    if rem:
        out += bytes(align - rem)


class CdrStamp:
    """``builtin_interfaces/Time`` of a decoded message."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec, nanosec):
        self.sec, self.nanosec = sec, nanosec


class CdrHeader:
    """``std_msgs/Header`` of a decoded message."""

    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp, frame_id):
        self.stamp, self.frame_id = stamp, frame_id

