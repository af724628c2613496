"""
JointState messages of one topic as arrays, fast and streaming.

Each chunk is handled whole with numpy: its record offsets (:func:`.scan.walk`), the
name block of every message compared with the layouts already seen (names are decoded
only when those bytes change), the CDR tail checked, then stamps and the requested
positions gathered. Memory is one chunk plus what the caller keeps.
"""
from __future__ import annotations

import struct
from typing import Iterator, NamedTuple

import numpy as np

from .cdr import decode_joint_state, decode_joint_state_names
from ..errors import CdrError, SessionError
from ..joint_check import REASONS, check_names, usable_rows
from .common import JOINT_STATE, POSES_TOPIC, missing_joints_note
from .scan import NOTHING_LOST, gather_u64, gather_u16, OP_MESSAGE
from .sessions import session_scans, topic_types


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
    cols: tuple | None   # column of each requested joint, None when the names are unusable
    names: tuple
    key: np.ndarray      # payload bytes [12, key_end): frame id and names
    kind: str | None = None   # why the names are unusable (rvcal_ros.joint_check)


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
    """
    Align offset rel (from the payload start) as CDR does.

    CDR aligns from the byte after the 4-byte encapsulation header.
    """
    return rel + (-(rel - 4)) % a


class MessageLayout(NamedTuple):
    """
    What the bytes of one JointState name layout say, learnt once per layout.

    The per-message side of the layout table (the live recorder's), beside the chunk-wise
    :class:`_JointScanner`: the same name check, the same CDR alignment. ``prefix``: the
    message bytes from offset 12 (after the header stamp) to the end of the position
    count (frame_id, names, count): a message starting with them has the same names and
    the positions at ``offset``. ``kind``/``why``: None, or the malformed kind it is.
    ``index``: message position of each model joint.
    """

    prefix: bytes
    kind: str | None
    why: str
    offset: int
    end: int
    n: int
    index: np.ndarray


_U32 = struct.Struct('<I')


def learn_layout(data: bytes, model_names: list[str]) -> MessageLayout:
    """Learn the layout of one JointState (CdrError when its bytes are not one)."""
    _, _, names, pos = decode_joint_state_names(data)
    count_at = _align(pos, 4)
    if count_at + 4 > len(data):
        raise CdrError(f'JointState: truncated at byte {count_at} (need 4 more)')
    (m,) = _U32.unpack_from(data, count_at)
    count_end = count_at + 4
    offset = _align(count_end, 8) if m else count_end
    decode_joint_state(data)                      # the rest must decode too
    check = check_names(names, model_names, m)    # the calibrator's and readers' rule
    index = check.columns if check.columns is not None else [-1] * len(model_names)
    return MessageLayout(bytes(data[12:count_end]), check.kind, check.why, offset,
                         offset + 8 * m, len(names), np.array(index, dtype=np.intp))


def tail_fits(data: bytes, at: int) -> bool:
    """Check that the velocity and effort sequences after the positions (ending at ``at``) fit."""
    size = len(data)
    for _ in (0, 1):
        at = _align(at, 4)
        if at + 4 > size:
            return False
        (n,) = _U32.unpack_from(data, at)
        at += 4
        if n:
            at = _align(at, 8) + 8 * n
            if at > size:
                return False
    return True


def match_layout(data: bytes, layouts: list[MessageLayout]) -> MessageLayout | None:
    """
    Return the layout of ``layouts`` whose name block ``data`` starts with (None: none).

    Bytes only, no decoding; None too when its name block matches but the tail does not
    fit (the message is then learnt, and refused, as new).
    """
    for lay in layouts:
        if data.startswith(lay.prefix, 12):
            return lay if tail_fits(data, lay.end) else None
    return None


def _col_u32(rows: np.ndarray, a: int) -> np.ndarray:
    return np.ascontiguousarray(rows[:, a:a + 4]).view('<u4')[:, 0].astype(np.int64)


def _rows(u8: np.ndarray, offs: np.ndarray, size: int) -> np.ndarray:
    """(n, size) byte rows of the records at offs: a view when they lie back to back."""
    if len(offs) == 1 or bool((np.diff(offs) == size).all()):
        return np.lib.stride_tricks.as_strided(u8[offs[0]:], shape=(len(offs), size),
                                               strides=(size, 1), writeable=False)
    return u8[offs[:, None] + np.arange(size)]


_P0 = 31        # payload start in a message record: opcode, length, channel, seq, 2 times


