"""
Poses from the still stretches of a joint-angle stream.

More in docs/modules.md, ``rvcal_ros/poses/extract.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import RvcalError, UnsortedStream
from ..model.conventions import M_TO_MM
from ..model.kinematics import DEG

SEGMENT = 64     # samples: the grain at which a stretch not still as a whole is shortened
_FIRST = np.zeros(1, dtype=np.intp)


@dataclass
class StillParams:
    window_s: float = 0.5
    tolerance_deg: float = 0.1
    min_hold_s: float = 1.0
    trim_s: float = 0.2
    max_gap_s: float | None = None     # None: half the window
    tolerance_mm: float = 0.1          # a prismatic joint's tolerance

    def validate(self) -> None:
        for k in ('window_s', 'tolerance_deg', 'min_hold_s', 'tolerance_mm'):
            if not getattr(self, k) > 0:
                raise RvcalError(f'{k} must be positive')
        if self.trim_s < 0 or 2 * self.trim_s >= self.min_hold_s + self.window_s:
            raise RvcalError('trim_s must be >= 0 and leave part of each hold')
        if self.max_gap_s is not None and not self.max_gap_s > 0:
            raise RvcalError('max_gap_s must be positive')

    def q_tolerance(self, prismatic=None):
        """
        Return the tolerance in q units: one per joint (rad; m for a prismatic joint).

        ``prismatic``: (J,) which joints are prismatic (None: all revolute, a number).
        """
        if prismatic is None:
            return self.tolerance_deg * DEG
        return np.where(np.asarray(prismatic, dtype=bool), self.tolerance_mm / M_TO_MM,
                        self.tolerance_deg * DEG)

    def scaled(self, factor: float) -> 'StillParams':
        """Return these parameters with both tolerances ``factor`` times larger."""
        from dataclasses import replace
        return replace(self, tolerance_deg=factor * self.tolerance_deg,
                       tolerance_mm=factor * self.tolerance_mm)

    @property
    def gap_s(self) -> float:
        """Return the longest time between two samples that is not a gap in the stream."""
        return self.window_s / 2 if self.max_gap_s is None else float(self.max_gap_s)


@dataclass
class ExtractedPoses:
    q: np.ndarray            # (H, J) mean joint angles of each hold, rad
    spans: np.ndarray        # (H, 2) start, end time (s) of the averaged part
    samples: np.ndarray      # (H,) samples averaged
    gaps: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (G, 2) last
    #                          sample before and first after each gap in the stream, s
    moving: int = 0          # stretches not used: their averaged part moved beyond the
    #                          tolerance, and no part of it long enough did not
    shortened: int = 0       # stretches averaged over their longest still part only


def window_motion(q: np.ndarray) -> np.ndarray:
    """Peak-to-peak motion of each joint over the rows of q (rad)."""
    return q.max(axis=0) - q.min(axis=0)


def extract_poses(t: np.ndarray, q: np.ndarray, params: StillParams | None = None,
                  prismatic=None) -> ExtractedPoses:
    """
    Average the poses of every still stretch of (t, q); t in seconds, q (S, J) rad.

    ``prismatic``: (J,) True for a prismatic joint (its q in m, ``tolerance_mm``).
    """
    p = params or StillParams()
    p.validate()
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    nj = q.shape[1] if q.ndim == 2 else 0
    if len(t) < 2:
        return _empty(nj)
    order = np.argsort(t, kind='stable')
    t, q = t[order], q[order]
    n = len(t)
    tol = p.q_tolerance(prismatic)
    gap = np.zeros(n, dtype=bool)                   # a gap in the stream before sample i
    gap[1:] = np.diff(t) > p.gap_s
    seg = np.maximum.accumulate(np.where(gap, np.arange(n), 0))    # its segment's first
    # window start for each sample: first index with t >= t_i - window, not before a gap
    start = np.maximum(np.searchsorted(t, t - p.window_s, side='left'), seg)
    full = t - t[start] >= p.window_s * 0.9          # a whole window behind the sample
    lo_ok = _window_range(q, start, np.arange(n)) <= tol
    still = full & np.all(lo_ok, axis=1)
    covered = _covered(start, still, n)               # a still sample vouches for its window
    brk = np.ones(n, dtype=bool)                      # no still window holds i - 1 and i
    brk[1:] = ~_linked(start, still, n)[:-1]
    a = np.flatnonzero(covered & brk)                 # runs [a, b)
    bpos = np.append(np.flatnonzero(brk), n)
    b = bpos[np.searchsorted(bpos, a, side='right')]
    gaps = np.column_stack([t[:-1][gap[1:]], t[1:][gap[1:]]]) if gap.any() else \
        np.zeros((0, 2))
    t0, t1 = t[a] + p.trim_s, t[b - 1] - p.trim_s
    lo = np.maximum(np.searchsorted(t, t0, side='left'), a)      # within the stretch
    hi = np.minimum(np.searchsorted(t, t1, side='right'), b)
    keep = ~(t[b - 1] - t[a] < p.min_hold_s) & (t1 > t0) & (hi - lo >= 1)
    lo, hi, t0, t1 = lo[keep], hi[keep], t0[keep], t1[keep]
    means = _segment_sums(q, lo, hi) / (hi - lo)[:, None] if len(lo) else np.zeros((0, nj))
    spans, counts = np.column_stack([t0, t1]), hi - lo
    moving = shortened = 0
    keep = np.ones(len(lo), dtype=bool)
    for k in np.flatnonzero(~np.all(_window_range(q, lo, hi - 1) <= tol, axis=1)).tolist():
        segs = _segments_of(t, q, int(lo[k]), int(hi[k]))
        part = _longest_still(segs, tol, p.min_hold_s - 2 * p.trim_s)
        if part is None:
            moving += 1
            keep[k] = False
            continue
        shortened += 1
        means[k], spans[k], counts[k] = part
    if not keep.any():
        return _empty(nj, gaps, moving, shortened)
    return ExtractedPoses(means[keep], spans[keep], counts[keep], gaps, moving, shortened)


def _segments_of(t: np.ndarray, q: np.ndarray, lo: int, hi: int) -> tuple:
    """Return (sum, min, max, count, first t, last t) of q[lo:hi] in SEGMENT-sample pieces."""
    cuts = np.arange(lo, hi, SEGMENT)
    ends = np.append(cuts[1:], hi)
    part = q[lo:hi]
    rel = cuts - lo
    return (np.add.reduceat(part, rel, axis=0), np.minimum.reduceat(part, rel, axis=0),
            np.maximum.reduceat(part, rel, axis=0), ends - cuts, t[cuts], t[ends - 1])


def _longest_still(segs: tuple, tol, min_s: float):
    """
    Return (mean, span, samples) of the longest run of segments within ``tol``, or None.

    The run with the most samples whose joints all stay within the tolerance peak to peak
    (the earliest of equals); None when it lasts less than ``min_s``. Binary lifting over
    sparse tables of the segments' minima and maxima: every start is extended at once.
    """
    total, mins, maxs, n, first, last = segs
    S = len(n)
    tmin, tmax = [mins], [maxs]
    while (1 << len(tmin)) <= S:
        h = 1 << (len(tmin) - 1)
        tmin.append(np.minimum(tmin[-1][:-h], tmin[-1][h:]))
        tmax.append(np.maximum(tmax[-1][:-h], tmax[-1][h:]))
    start = np.arange(S)
    end = start.copy()
    cmin = np.full(mins.shape, np.inf)
    cmax = np.full(maxs.shape, -np.inf)
    for lv in reversed(range(len(tmin))):
        step = 1 << lv
        ok = end + step <= S
        idx = np.minimum(end, len(tmin[lv]) - 1)
        nmin = np.minimum(cmin, tmin[lv][idx])
        nmax = np.maximum(cmax, tmax[lv][idx])
        ok &= np.all(nmax - nmin <= tol, axis=1)
        cmin[ok], cmax[ok], end[ok] = nmin[ok], nmax[ok], end[ok] + step
    csum = np.concatenate(([0], np.cumsum(n)))
    size = csum[end] - csum[start]
    i = int(np.argmax(size))
    j = int(end[i])
    if not size[i] or last[j - 1] - first[i] < min_s:
        return None
    return (total[i:j].sum(axis=0) / size[i], (float(first[i]), float(last[j - 1])),
            int(size[i]))


def _empty(nj: int, gaps=None, moving: int = 0, shortened: int = 0) -> ExtractedPoses:
    return ExtractedPoses(np.zeros((0, nj)), np.zeros((0, 2)), np.zeros(0, dtype=int),
                          np.zeros((0, 2)) if gaps is None else gaps, moving, shortened)


def _segment_sums(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sum of q[lo[k]:hi[k]] per k, for ordered disjoint non-empty segments."""
    qz = np.vstack([q, np.zeros((1, q.shape[1]))])
    idx = np.empty(2 * len(lo), dtype=np.int64)
    idx[0::2], idx[1::2] = lo, hi
    return np.add.reduceat(qz, idx, axis=0)[0::2]


