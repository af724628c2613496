"""
Exact little-endian CDR for JointState, String and the instruments' stamped messages.

sensor_msgs/msg/JointState, std_msgs/msg/String, and any message of a ``std_msgs/Header``
followed by fixed-size fields (:func:`encode_stamped`, :func:`decode_stamped`): each
measurement type (:mod:`rvcal_ros.measurement`) lays out its own message with them.

More in docs/modules.md, ``rvcal_ros/bag/cdr.py``.
"""
from __future__ import annotations

import struct
from typing import NamedTuple, Sequence

import numpy as np

from ..errors import CdrError

ENCAPSULATION = b'\x00\x01\x00\x00'
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


class MeasurementMsg(NamedTuple):
    stamp_ns: int
    frame_id: str
    value: tuple                # every field after the header, in order (as sent)


class JointStateMsg(NamedTuple):
    stamp_ns: int
    frame_id: str
    names: tuple
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


# ----------------------------------------------------------------------------- encode
class _Out:
    """Growing buffer; offsets are counted from after the encapsulation header."""

    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def string(self, s: str) -> None:
        raw = s.encode('utf-8')
        if b'\x00' in raw:
            raise CdrError('string contains a NUL character')
        self.u32(len(raw) + 1)
        self.buf += raw + b'\x00'

    def f64_array(self, values) -> None:
        arr = np.ascontiguousarray(values, dtype='<f8').reshape(-1)
        self.u32(arr.size)
        if arr.size:
            self.align(8)
            self.buf += arr.tobytes()


def _split_stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        raise CdrError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time')
    return sec, nsec


def encode_joint_state(stamp_ns: int, names: Sequence[str], position,
                       velocity=(), effort=(), frame_id: str = '') -> bytes:
    """CDR bytes of a sensor_msgs/msg/JointState."""
    out = _Out()
    out.buf += _STAMP.pack(*_split_stamp(stamp_ns))
    out.string(frame_id)
    out.u32(len(names))
    for name in names:
        out.string(name)
    out.f64_array(position)
    out.f64_array(velocity)
    out.f64_array(effort)
    return bytes(out.buf)


def encode_string(s: str) -> bytes:
    """CDR bytes of a std_msgs/msg/String."""
    out = _Out()
    out.string(s)
    return bytes(out.buf)


def _header(out: '_Out', stamp_ns: int, frame_id: str) -> None:
    out.buf += _STAMP.pack(*_split_stamp(stamp_ns))
    out.string(frame_id)


def encode_stamped(stamp_ns: int, frame_id: str, parts, values) -> bytes:
    """
    CDR bytes of a message of a ``std_msgs/Header`` and fixed-size fields.

    ``parts``: ``(struct format, alignment)`` in order, ``values`` every field of every
    part; e.g. a geometry_msgs/msg/PointStamped is ``[('<3d', 8)]``, ``(x, y, z)``. What
    an instrument's messages are made of (each measurement type lays out its own).
    """
    out = _Out()
    _header(out, stamp_ns, frame_id)
    values = list(values)
    for fmt, align in parts:
        n = len(struct.unpack(fmt, bytes(struct.calcsize(fmt))))
        out.align(align)
        out.buf += struct.pack(fmt, *values[:n])
        values = values[n:]
    return bytes(out.buf)


# ----------------------------------------------------------------------------- decode
class _In:
    """Bounds-checked reader over one message; offsets are absolute in ``data``."""

    def __init__(self, data, what: str):
        self.data = bytes(data) if not isinstance(data, bytes) else data
        self.what = what
        if len(self.data) < 4:
            raise CdrError(f'{what}: {len(self.data)} bytes, too short for a CDR header')
        if self.data[:2] != b'\x00\x01':
            raise CdrError(f'{what}: not little-endian CDR (header {self.data[:4].hex()})')
        self.pos = 4

    def need(self, n: int) -> None:
        if self.pos + n > len(self.data):
            raise CdrError(f'{self.what}: truncated at byte {self.pos} (need {n} more)')

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def u32(self) -> int:
        self.align(4)
        self.need(4)
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0:  # tolerated: some writers emit 0 for the empty string
            return ''
        self.need(n)
        raw = self.data[self.pos:self.pos + n]
        self.pos += n
        if raw[-1] != 0:
            raise CdrError(f'{self.what}: string not NUL-terminated')
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError as exc:
            raise CdrError(f'{self.what}: string is not UTF-8 ({exc})') from None

    def f64_array(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.empty(0, dtype=np.float64)
        self.align(8)
        self.need(8 * n)
        arr = np.frombuffer(self.data, dtype='<f8', count=n, offset=self.pos)
        self.pos += 8 * n
        return arr.astype(np.float64)

    def count(self, item_min: int) -> int:
        n = self.u32()
        if n * item_min > len(self.data) - self.pos:
            raise CdrError(f'{self.what}: sequence length {n} exceeds the message size')
        return n


def decode_joint_state_names(data) -> tuple[int, str, tuple, int]:
    """
    (stamp_ns, frame_id, names, offset just after the last name) of a JointState.

    Equal bytes up to that offset mean an equal name layout: readers cache on them.
    """
    r = _In(data, 'JointState')
    r.need(8)
    sec, nsec = _STAMP.unpack_from(r.data, r.pos)
    r.pos += 8
    frame_id = r.string()
    names = tuple(r.string() for _ in range(r.count(4)))
    return sec * 1_000_000_000 + nsec, frame_id, names, r.pos


def decode_joint_state(data) -> JointStateMsg:
    """Decode CDR bytes of a sensor_msgs/msg/JointState (trailing padding tolerated)."""
    stamp_ns, frame_id, names, pos = decode_joint_state_names(data)
    r = _In(data, 'JointState')
    r.pos = pos
    position = r.f64_array()
    velocity = r.f64_array()
    effort = r.f64_array()
    return JointStateMsg(stamp_ns, frame_id, names, position, velocity, effort)


def decode_string(data) -> str:
    """Decode CDR bytes of a std_msgs/msg/String."""
    return _In(data, 'String').string()


def _read_header(r: '_In') -> tuple[int, str]:
    r.need(8)
    sec, nsec = _STAMP.unpack_from(r.data, r.pos)
    r.pos += 8
    return sec * 1_000_000_000 + nsec, r.string()


def decode_stamped(data, what: str, parts) -> MeasurementMsg:
    """
    Decode a message of a ``std_msgs/Header`` and fixed-size fields (:func:`encode_stamped`).

    ``parts``: ``(struct format, alignment)`` in order; ``value`` is every field of every
    part, in order (floats as floats). CdrError on short or malformed bytes.
    """
    r = _In(data, what)
    stamp, frame = _read_header(r)
    value = []
    for fmt, align in parts:
        r.align(align)
        size = struct.calcsize(fmt)
        r.need(size)
        value += struct.unpack_from(fmt, r.data, r.pos)
        r.pos += size
    return MeasurementMsg(stamp, frame, tuple(value))
