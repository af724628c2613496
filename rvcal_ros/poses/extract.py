"""
Poses from the still stretches of a joint-angle stream.

A sample is still when, over the window of ``window_s`` ending at it, every joint
stayed within ``tolerance_deg`` peak to peak. A hold is a run of still samples lasting
at least ``min_hold_s``; ``trim_s`` is cut from both ends (the hand is settling or
starting to move) and the rest is averaged into one pose.

The recorder node applies the same test (:func:`window_motion`) when a capture is
asked for, so a live capture and an offline extraction agree on what 'still' means.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import RvcalError
from ..model.kinematics import DEG


@dataclass
class StillParams:
    window_s: float = 0.5
    tolerance_deg: float = 0.1
    min_hold_s: float = 1.0
    trim_s: float = 0.2

    def validate(self) -> None:
        for k in ('window_s', 'tolerance_deg', 'min_hold_s'):
            if not getattr(self, k) > 0:
                raise RvcalError(f'{k} must be positive')
        if self.trim_s < 0 or 2 * self.trim_s >= self.min_hold_s + self.window_s:
            raise RvcalError('trim_s must be >= 0 and leave part of each hold')


@dataclass
class ExtractedPoses:
    q: np.ndarray            # (H, J) mean joint angles of each hold, rad
    spans: np.ndarray        # (H, 2) start, end time (s) of the averaged part
    samples: np.ndarray      # (H,) samples averaged


def window_motion(q: np.ndarray) -> np.ndarray:
    """Peak-to-peak motion of each joint over the rows of q (rad)."""
    return q.max(axis=0) - q.min(axis=0)


def extract_poses(t: np.ndarray, q: np.ndarray, params: StillParams | None = None
                  ) -> ExtractedPoses:
    """Averaged poses of every still stretch of (t, q); t in seconds, q (S, J) rad."""
    p = params or StillParams()
    p.validate()
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    nj = q.shape[1] if q.ndim == 2 else 0
    if len(t) < 2:
        return _empty(nj)
    order = np.argsort(t, kind='stable')
    t, q = t[order], q[order]
    # window start for each sample: first index with t >= t_i - window
    start = np.searchsorted(t, t - p.window_s, side='left')
    full = t - t[start] >= p.window_s * 0.9          # a whole window behind the sample
    lo_ok = _window_range(q, start, np.arange(len(t))) <= p.tolerance_deg * DEG
    still = full & np.all(lo_ok, axis=1)
    covered = _covered(start, still, len(t))          # a still sample vouches for its window
    d = np.diff(np.concatenate(([0], covered.astype(np.int8), [0])))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1)     # runs [a, b)
    t0, t1 = t[a] + p.trim_s, t[b - 1] - p.trim_s
    lo = np.searchsorted(t, t0)
    hi = np.searchsorted(t, t1, side='right')
    keep = ~(t[b - 1] - t[a] < p.min_hold_s) & (t1 > t0) & (hi - lo >= 1)
    lo, hi, t0, t1 = lo[keep], hi[keep], t0[keep], t1[keep]
    if not len(lo):
        return _empty(nj)
    return ExtractedPoses(_segment_sums(q, lo, hi) / (hi - lo)[:, None],
                          np.column_stack([t0, t1]), hi - lo)


def _empty(nj: int) -> ExtractedPoses:
    return ExtractedPoses(np.zeros((0, nj)), np.zeros((0, 2)), np.zeros(0, dtype=int))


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
class UnsortedStream(RvcalError):
    """Samples fed out of time order (the caller falls back to the whole-array path)."""


class StillExtractor:
    """
    :func:`extract_poses` over a stream fed in blocks.

    Memory is the last window of samples and the tail of the open hold, whatever the
    stream's length.

    ``feed(t, q)`` blocks in time order (non-decreasing ``t``, else UnsortedStream),
    ``gap()`` where samples were lost (a damaged chunk: the hold open there, and one that
    was already still when the stream resumed, are dropped and counted in ``dropped``),
    ``finish()`` for the poses. Holds, spans and sample counts are exactly those of
    :func:`extract_poses` on the whole stream; the means agree to rounding (they are
    summed block by block).
    """

    def __init__(self, params: StillParams | None = None, n_joints: int | None = None):
        p = params or StillParams()
        p.validate()
        self.p = p
        self.nj = n_joints
        self.dropped = 0
        self.samples = 0
        self._poses: list = []
        self._reset_buffer()
        self._open = False          # a hold whose covered run is still growing
        self._pending = None        # a closed run waiting for samples at its end time
        self._after_gap = None      # time of the first sample after a gap

    def _reset_buffer(self):
        self._t = np.empty(0)
        self._q = None
        self._start = np.empty(0, dtype=np.int64)   # absolute window start
        self._still = np.empty(0, dtype=bool)
        self._base = 0                              # absolute index of the buffer's first
        self._last = -np.inf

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
        self.samples += len(t)
        self._last = float(t[-1])
        p = self.p
        m0 = len(self._t)
        bt = np.concatenate([self._t, t])
        bq = q if self._q is None else np.concatenate([self._q, q])
        rel = np.searchsorted(bt, t - p.window_s, side='left')
        full = t - bt[rel] >= p.window_s * 0.9
        ok = _window_range(bq, rel, np.arange(m0, len(bt))) <= p.tolerance_deg * DEG
        still = np.concatenate([self._still, full & np.all(ok, axis=1)])
        start = np.concatenate([self._start, rel + self._base])
        covered = _covered(start, still, len(bt), self._base)
        k = int(np.searchsorted(bt, bt[-1] - p.window_s, side='left'))
        self._track(bt[:k], bq[:k], covered[:k])
        self._t, self._q, self._still, self._start = bt[k:], bq[k:], still[k:], start[k:]
        self._base += k
        self._covered = covered[k:]

    def _flush_all(self) -> None:
        if len(self._t):
            self._track(self._t, self._q, self._covered)
        self._reset_buffer()

    def gap(self) -> None:
        """Mark that samples were lost here."""
        self._flush_all()
        if self._open:
            self._open = False
            self.dropped += 1
        self._resolve_pending()
        self._after_gap = np.nan

    def finish(self) -> ExtractedPoses:
        self._flush_all()
        if self._open:
            self._close()
        self._resolve_pending()
        nj = self.nj or 0
        if not self._poses:
            return _empty(nj)
        q, spans, n = zip(*self._poses)
        return ExtractedPoses(np.array(q), np.array(spans), np.array(n))

    # -- holds
    def _track(self, t, q, cov) -> None:
        n = len(t)
        if not n:
            return
        edges = np.flatnonzero(np.diff(cov.astype(np.int8))) + 1
        bounds = [0, *edges.tolist(), n]
        for s, e in zip(bounds[:-1], bounds[1:]):
            if cov[s]:
                self._resolve_pending()
                self._extend(t[s:e], q[s:e])
                continue
            if self._open:                  # the run ended at the sample before s
                self._close()
            if self._pending is not None:
                self._take_pending(t, q, s, e)

    def _extend(self, t, q) -> None:
        p = self.p
        if not self._open:
            self._open = True
            self._a = float(t[0])
            self._t0 = self._a + p.trim_s
            self._sum = np.zeros(q.shape[1])
            self._cnt = 0
            self._tail_t, self._tail_q = t[:0], q[:0]
            self._cut = (self._after_gap is not None and not np.isnan(self._after_gap)
                         and self._a - self._after_gap < p.window_s)
            self._after_gap = None
        keep = t >= self._t0
        self._tail_t = np.concatenate([self._tail_t, t[keep]])
        self._tail_q = np.concatenate([self._tail_q, q[keep]])
        self._b = float(t[-1])
        k = int(np.searchsorted(self._tail_t, self._b - p.trim_s, side='right'))
        self._add(k)

    def _add(self, k: int) -> None:
        if k:
            self._sum += self._tail_q[:k].sum(axis=0)
            self._cnt += k
            self._tail_t, self._tail_q = self._tail_t[k:], self._tail_q[k:]

    def _close(self) -> None:
        p = self.p
        self._open = False
        t1 = self._b - p.trim_s
        self._add(int(np.searchsorted(self._tail_t, t1, side='right')))
        ok = not (self._b - self._a < p.min_hold_s) and t1 > self._t0
        if self._cut:
            self.dropped += 1
            ok = False
        self._pending = [ok, self._t0, t1, self._sum, self._cnt]

    def _take_pending(self, t, q, s: int, e: int) -> int:
        """
        Put the samples right after a closed run at its end time in its average.

        Only with trim 0, as in the whole-array rule; the hold is done at a later sample.
        """
        t1 = self._pending[2]
        k = s + int(np.searchsorted(t[s:e], t1, side='right'))
        if k > s:
            self._pending[3] = self._pending[3] + q[s:k].sum(axis=0)
            self._pending[4] += k - s
        if k < e:
            self._resolve_pending()
        return k

    def _resolve_pending(self) -> None:
        if self._pending is None:
            return
        ok, t0, t1, total, cnt = self._pending
        self._pending = None
        if ok and cnt >= 1:
            self._poses.append((total / cnt, (t0, t1), cnt))