def _covered(start: np.ndarray, still: np.ndarray, n: int, base: int = 0) -> np.ndarray:
    """covered[j] for j in [base, base + n): some still i >= j has start[i] <= j."""
    i = np.flatnonzero(still)
    lo = np.maximum(start[i] - base, 0)
    mark = np.bincount(lo, minlength=n + 1)[:n + 1] - np.bincount(i + 1, minlength=n + 1)[:n + 1]
    return np.cumsum(mark[:-1]) > 0


def _linked(start: np.ndarray, still: np.ndarray, n: int, base: int = 0) -> np.ndarray:
    """linked[j] for j in [base, base + n): some still i > j has start[i] <= j (holds j, j+1)."""
    i = np.flatnonzero(still & (start < np.arange(len(start)) + base))
    lo = np.maximum(start[i] - base, 0)
    mark = np.bincount(lo, minlength=n + 1)[:n + 1] - np.bincount(i, minlength=n + 1)[:n + 1]
    return np.cumsum(mark[:-1]) > 0


def _window_range(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """
    Return max - min of q[lo[k]:hi[k]+1] per column, for every query k.

    A sparse table, built only up to the longest window asked for.
    """
    out = np.empty((len(lo), q.shape[1]))
    if not len(lo):
        return out
    length = hi - lo + 1
    level = np.frexp(length.astype(np.float64))[1] - 1     # floor(log2(length)), exact
    tab_max = tab_min = q
    for lv in range(int(level.max()) + 1):
        if lv:
            k = 1 << (lv - 1)
            tab_max = np.maximum(tab_max[:-k], tab_max[k:])
            tab_min = np.minimum(tab_min[:-k], tab_min[k:])
        sel = np.flatnonzero(level == lv)
        if not sel.size:
            continue
        a, b = lo[sel], hi[sel] - (1 << lv) + 1
        out[sel] = (np.maximum(tab_max[a], tab_max[b]) - np.minimum(tab_min[a], tab_min[b]))
    return out


# ============================================================================ streaming
class StillExtractor:
    """
    :func:`extract_poses` over a stream fed in blocks.

    Memory is the last window of samples and the tail of the open hold, whatever the
    stream's length.

    ``feed(t, q)`` blocks in time order (non-decreasing ``t``, else UnsortedStream),
    ``gap()`` where samples were lost (a damaged chunk: the hold open there, and one that
    was already still when the stream resumed, are dropped and counted in ``dropped``),
    ``finish()`` for the poses. Holds, spans, sample counts, gaps and ``moving`` are exactly
    those of :func:`extract_poses` on the whole stream; the means agree to rounding (they
    are summed block by block).
    """

    def __init__(self, params: StillParams | None = None, n_joints: int | None = None,
                 probe: bool = False, prismatic=None):
        """
        Start an extraction.

        ``probe``: also keep how still the stillest window was (``stillest``: its peak to
        peak motion in tolerances, i.e. 1.0 is just at the tolerance, and
        ``stillest_joint``: the joint that moved most in it), for saying why a stream gave
        no pose. ``prismatic``: (J,) True for a prismatic joint (``tolerance_mm``).
        """
        p = params or StillParams()
        p.validate()
        self.p = p
        self.nj = n_joints
        self.probe = probe
        self.stillest, self.stillest_joint = np.inf, -1
        self.stretches = 0          # stretches closed (holds or not)
        self.longest_s = 0.0        # the longest of them
        self.dropped = 0
        self.samples = 0
        self.t_first = 0.0          # time of the first sample fed
        self.moving = 0
        self.shortened = 0
        self.gaps: list = []        # (last sample before, first after) of each stream gap
        self._tol = p.q_tolerance(prismatic)     # (J,) or one, q units
        self._poses: list = []
        self._last = -np.inf        # time of the last sample fed (order check)
        self._reset_buffer()
        self._open = False          # a stretch is open (its samples are being summed)
        self._link_prev = False     # a still window holds the last sample tracked and the next
        self._after_gap = None      # time of the first sample after a damaged chunk

    def _reset_buffer(self):
        self._t = np.empty(0)
        self._q = None
        self._start = np.empty(0, dtype=np.int64)   # absolute window start
        self._still = np.empty(0, dtype=bool)
        self._covered = np.empty(0, dtype=bool)
        self._linked = np.empty(0, dtype=bool)      # a still window holds it and the next
        self._base = 0                              # absolute index of the buffer's first
        self._seg = 0                               # absolute index of the segment's first
        self._prev = None                           # time of the last sample, None: none

    # -- input
    def feed(self, t, q) -> None:
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float)
        if not len(t):
            return
        if q.ndim != 2 or len(q) != len(t):
            raise RvcalError('feed: q must be (len(t), joints)')
        if self.nj is None:
            self.nj = q.shape[1]
        if t[0] < self._last or (len(t) > 1 and np.any(np.diff(t) < 0)):
            raise UnsortedStream('samples out of time order')
        if self._after_gap is not None and np.isnan(self._after_gap):
            self._after_gap = float(t[0])
        if not self.samples:
            self.t_first = float(t[0])
        self.samples += len(t)
        self._last = float(t[-1])
        p = self.p
        m0 = len(self._t)
        bt = np.concatenate([self._t, t])
        bq = q if self._q is None else np.concatenate([self._q, q])
        prevs = np.concatenate(([np.nan if self._prev is None else self._prev], t[:-1]))
        gapf = (t - prevs) > p.gap_s                # NaN: no sample before, no gap
        if gapf.any():
            self.gaps += list(zip(prevs[gapf].tolist(), t[gapf].tolist()))
        self._prev = float(t[-1])
        if gapf.any():
            absi = self._base + m0 + np.arange(len(t))
            seg = np.maximum.accumulate(np.where(gapf, absi, self._seg))
            self._seg = int(seg[-1])
        else:                                       # the common case: one segment
            seg = self._seg
        rel = np.maximum(np.searchsorted(bt, t - p.window_s, side='left'), seg - self._base)
        full = t - bt[rel] >= p.window_s * 0.9
        motion = _window_range(bq, rel, np.arange(m0, len(bt)))
        if self.probe and full.any():
            share = motion[full] / self._tol     # motion in tolerances: one rule per kind
            worst = share.max(axis=1)
            k = int(np.argmin(worst))
            if worst[k] < self.stillest:
                self.stillest = float(worst[k])
                self.stillest_joint = int(np.argmax(share[k]))
        still = np.concatenate([self._still, full & np.all(motion <= self._tol, axis=1)])
        start = np.concatenate([self._start, rel + self._base])
        covered = _covered(start, still, len(bt), self._base)
        linked = _linked(start, still, len(bt), self._base)
        k = int(np.searchsorted(bt, bt[-1] - p.window_s, side='left'))
        self._track(bt[:k], bq[:k], covered[:k], linked[:k])
        self._t, self._q, self._still, self._start = bt[k:], bq[k:], still[k:], start[k:]
        self._covered, self._linked = covered[k:], linked[k:]
        self._base += k

    def _flush_all(self) -> None:
        if len(self._t):
            self._track(self._t, self._q, self._covered, self._linked)
        self._reset_buffer()
        self._link_prev = False

    def gap(self) -> None:
        """Mark that samples were lost here."""
        self._flush_all()
        if self._open:
            self._open = False
            self.dropped += 1
        self._after_gap = np.nan

    def finish(self) -> ExtractedPoses:
        self._flush_all()
        if self._open:
            self._close()
        nj = self.nj or 0
        gaps = np.array(self.gaps, dtype=float).reshape(-1, 2)
        if not self._poses:
            return _empty(nj, gaps, self.moving, self.shortened)
        q, spans, n = zip(*self._poses)
        return ExtractedPoses(np.array(q), np.array(spans), np.array(n), gaps, self.moving,
                              self.shortened)

    # -- holds
    def _track(self, t, q, cov, linked) -> None:
        """Extend or close stretches with samples whose covered and linked status is final."""
        n = len(t)
        if not n:
            return
        brk = np.empty(n, dtype=bool)         # no still window holds the sample before
        brk[0] = not self._link_prev
        brk[1:] = ~linked[:-1]
        self._link_prev = bool(linked[-1])
        bpos = np.append(np.flatnonzero(brk), n)
        if self._open:
            if brk[0]:
                self._close()
            else:                             # the open stretch goes on
                e = int(bpos[0])
                self._extend(t[:e], q[:e])
                if e < n:
                    self._close()
        starts = np.flatnonzero(cov & brk)
        ends = bpos[np.searchsorted(bpos, starts, side='right')]
        for s, e in zip(starts.tolist(), ends.tolist()):
            self._begin(float(t[s]))
            self._extend(t[s:e], q[s:e])
            if e < n:
                self._close()

    def _begin(self, a: float) -> None:
        p = self.p
        self._open = True
        self._a = self._b = a
        self._t0 = a + p.trim_s
        self._sum = np.zeros(self.nj or 0)
        self._lo = self._hi = None
        self._cnt = 0
        self._segs = _SegmentBuilder()
        self._tail_t, self._tail_q = np.empty(0), np.empty((0, self.nj or 0))
        self._cut = (self._after_gap is not None and not np.isnan(self._after_gap)
                     and a - self._after_gap < p.window_s)
        self._after_gap = None

    def _extend(self, t, q) -> None:
        keep = t >= self._t0
        self._tail_t = np.concatenate([self._tail_t, t[keep]])
        self._tail_q = np.concatenate([self._tail_q, q[keep]])
        self._b = float(t[-1])
        self._add(int(np.searchsorted(self._tail_t, self._b - self.p.trim_s, side='right')))

    def _add(self, k: int) -> None:
        if k:
            part = self._tail_q[:k]
            # reduceat, not sum/min/max(axis=0): several times faster on (k, joints) rows
            self._sum += np.add.reduceat(part, _FIRST, axis=0)[0]
            lo = np.minimum.reduceat(part, _FIRST, axis=0)[0]
            hi = np.maximum.reduceat(part, _FIRST, axis=0)[0]
            self._lo = lo if self._lo is None else np.minimum(self._lo, lo)
            self._hi = hi if self._hi is None else np.maximum(self._hi, hi)
            self._cnt += k
            self._segs.add(self._tail_t[:k], part)
            self._tail_t, self._tail_q = self._tail_t[k:], self._tail_q[k:]

    def _close(self) -> None:
        p = self.p
        self._open = False
        self.stretches += 1
        self.longest_s = max(self.longest_s, self._b - self._a)
        t1 = self._b - p.trim_s
        self._add(int(np.searchsorted(self._tail_t, t1, side='right')))
        ok = not (self._b - self._a < p.min_hold_s) and t1 > self._t0 and self._cnt >= 1
        if self._cut:
            self.dropped += 1
            ok = False
        if ok and np.any(self._hi - self._lo > self._tol):
            part = _longest_still(self._segs.arrays(), self._tol, p.min_hold_s - 2 * p.trim_s)
            if part is None:                  # not still as a whole, no part long enough
                self.moving += 1
            else:
                self.shortened += 1
                self._poses.append(part)
            ok = False
        if ok:
            self._poses.append((self._sum / self._cnt, (self._t0, t1), self._cnt))