class _JointScanner:
    """
    Turns the message records of one topic, a chunk at a time, into (t_ns, q).

    Records of one length are handled together as rows of a byte matrix (a view of the
    chunk when they lie back to back, as a chunk of one topic does), so every field is a
    column: the name block compared with the layouts seen, the CDR tail checked, stamps
    and positions read, all without a Python loop over messages.
    """

    def __init__(self, joints):
        self.joints = joints
        self.table: list[_Layout] = []
        self.skipped = dict.fromkeys(REASONS, 0)
        self.names_seen: set = set()

    def _new_layout(self, payload: bytes) -> None:
        _, _, names, key_end = decode_joint_state_names(payload)
        if self.joints is None:
            self.joints = list(names)
        self.names_seen.update(names)
        check = check_names(names, self.joints)     # the position count: per message
        key = np.frombuffer(payload[12:key_end], dtype=np.uint8)
        self.table.append(_Layout(key_end, _align(key_end, 4), len(names), check.columns,
                                  names, key, check.kind))

    def _match(self, rows, lay, layouts, plen: int) -> None:
        head_ok = None
        for lid in layouts:
            L = self.table[lid]
            if L.key_end > plen:
                continue
            if head_ok is None:
                head_ok = (rows[:, _P0] == 0) & (rows[:, _P0 + 1] == 1)
            hit = head_ok & (lay < 0)
            k = len(L.key)
            if k:
                hit &= (rows[:, _P0 + 12:_P0 + 12 + k] == L.key).all(axis=1)
            lay[hit] = lid

    def block(self, buf, offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return times (ns) and requested positions of the valid messages at ``offs`` in order."""
        u8 = np.frombuffer(buf, dtype=np.uint8)
        sizes = 9 + gather_u64(u8, offs + 1)
        groups = [(int(sizes[0]), None)] if bool((sizes == sizes[0]).all()) else \
            [(int(z), np.flatnonzero(sizes == z)) for z in np.unique(sizes)]
        nj = len(self.joints) if self.joints is not None else None
        parts = []
        for size, idx in groups:
            go = offs if idx is None else offs[idx]
            t, q, keep = self._group(_rows(u8, go, size), size)
            if len(t):
                parts.append((t, q, None if idx is None else idx[keep]))
        nj = len(self.joints or [])
        if not parts:
            return np.empty(0, np.int64), np.empty((0, nj))
        if len(parts) == 1:
            return parts[0][0], parts[0][1]
        order = np.argsort(np.concatenate([p[2] for p in parts]), kind='stable')
        return (np.concatenate([p[0] for p in parts])[order],
                np.concatenate([p[1] for p in parts])[order])

    def _group(self, rows, size: int):
        """(t_ns, q, kept row numbers) of one group of equal-length records."""
        n_msg, plen = len(rows), size - _P0
        skipped = self.skipped
        if plen < 16:                                   # not even a header
            skipped['undecodable'] += n_msg
            return np.empty(0, np.int64), None, None
        lay = np.full(n_msg, -1, dtype=np.int64)
        self._match(rows, lay, range(len(self.table)), plen)
        while True:
            pending = np.flatnonzero(lay == -1)
            if not pending.size:
                break
            j = int(pending[0])
            try:
                self._new_layout(rows[j, _P0:].tobytes())
            except CdrError:
                lay[j] = -2
                continue
            self._match(rows, lay, [len(self.table) - 1], plen)
            if lay[j] < 0:              # a layout that does not match its own message
                lay[j] = -2
        skipped['undecodable'] += int((lay == -2).sum())
        nj = len(self.joints or [])
        ts, qs, keeps = [], [], []
        for lid in np.unique(lay[lay >= 0]).tolist():
            L = self.table[lid]
            sel = np.flatnonzero(lay == lid)
            if L.cols is None:
                skipped[L.kind] += len(sel)
                continue
            sub = rows if len(sel) == n_msg else rows[sel]
            ok = self._tail_ok(sub, plen, L)
            if not ok.all():
                sel, sub = sel[ok], sub[ok]
            if not len(sel):
                continue
            data0 = _P0 + _align(L.names_end + 4, 8)
            raw = np.concatenate([sub[:, data0 + 8 * c:data0 + 8 * c + 8] for c in L.cols],
                                 axis=1) if nj else np.empty((len(sel), 0), np.uint8)
            q = np.ascontiguousarray(raw).view('<f8').astype(np.float64)
            log = np.ascontiguousarray(sub[:, 15:23]).view('<i8')[:, 0]
            sec = np.ascontiguousarray(sub[:, 35:39]).view('<i4')[:, 0].astype(np.int64)
            nsec = np.ascontiguousarray(sub[:, 39:43]).view('<u4')[:, 0].astype(np.int64)
            stamp = sec * 1_000_000_000 + nsec
            t_ns = np.where(stamp != 0, stamp, log)
            good = usable_rows(q)
            if not good.all():
                skipped['nan_or_inf'] += int((~good).sum())
                t_ns, q, sel = t_ns[good], q[good], sel[good]
            ts.append(t_ns)
            qs.append(q)
            keeps.append(sel)
        if not ts:
            return np.empty(0, np.int64), None, None
        if len(ts) == 1:
            return ts[0], qs[0], keeps[0]
        keep = np.concatenate(keeps)
        order = np.argsort(keep, kind='stable')
        return np.concatenate(ts)[order], np.concatenate(qs)[order], keep[order]

    def _tail_ok(self, rows, plen: int, L: _Layout) -> np.ndarray:
        """
        Return which rows have a well-formed tail, checked per row as the CDR decoder would.

        The tail: position array of n, then velocity and effort each of n or 0, inside the
        payload (plen bytes).
        """
        skipped, n, m_rows = self.skipped, L.n, len(rows)
        undec = np.zeros(m_rows, dtype=bool)
        bad_len = np.zeros(m_rows, dtype=bool)
        o = L.names_end
        if o + 4 > plen:
            skipped['undecodable'] += m_rows
            return undec
        bad_len |= _col_u32(rows, _P0 + o) != n
        rel = np.full(m_rows, o + 4 if not n else _align(o + 4, 8) + 8 * n, dtype=np.int64)
        for _ in range(2):                      # velocity, effort
            rel = _align(rel, 4)
            alive = ~undec & ~bad_len
            m = np.zeros(m_rows, dtype=np.int64)
            for r in np.unique(rel[alive]).tolist():   # one or two offsets
                at = alive & (rel == r)
                if r + 4 > plen:
                    undec |= at
                    continue
                m[at] = _col_u32(rows[at], _P0 + r) if not at.all() else _col_u32(rows, _P0 + r)
            alive &= ~undec
            bad_len |= alive & (m != 0) & (m != n)
            rel = rel + 4
            if n:
                rel = np.where(m == n, _align(rel, 8) + 8 * n, rel)
        undec |= ~bad_len & (rel > plen)
        skipped['undecodable'] += int(undec.sum())
        skipped['length_mismatch'] += int((bad_len & ~undec).sum())
        return ~undec & ~bad_len


class JointReader:
    """
    Stream one JointState topic of a session.

    Iterate for (t_ns, q, gap) per chunk, in file order; ``gap`` is True when a damaged
    chunk that may have held the topic came before. After the iteration: ``joint_names``,
    ``skipped``, ``damaged``.
    """

    def __init__(self, path, topic: str | None = None, joints=None):
        self.scans = session_scans(path)
        self.topic = _choose_topic(topic_types(self.scans), topic)
        self._scanner = _JointScanner(None if joints is None else list(joints))
        self.damaged: list = []

    @property
    def joint_names(self) -> list:
        return list(self._scanner.joints or [])

    @property
    def skipped(self) -> dict:
        return self._scanner.skipped

    @skipped.setter
    def skipped(self, counts: dict) -> None:
        """Take the counts of a reader that read the same topic (a fallback's)."""
        self._scanner.skipped = dict(counts)

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray, bool]]:
        scanner = self._scanner
        gap = False
        for scan in self.scans:
            cids = {cid for cid, ch in scan.channels.items() if ch.topic == self.topic}
            if not cids:
                continue
            wanted = np.fromiter(cids, dtype=np.int64)
            blocks = scan.blocks_for(cids)
            lost = sorted(off for off, (chans, _) in scan.lost.items()
                          if off not in scan.lossless and (chans is None or chans & cids))
            for region in scan.regions(blocks, include_bad=True):
                while lost and lost[0] < region.block.offset:
                    lost.pop(0)             # a broken record before it: samples may be lost
                    gap = True
                if region.buf is None:      # damaged: it may have held some of the topic
                    gap = True
                    continue
                u8 = np.frombuffer(region.buf, dtype=np.uint8)
                offs = region.offs[u8[region.offs] == OP_MESSAGE]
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
            raise SessionError(f'joint {", ".join(missing)} is in no message on {self.topic}'
                               + missing_joints_note(missing, scanner.names_seen))


def damaged_note(damaged: list, limit: int = 3) -> str:
    """
    Return 'N damaged chunks skipped (file at byte X: why, ...)' for one line.

    Damage that lost nothing (a summary, an index: its reason ends 'nothing lost') is
    named after it.
    """
    lossy = [d for d in damaged if not d[2].endswith(NOTHING_LOST)]
    harmless = [d for d in damaged if d[2].endswith(NOTHING_LOST)]
    parts = []
    for group, head in ((lossy, 'damaged chunk{s} skipped'), (harmless, 'damaged record{s}')):
        if not group:
            continue
        items = [f'{f} at byte {off}: {why}' for f, off, why in group[:limit]]
        more = f', and {len(group) - limit} more' if len(group) > limit else ''
        n = len(group)
        parts.append(f'{n} {head.format(s="s" if n != 1 else "")} ({"; ".join(items)}{more})')
    return '; '.join(parts)


def read_joint_states(path, topic: str | None = None, joints=None) -> JointStream:
    """
    All JointState messages of one topic as arrays, in time order.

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
