"""
An instrument's still window and the pairing of captured poses with their measurements.

More in docs/modules.md, ``rvcal_ros/poses/instrument.py``.
"""
from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import InstrumentRefusal
from ..measurement import Measurement
from .window import GAP_FRACTION, MIN_SAMPLES, duration, inconsistent_steps

MEASUREMENTS_TOPIC = 'measurements'     # relative: /rvcal/measurements by default
DEFAULT_STILL_MM = 0.5          # measurement_still_mm, as the offline reader's default
ROLES = ('calibrate', 'verify')


@dataclass
class InstrumentWindow:
    """The instrument's mean over a pose's still window."""

    mean: np.ndarray           # (k,) mm
    samples: int
    spread_mm: float           # RMS distance of the samples from their mean
    drift_mm: float            # distance between the means of the two halves
    first_ns: int              # stamps of the first and the newest sample averaged
    last_ns: int
    frame_id: str = ''         # the samples' header.frame_id: the instrument's frame


def wrong_type_problem(topic: str, types, kind) -> str:
    """
    Say why the types seen on a measurement topic are wrong ('' when they are fine).

    ``types``: the type names the graph reports for ``topic`` (any of them not the
    instrument's is a publisher the recorder cannot read); ``kind`` the measurement type.
    """
    want = kind.message_type
    other = sorted(t for t in types if t != want)
    if not other:
        return ''
    return (f'measurement topic {topic} carries {", ".join(other)}; a {kind.name} '
            f'instrument publishes {want}')


def judge_instrument(t, r, zero, v, stamp_ns: int, window_ns: int, still_mm: float,
                     now_r_ns: int, stale_ns: int, topic: str, frames=None,
                     expect_frame: str | None = None, kind=None) -> InstrumentWindow:
    """
    Return the instrument's mean over the window ending at ``stamp_ns``.

    ``t`` stamps (ns), ``r`` receive times (ns, monotonic), ``zero`` whether the message
    carried no stamp (its stamp then is its receive time on the stamps' base), ``v``
    (n, k) values in mm, ``frames`` (None: not judged) each one's ``header.frame_id``,
    all in arrival order. ``now_r_ns``: the receive clock now (for staleness);
    ``expect_frame``: the frame of the session's captures so far (None: the first);
    ``kind``: the measurement type, whose ``mean`` and ``motion`` average and judge its
    readings (None: plain values). InstrumentRefusal when there is no usable window (module text).
    """
    t = np.asarray(t, dtype=np.int64)
    r = np.asarray(r, dtype=np.int64)
    zero = np.asarray(zero, dtype=bool)
    window_s = window_ns / 1e9
    if not len(t):
        raise InstrumentRefusal(f'instrument missing: no measurement received on {topic}',
                                wait=True, reason='missing')
    age = (int(now_r_ns) - int(r[-1])) / 1e9
    if age > stale_ns / 1e9:
        raise InstrumentRefusal(
            f'instrument stale: the last measurement on {topic} arrived {age:.2f} s ago '
            f'(stale_s {stale_ns / 1e9:g})', wait=True, reason='stale')
    back, jump, mixed = inconsistent_steps(t, r, zero)
    bad = np.flatnonzero(back | jump | mixed)
    cut = int(bad[-1]) + 1 if len(bad) else 0
    since = int(stamp_ns) - int(window_ns)
    tr = t[cut:]
    if cut and tr[0] > since:
        i = int(bad[-1])
        how = ('mixed stamped and unstamped messages' if mixed[i] else
               f'went back {duration(int(t[i]) - int(t[i + 1]))}' if back[i] else
               f'jumped {duration(int(t[i + 1]) - int(t[i]))} ahead')
        raise InstrumentRefusal(
            f'the measurement stamps on {topic} are inconsistent (they {how} '
            f'{(int(r[-1]) - int(r[i + 1])) / 1e9:.2f} s ago): the window is timed by '
            f'the stamps and needs {window_s:g} s of them running forward', wait=True,
            reason='stamps')
    lo = int(np.searchsorted(tr, since, side='left'))
    hi = int(np.searchsorted(tr, int(stamp_ns), side='right'))
    k = hi - lo
    if k == 0:
        off = int(tr[-1]) - int(stamp_ns)
        raise InstrumentRefusal(
            f'instrument not covering the window: no measurement on {topic} stamped in the '
            f'last {window_s:g} s before the pose (the newest is stamped '
            f'{duration(off)} {"after" if off > 0 else "before"} it: stopped, lagging, or '
            'stamped on another clock than the joints)', wait=True, reason='gap')
    limit = GAP_FRACTION * window_ns
    # from just before the window's start (or the start itself, when the run begins in
    # it) to the pose's stamp: nothing vouches for the instrument over a gap
    edge = np.concatenate([[since] if lo == 0 else [], tr[max(lo - 1, 0):hi],
                           [int(stamp_ns)]]).astype(np.int64)
    gaps = np.diff(edge)
    if gaps.max() > limit:
        g = int(np.argmax(gaps))
        if g == len(gaps) - 1:
            raise InstrumentRefusal(
                f'instrument not covering the window: the newest measurement on {topic} '
                f'is stamped {duration(gaps[g])} before the pose (a window of '
                f'{window_s:g} s allows {duration(limit)}): stopped, or lagging the joints',
                wait=True, reason='gap')
        raise InstrumentRefusal(
            f'no measurement on {topic} for {duration(gaps[g])} (stamps) in the still window '
            f'(a window of {window_s:g} s allows {duration(limit)}): messages lost, or the '
            'instrument stalled or only just started', wait=True, reason='gap')
    if k < MIN_SAMPLES:
        raise InstrumentRefusal(
            f'only {k} measurement{"s" if k != 1 else ""} on {topic} in the last '
            f'{window_s:g} s (stamps), need {MIN_SAMPLES}: raise still_window_s or the '
            'instrument\'s rate', wait=True, reason='few')
    frame = ''
    if frames is not None:
        fw = list(frames)[cut + lo:cut + hi]
        seen = list(dict.fromkeys(fw))
        if len(seen) > 1:
            raise InstrumentRefusal(
                f'instrument frame changed: the measurements on {topic} in the last '
                f'{window_s:g} s carry frame_id {" and ".join(map(repr, seen[:3]))} (the '
                'instrument re-referenced, or two instruments on one topic)', wait=True,
                reason='frame')
        frame = seen[0]
        if expect_frame is not None and frame != expect_frame:
            raise InstrumentRefusal(
                f'instrument frame changed: the measurements on {topic} are now in frame_id '
                f'{frame!r}, this session\'s captures so far in {expect_frame!r} (the '
                'instrument re-referenced, or another one on the topic): values in another '
                'frame cannot be fitted with them; nothing captured (start a new session, '
                'rvcal reset, to capture in the new frame)', reason='frame')
    kind = kind or Measurement()
    vw = v[cut + lo:cut + hi]
    spread, drift = kind.motion(vw)
    if spread > still_mm or drift > still_mm:
        what = (f'spread {spread:.3f} mm RMS about its mean' if spread > still_mm else
                f'drifted {drift:.3f} mm between the halves of the window')
        raise InstrumentRefusal(
            f'instrument not still: the measurement on {topic} {what} over the last '
            f'{window_s:g} s (measurement_still_mm {still_mm:g})', wait=True,
            reason='moved')
    return InstrumentWindow(kind.mean(vw), k, spread, drift, int(tr[lo]), int(tr[hi - 1]),
                            frame)