class _SegmentBuilder:
    """
    Per SEGMENT samples of a stretch's averaged part: sum, min, max, count, first/last t.

    Only needed for a stretch that is not still as a whole (rare), so the samples are kept
    (views of the blocks they came in) and folded into segments only when asked, or when
    more than ``_FOLD`` of them are waiting: memory stays bounded for a stretch of any
    length, and an ordinary hold costs nothing here.
    """

    _FOLD = 1 << 17

    def __init__(self):
        self.parts: list = []
        self.waiting: list = []           # (t, q) not folded yet
        self.n = 0

    def add(self, t, q) -> None:
        self.waiting.append((t, q))
        self.n += len(t)
        if self.n >= self._FOLD:
            self._fold(final=False)

    def _fold(self, final: bool) -> None:
        if not self.waiting:
            return
        t = np.concatenate([w[0] for w in self.waiting])
        q = np.concatenate([w[1] for w in self.waiting])
        full = len(t) if final else len(t) // SEGMENT * SEGMENT
        if full:
            cuts = np.arange(0, full, SEGMENT)
            ends = np.append(cuts[1:], full)
            self.parts.append((np.add.reduceat(q[:full], cuts, axis=0),
                               np.minimum.reduceat(q[:full], cuts, axis=0),
                               np.maximum.reduceat(q[:full], cuts, axis=0),
                               ends - cuts, t[cuts], t[ends - 1]))
        self.waiting = [(t[full:], q[full:])] if full < len(t) else []
        self.n = len(t) - full

    def arrays(self) -> tuple:
        self._fold(final=True)
        return tuple(np.concatenate([p[i] for p in self.parts]) for i in range(6))


