"""JointState messages of one topic as arrays, fast and streaming.

Each chunk is handled whole with numpy: its record offsets (:func:`.scan.walk`), the
name block of every message compared with the layouts already seen (names are decoded
only when those bytes change), the CDR tail checked, then stamps and the requested
positions gathered. Memory is one chunk plus what the caller keeps.
"""
from __future__ import annotations

from typing import Iterator, NamedTuple

import numpy as np

from ..cdr import CdrError, decode_joint_state_names
from .common import JOINT_STATE, POSES_TOPIC, SessionError
from .scan import gather_u64, gather_u16, _OP_MESSAGE
from .sessions import _scans, _topic_types


# ============================================================================ joint states
class JointStream(NamedTuple):
    t: np.ndarray            # (N,) seconds: header stamp, or log time when the stamp is 0
    positions: np.ndarray    # (N, J) radians, columns in the order of joint_names
    joint_names: list
    topic: str
    skipped: dict            # reason -> count
    damaged: list = []       # (file, byte offset, reason) of chunks that could not be read


class _Layout(NamedTuple):
    key_end: int         # offset just after the last name, relative to the payload start
    names_end: int       # offset of the position count (key_end aligned to 4)
    n: int               # number of names
    cols: tuple | None   # column of each requested joint, None if one is missing
    names: tuple
    key: np.ndarray      # payload bytes [12, key_end): frame id and names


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


def _align(rel, a: int):
    """Offset rel (from the payload start) aligned as CDR does (from the byte after the
    4-byte encapsulation header)."""
    return rel + (-(rel - 4)) % a