def frames_problem(frames, topic: str, what: str = 'messages') -> str:
    """
    Say how a sequence of ``header.frame_id`` holds more than one frame ('' when it does not).

    Two frames interleaved (two instruments on one topic, or one flipping) or a change
    part-way (the instrument re-referenced), named with their counts and where.
    """
    frames = list(frames)
    names = list(dict.fromkeys(frames))
    if len(names) < 2:
        return ''
    counts = ', '.join(f'{n!r} {frames.count(n)}' for n in names[:3])
    changes = [i for i in range(1, len(frames)) if frames[i] != frames[i - 1]]
    if len(changes) >= len(names):
        how = f'interleaved ({len(changes)} changes: two instruments on one topic?)'
    else:
        how = (f'changing at {what} ' + ', '.join(str(i) for i in changes[:3])
               + ' (the instrument re-referenced?)')
    return (f'{topic} carries {len(names)} frame_ids ({counts} {what}), {how}: values in '
            'different frames cannot be fitted together')


# ----------------------------------------------------------------------------- pairing
@dataclass
class Pairing:
    """Poses matched with their measurements by stamp (see :func:`pair_by_stamp`)."""

    pairs: list = field(default_factory=list)      # (pose index, measurement index)
    waiting: list = field(default_factory=list)    # pose indices still within the wait
    missing: list = field(default_factory=list)    # pose indices whose wait ran out
    duplicate: list = field(default_factory=list)  # pose indices with two or more
    orphans: list = field(default_factory=list)    # measurement indices of no pose