# ============================================================================ hints
HINT_FACTORS = (1.5, 2, 3, 5, 8, 12, 20, 30, 50, 100)


class StillnessProbe:
    """
    Say why a stream gave no pose; fed as :class:`StillExtractor` is.

    It runs the extraction at the given tolerance (keeping the stillest window and the
    longest stretch) and at larger tolerances (``HINT_FACTORS`` times it), so that
    :meth:`hint` can say how still the stream's stillest stretches were and which
    tolerance would take them. Used only after an extraction found nothing: it costs
    one more pass over the stream.
    """

    def __init__(self, params: StillParams | None, joint_names: list, prismatic=None):
        p = params or StillParams()
        self.p, self.names = p, list(joint_names)
        self.prismatic = (np.zeros(len(self.names), dtype=bool) if prismatic is None
                          else np.asarray(prismatic, dtype=bool))
        self.base = StillExtractor(p, len(self.names), probe=True, prismatic=self.prismatic)
        self.wider = [(f, StillExtractor(p.scaled(f), len(self.names),
                                         prismatic=self.prismatic)) for f in HINT_FACTORS]
        self.dt: list = []

    def feed(self, t, q) -> None:
        if len(self.dt) < 10_000 and len(t) > 1:
            self.dt += np.diff(t)[:10_000].tolist()
        for ex in (self.base, *(e for _, e in self.wider)):
            ex.feed(t, q)

    def gap(self) -> None:
        for ex in (self.base, *(e for _, e in self.wider)):
            ex.gap()

    def hint(self) -> str:
        """Return one clause: how still the stream was, and what would take its holds."""
        p, base = self.p, self.base
        found = base.finish()
        counts = [(f, len(ex.finish().q)) for f, ex in self.wider]
        rate = ''
        dt = np.asarray([d for d in self.dt if d > 0])
        if len(dt):
            rate = f'; the stream runs at about {1.0 / float(np.median(dt)):.3g} Hz'
        if found.gaps.shape[0]:
            rate += (f' with {len(found.gaps)} gap{"s" if len(found.gaps) != 1 else ""} '
                     f'longer than {p.gap_s:g} s (--max-gap)')
        if len(found.q):
            return ''
        if not np.isfinite(base.stillest):
            return (f'no {p.window_s:g} s window of the stream is complete (--still-window)'
                    + rate)
        best = max((n for _, n in counts), default=0)
        take = next((tol for tol, n in counts if n == best), None) if best else None
        j = base.stillest_joint if 0 <= base.stillest_joint < len(self.names) else -1
        joint = self.names[j] if j >= 0 else '?'
        slide = bool(self.prismatic[j]) if j >= 0 else False
        unit, tol = ('mm', p.tolerance_mm) if slide else ('deg', p.tolerance_deg)
        within = self._tolerance_text(p)
        if base.stillest > 1.0:
            text = (f'no {p.window_s:g} s window was still within {within}: '
                    f'the stillest moved {base.stillest * tol:.3g} {unit} ({joint} the most)')
        elif base.moving:
            text = (f'{base.moving} stretch{"es" if base.moving != 1 else ""} of at least '
                    f'{p.min_hold_s:g} s crept more than {within} over '
                    f'{"their" if base.moving != 1 else "its"} span')
        else:
            text = (f'{base.stretches} still stretch{"es" if base.stretches != 1 else ""}, '
                    f'the longest {base.longest_s:.2g} s: shorter than the {p.min_hold_s:g} s '
                    f'a hold needs (--min-hold)')
        if take is not None:
            text += (f'; {self._flags(p.scaled(take))} would take {best} hold'
                     f'{"s" if best != 1 else ""} (if the arm was still there: the encoder '
                     'noise or vibration may be above the tolerance)')
        else:
            text += (f'; not even {self._flags(p.scaled(counts[-1][0]))} takes a hold: is '
                     'the arm ever held still?')
        return text + rate

    def _tolerance_text(self, p: StillParams) -> str:
        if self.prismatic.all() and len(self.prismatic):
            return f'{p.tolerance_mm:g} mm'
        return f'{p.tolerance_deg:g} deg' + (f' ({p.tolerance_mm:g} mm prismatic)'
                                             if self.prismatic.any() else '')

    def _flags(self, p: StillParams) -> str:
        out = [] if self.prismatic.all() and len(self.prismatic) else \
            [f'--still-tolerance {p.tolerance_deg:.3g}']
        if self.prismatic.any():
            out.append(f'--still-tolerance-mm {p.tolerance_mm:.3g}')
        return ' '.join(out)
