"""JointState messages of one topic as arrays, fast: names decoded once per layout."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..cdr import CdrError, decode_joint_state_names
from .common import JOINT_STATE, POSES_TOPIC, SessionError
from .scan import McapScan, _OP_MESSAGE, _U16, _U32, _U64
from .sessions import _scans, _topic_types


# ============================================================================ joint states
class JointStream(NamedTuple):
    t: np.ndarray            # (N,) seconds: header stamp, or log time when the stamp is 0
    positions: np.ndarray    # (N, J) radians, columns in the order of joint_names
    joint_names: list
    topic: str
    skipped: dict            # reason -> count


class _Layout(NamedTuple):
    key_end: int         # offset just after the last name, relative to the payload start
    names_end: int       # offset of the position count (key_end aligned to 4)
    n: int               # number of names
    cols: tuple | None   # column of each requested joint, None if one is missing
    names: tuple


def _choose_topic(types: dict, topic) -> str:
    js = sorted(t for t, ty in types.items() if ty == JOINT_STATE and t != POSES_TOPIC)
    if topic is not None:
        if topic not in types:
            raise SessionError(f'session has no topic {topic}; JointState topics: '
                               f'{", ".join(js) or "none"}')
        if types[topic] != JOINT_STATE:
            raise SessionError(f'topic {topic} is {types[topic]}, not {JOINT_STATE}')
        return topic
    if '/joint_states' in js:
        return '/joint_states'
    if len(js) == 1:
        return js[0]
    if not js:
        raise SessionError(f'session has no {JOINT_STATE} topic')
    raise SessionError(f'session has several {JOINT_STATE} topics, choose one: {", ".join(js)}')


class _JointScanner:
    """Walks message records of one topic; keeps (payload start, layout id) of the valid
    ones per buffer. Names are decoded only when the bytes of the name block change."""

    def __init__(self, joints):
        self.joints = joints
        self.layouts: dict[bytes, int] = {}
        self.table: list[_Layout] = []
        self.key_ends: list[int] = []
        self.skipped = dict.fromkeys(
            ('nan_or_inf', 'length_mismatch', 'missing_joint', 'undecodable'), 0)
        self.parts: list[tuple] = []
        self.names_seen: set = set()

    def _new_layout(self, buf, p0: int, end: int) -> int:
        _, _, names, key_end = decode_joint_state_names(memoryview(buf)[p0:end])
        if self.joints is None:
            self.joints = list(names)
        self.names_seen.update(names)
        cols = None
        if all(j in names for j in self.joints):
            cols = tuple(names.index(j) for j in self.joints)
        lay = _Layout(key_end, key_end + (-(key_end - 4) % 4), len(names), cols, names)
        key = bytes(buf[p0 + 12:p0 + key_end])
        if key not in self.layouts:
            self.layouts[key] = len(self.table)
            self.table.append(lay)
            self.key_ends = sorted({t.key_end for t in self.table})
        return self.layouts[key]

    def scan(self, scan: McapScan, cids: set) -> None:
        skipped, table, layouts = self.skipped, self.table, self.layouts
        for buf, pos, end in scan.regions:
            starts, lays = [], []
            while pos < end:
                op = buf[pos]
                (length,) = _U64(buf, pos + 1)
                body, pos = pos + 9, pos + 9 + length
                if op != _OP_MESSAGE or _U16(buf, body)[0] not in cids:
                    continue
                p0 = body + 22
                lay_id = -1
                for key_end in self.key_ends:
                    lay_id = layouts.get(buf[p0 + 12:p0 + key_end], -1)
                    if lay_id >= 0:
                        break
                if lay_id < 0:
                    try:
                        lay_id = self._new_layout(buf, p0, pos)
                    except CdrError:
                        skipped['undecodable'] += 1
                        continue
                lay = table[lay_id]
                if lay.cols is None:
                    skipped['missing_joint'] += 1
                    continue
                o = p0 + lay.names_end
                if o + 4 > pos:
                    skipped['undecodable'] += 1
                    continue
                if _U32(buf, o)[0] != lay.n:
                    skipped['length_mismatch'] += 1
                    continue
                if _tail_ok(buf, p0, o, lay.n, pos, skipped):
                    starts.append(p0)
                    lays.append(lay_id)
            if starts:
                self.parts.append((buf, starts, lays))


def _tail_ok(buf, p0: int, o: int, n: int, end: int, skipped) -> bool:
    """Position array of n, then velocity and effort each of n or 0, inside the record."""
    o += 4
    if n:
        o += -(o - p0 - 4) % 8 + 8 * n
    for _ in range(2):
        o += -(o - p0 - 4) % 4
        if o + 4 > end:
            skipped['undecodable'] += 1
            return False
        (m,) = _U32(buf, o)
        o += 4
        if m:
            if m != n:
                skipped['length_mismatch'] += 1
                return False
            o += -(o - p0 - 4) % 8 + 8 * m
    if o > end:
        skipped['undecodable'] += 1
        return False
    return True


def _gather(buf, starts, lays, table, n_joints):
    """Vectorised read of times (ns) and requested positions from one buffer."""
    u8 = np.frombuffer(buf, dtype=np.uint8)
    p0 = np.asarray(starts, dtype=np.int64)
    lay = np.asarray(lays, dtype=np.int64)
    names_end = np.array([t.names_end for t in table], dtype=np.int64)[lay]
    cols = np.array([t.cols or (0,) * n_joints for t in table],
                    dtype=np.int64).reshape(len(table), n_joints)[lay]
    data0 = p0 + names_end + 4
    data0 += (-(data0 - p0 - 4)) % 8
    byte_idx = (data0[:, None] + 8 * cols)[..., None] + np.arange(8)
    positions = u8[byte_idx].view('<f8').reshape(len(p0), n_joints)

    def field(offset, dtype, size):
        idx = (p0 + offset)[:, None] + np.arange(size)
        return u8[idx].view(dtype).reshape(-1).astype(np.int64)

    log = field(-16, '<u8', 8)
    stamp = field(4, '<i4', 4) * 1_000_000_000 + field(8, '<u4', 4)
    return np.where(stamp != 0, stamp, log), positions


def read_joint_states(path, topic: str | None = None, joints=None) -> JointStream:
    """All JointState messages of one topic as arrays, in time order.

    ``joints`` None: the names of the first message. Messages that lack a requested
    joint, whose arrays disagree in length, that do not decode, or whose requested
    positions are NaN/inf are skipped and counted in ``skipped``.
    """
    scans = _scans(path)
    topic = _choose_topic(_topic_types(scans), topic)
    scanner = _JointScanner(None if joints is None else list(joints))
    for scan in scans:
        scanner.scan(scan, {cid for cid, ch in scan.channels.items() if ch.topic == topic})
    joints = scanner.joints or []
    missing = [j for j in joints if j not in scanner.names_seen]
    if missing and scanner.names_seen:
        raise SessionError(f'joint {", ".join(missing)} is in no message on {topic} '
                           f'(names seen: {", ".join(sorted(scanner.names_seen))})')
    t_all, q_all = [np.empty(0, np.int64)], [np.empty((0, len(joints)))]
    for buf, starts, lays in scanner.parts:
        t_ns, q = _gather(buf, starts, lays, scanner.table, len(joints))
        t_all.append(t_ns)
        q_all.append(q)
    t_ns = np.concatenate(t_all)
    q = np.concatenate(q_all).astype(np.float64, copy=False)
    good = np.isfinite(q).all(axis=1)
    skipped = scanner.skipped
    skipped['nan_or_inf'] += int((~good).sum())
    t_ns, q = t_ns[good], q[good]
    if t_ns.size > 1 and np.any(np.diff(t_ns) < 0):
        order = np.argsort(t_ns, kind='stable')
        t_ns, q = t_ns[order], q[order]
    return JointStream(t_ns / 1e9, np.ascontiguousarray(q), joints, topic, skipped)