def pair_by_stamp(pose_stamps, pose_received, meas_stamps, now: float,
                  wait_s: float) -> Pairing:
    """
    Pair each pose with the one measurement carrying its ``header.stamp``.

    ``pose_stamps`` (ns) and ``pose_received`` (s, any clock ``now`` is on) per pose,
    ``meas_stamps`` (ns) per measurement. A pose without its measurement waits
    ``wait_s`` from its receipt (the measurement is published right after the pose, but
    may arrive later), then is *missing*; a late measurement pairs when it comes, before
    or after. Two or more with one stamp make that pose *duplicate* (which is the right
    one cannot be told). A measurement whose stamp no pose has is an *orphan* (its pose
    discarded, or not yet received).
    """
    by_stamp: dict[int, list[int]] = {}
    for j, s in enumerate(meas_stamps):
        by_stamp.setdefault(int(s), []).append(j)
    out = Pairing()
    seen = set()
    for i, (s, got) in enumerate(zip(pose_stamps, pose_received)):
        found = by_stamp.get(int(s), [])
        seen.add(int(s))
        if len(found) == 1:
            out.pairs.append((i, found[0]))
        elif len(found) > 1:
            out.duplicate.append(i)
        elif now - float(got) < wait_s:
            out.waiting.append(i)
        else:
            out.missing.append(i)
    out.orphans = [j for j, s in enumerate(meas_stamps) if int(s) not in seen]
    return out


# ============================================================================ live
MAX_SAMPLES = 20000            # samples kept (ring_s at up to 2 kHz)
BAD_KINDS = ('undecodable', 'nan')
TAIL_NS = 1_000_000_000        # receive time beyond the window searched for its samples


class InstrumentSamples:
    """
    The last samples of a live instrument stream, and its malformed messages.

    Per sample: stamp ns (the receive time for an unstamped one), receive time ns
    (monotonic), unstamped flag, value (mm), ``frame_id`` and the decoded message it
    came from (the newest Range's fields go with the capture's mean). Not locked: the
    recorder's instrument input holds its lock around every call.
    """

    def __init__(self, k: int, maxlen: int = MAX_SAMPLES, kind=None):
        self.k = k
        self.kind = kind
        self._t, self._r, self._z, self._v, self._f, self.messages = (
            deque(maxlen=maxlen) for _ in range(6))
        self.bad = dict.fromkeys(BAD_KINDS, 0)
        self._bad_t = dict.fromkeys(BAD_KINDS, 0)

    def push(self, stamp: int, mono: int, zero: bool, v_mm: np.ndarray, frame: str,
             msg=None) -> None:
        self._t.append(stamp)
        self._r.append(mono)
        self._z.append(zero)
        self._v.append(v_mm)
        self._f.append(frame)
        self.messages.append(msg)

    def count_bad(self, kind: str, mono: int) -> bool:
        """Count a malformed message (``BAD_KINDS``); True for the first of its kind."""
        self.bad[kind] += 1
        self._bad_t[kind] = mono
        return self.bad[kind] == 1

    def last_received(self) -> int | None:
        """Return the receive time (monotonic ns) of the newest sample (None: none)."""
        return self._r[-1] if self._r else None

    def judge(self, mono: int, stamp_ns: int, window_ns: int, stale_ns: int, still_mm: float,
              topic: str, expect_frame: str | None = None) -> InstrumentWindow:
        """
        Return the samples over a pose's window (:func:`judge_instrument`).

        InstrumentRefusal while a malformed message is fresh (within the window), and
        when the window is not usable.
        """
        for kind in BAD_KINDS:
            if self._bad_t[kind] and self._bad_t[kind] >= mono - window_ns:
                what = 'with a non-finite value' if kind == 'nan' else 'undecodable'
                raise InstrumentRefusal(
                    f'a measurement on {topic} {what} within the last '
                    f'{window_ns / 1e9:g} s ({self.bad[kind]} so far)', wait=True,
                    reason=kind)
        # the samples received in the last two windows and the stale time, plus 1 s:
        # what can time the window and tell what its stamps do (as for the joints)
        since = mono - 2 * window_ns - stale_ns - TAIL_NS
        n = 0
        for r_ns in reversed(self._r):
            if r_ns < since:
                break
            n += 1
        first = max(len(self._r) - max(n, 1), 0)     # the newest at least: its age

        def tail(d):
            return list(itertools.islice(d, first, None))
        t = np.array(tail(self._t), dtype=np.int64)
        r = np.array(tail(self._r), dtype=np.int64)
        z = np.array(tail(self._z), dtype=bool)
        v = np.array(tail(self._v), dtype=float).reshape(len(t), self.k)
        return judge_instrument(t, r, z, v, stamp_ns, window_ns, still_mm, mono, stale_ns,
                                topic, frames=tail(self._f), expect_frame=expect_frame,
                                kind=self.kind)