class _JointScanner:
    """Turns the message records of one topic, a chunk at a time, into (t_ns, q)."""

    def __init__(self, joints):
        self.joints = joints
        self.table: list[_Layout] = []
        self.skipped = dict.fromkeys(
            ('nan_or_inf', 'length_mismatch', 'missing_joint', 'undecodable'), 0)
        self.names_seen: set = set()

    def _new_layout(self, buf, p0: int, end: int) -> None:
        _, _, names, key_end = decode_joint_state_names(memoryview(buf)[p0:end])
        if self.joints is None:
            self.joints = list(names)
        self.names_seen.update(names)
        cols = None
        if all(j in names for j in self.joints):
            cols = tuple(names.index(j) for j in self.joints)
        key = np.frombuffer(bytes(buf[p0 + 12:p0 + key_end]), dtype=np.uint8)
        self.table.append(_Layout(key_end, _align(key_end, 4), len(names), cols, names, key))

    def _match(self, u8, p0, rend, cand, lay, layouts) -> None:
        for lid in layouts:
            L = self.table[lid]
            c = cand[(lay[cand] < 0) & (p0[cand] + L.key_end <= rend[cand])]
            if not c.size:
                continue
            k = len(L.key)
            hit = (u8[p0[c]] == 0) & (u8[p0[c] + 1] == 1)
            if k:
                hit &= (u8[(p0[c] + 12)[:, None] + np.arange(k)] == L.key).all(axis=1)
            lay[c[hit]] = lid

    def block(self, buf, offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times (ns) and requested positions of the valid messages at ``offs``."""
        u8 = np.frombuffer(buf, dtype=np.uint8)
        n_msg = len(offs)
        rend = offs + 9 + gather_u64(u8, offs + 1).astype(np.int64)
        p0 = offs + 31
        short = p0 + 16 > rend          # not even a header: undecodable
        lay = np.where(short, -2, -1).astype(np.int64)
        every = np.arange(n_msg)
        self._match(u8, p0, rend, every, lay, range(len(self.table)))
        while True:
            pending = np.flatnonzero(lay == -1)
            if not pending.size:
                break
            j = int(pending[0])
            try:
                self._new_layout(buf, int(p0[j]), int(rend[j]))
            except CdrError:
                lay[j] = -2
                continue
            self._match(u8, p0, rend, pending, lay, [len(self.table) - 1])
            if lay[j] < 0:              # a layout that does not match its own message
                lay[j] = -2
        skipped = self.skipped
        skipped['undecodable'] += int((lay == -2).sum())
        nj = len(self.joints or [])
        keep_all = np.zeros(n_msg, dtype=bool)
        for lid in np.unique(lay[lay >= 0]).tolist():
            L = self.table[lid]
            idx = np.flatnonzero(lay == lid)
            if L.cols is None:
                skipped['missing_joint'] += len(idx)
                continue
            ok = self._tail_ok(u8, p0[idx], rend[idx], L)
            keep_all[idx[ok]] = True
        keep = np.flatnonzero(keep_all)
        if not keep.size:
            return np.empty(0, np.int64), np.empty((0, nj))
        kp0 = p0[keep]
        klay = lay[keep]
        names_end = np.array([t.names_end for t in self.table], dtype=np.int64)[klay]
        cols = np.array([t.cols or (0,) * nj for t in self.table],
                        dtype=np.int64).reshape(len(self.table), nj)[klay]
        data0 = _align(names_end + 4, 8) + kp0
        byte_idx = (data0[:, None] + 8 * cols)[..., None] + np.arange(8)
        q = u8[byte_idx].view('<f8').reshape(len(kp0), nj).astype(np.float64)
        log = gather_u64(u8, kp0 - 16).astype(np.int64)
        sec = u8[(kp0 + 4)[:, None] + np.arange(4)].view('<i4').reshape(-1).astype(np.int64)
        nsec = u8[(kp0 + 8)[:, None] + np.arange(4)].view('<u4').reshape(-1).astype(np.int64)
        stamp = sec * 1_000_000_000 + nsec
        t_ns = np.where(stamp != 0, stamp, log)
        good = np.isfinite(q).all(axis=1)
        if not good.all():
            skipped['nan_or_inf'] += int((~good).sum())
            t_ns, q = t_ns[good], q[good]
        return t_ns, q

    def _tail_ok(self, u8, p0, rend, L: _Layout) -> np.ndarray:
        """Position array of n, then velocity and effort each of n or 0, inside the record."""
        skipped, n = self.skipped, L.n
        ok = np.ones(len(p0), dtype=bool)
        bad_len = np.zeros(len(p0), dtype=bool)
        o = L.names_end
        fits = p0 + o + 4 <= rend
        count = np.zeros(len(p0), dtype=np.int64)
        count[fits] = _u32(u8, p0[fits] + o)
        undec = ~fits
        bad_len |= fits & (count != n)
        rel = np.full(len(p0), o + 4, dtype=np.int64)
        if n:
            rel = _align(rel, 8) + 8 * n
        for _ in range(2):                      # velocity, effort
            rel = _align(rel, 4)
            alive = ~undec & ~bad_len
            fits = p0 + rel + 4 <= rend
            undec |= alive & ~fits
            alive &= fits
            m = np.zeros(len(p0), dtype=np.int64)
            m[alive] = _u32(u8, p0[alive] + rel[alive])
            bad_len |= alive & (m != 0) & (m != n)
            rel = rel + 4
            if n:
                rel = np.where(m == n, _align(rel, 8) + 8 * n, rel)
        undec |= ~undec & ~bad_len & (p0 + rel > rend)
        skipped['undecodable'] += int(undec.sum())
        skipped['length_mismatch'] += int((bad_len & ~undec).sum())
        ok &= ~undec & ~bad_len
        return ok


def _u32(u8, offs):
    return u8[offs[:, None] + np.arange(4)].view('<u4').reshape(-1).astype(np.int64)


class JointReader:
    """Streams one JointState topic of a session: iterate for (t_ns, q, gap) per chunk,
    in file order; ``gap`` is True when a damaged chunk that may have held the topic
    came before. After the iteration: ``joint_names``, ``skipped``, ``damaged``."""

    def __init__(self, path, topic: str | None = None, joints=None):
        self.scans = _scans(path)
        self.topic = _choose_topic(_topic_types(self.scans), topic)
        self._scanner = _JointScanner(None if joints is None else list(joints))
        self.damaged: list = []

    @property
    def joint_names(self) -> list:
        return list(self._scanner.joints or [])

    @property
    def skipped(self) -> dict:
        return self._scanner.skipped

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray, bool]]:
        scanner = self._scanner
        gap = False
        for scan in self.scans:
            cids = {cid for cid, ch in scan.channels.items() if ch.topic == self.topic}
            if not cids:
                continue
            wanted = np.fromiter(cids, dtype=np.int64)
            for region in scan.regions(include_bad=True):
                b = region.block
                if region.buf is None:
                    if b.channels is None or not b.channels or b.channels & cids:
                        gap = True
                    continue
                if b.channels and not b.channels & cids:
                    continue
                u8 = np.frombuffer(region.buf, dtype=np.uint8)
                offs = region.offs[u8[region.offs] == _OP_MESSAGE]
                if not offs.size:
                    continue
                offs = offs[np.isin(gather_u16(u8, offs + 9), wanted)]
                if not offs.size:
                    continue
                t_ns, q = scanner.block(region.buf, offs)
                if len(t_ns):
                    yield t_ns, q, gap
                    gap = False
            self.damaged += scan.bad_list()
        self.check_joints()

    def check_joints(self) -> None:
        scanner = self._scanner
        missing = [j for j in scanner.joints or [] if j not in scanner.names_seen]
        if missing and scanner.names_seen:
            raise SessionError(f'joint {", ".join(missing)} is in no message on {self.topic} '
                               f'(names seen: {", ".join(sorted(scanner.names_seen))})')


def damaged_note(damaged: list, limit: int = 3) -> str:
    """'N damaged chunks (file at byte X: why, ...)' for one line."""
    items = [f'{f} at byte {off}: {why}' for f, off, why in damaged[:limit]]
    more = f', and {len(damaged) - limit} more' if len(damaged) > limit else ''
    n = len(damaged)
    return f'{n} damaged chunk{"s" if n != 1 else ""} skipped ({"; ".join(items)}{more})'


def read_joint_states(path, topic: str | None = None, joints=None) -> JointStream:
    """All JointState messages of one topic as arrays, in time order.

    ``joints`` None: the names of the first message. Messages that lack a requested
    joint, whose arrays disagree in length, that do not decode, or whose requested
    positions are NaN/inf are skipped and counted in ``skipped``; chunks that cannot be
    read are listed in ``damaged``.
    """
    reader = JointReader(path, topic, joints)
    t_all, q_all = [np.empty(0, np.int64)], []
    for t_ns, q, _ in reader:
        t_all.append(t_ns)
        q_all.append(q)
    joints = reader.joint_names
    if len(t_all) == 1 and reader.damaged:
        raise SessionError(f'no readable message on {reader.topic}: '
                           + damaged_note(reader.damaged))
    t_ns = np.concatenate(t_all)
    q = np.concatenate(q_all) if q_all else np.empty((0, len(joints)))
    if t_ns.size > 1 and np.any(np.diff(t_ns) < 0):
        order = np.argsort(t_ns, kind='stable')
        t_ns, q = t_ns[order], q[order]
    return JointStream(t_ns / 1e9, np.ascontiguousarray(q, dtype=np.float64), joints,
                       reader.topic, reader.skipped, reader.damaged)
