"""Poses from the still stretches of a joint-angle stream.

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

from .errors import RvcalError
from .model.kinematics import DEG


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
    empty = ExtractedPoses(np.zeros((0, nj)), np.zeros((0, 2)), np.zeros(0, dtype=int))
    if len(t) < 2:
        return empty
    order = np.argsort(t, kind='stable')
    t, q = t[order], q[order]
    # window start for each sample: first index with t >= t_i - window
    start = np.searchsorted(t, t - p.window_s, side='left')
    full = t - t[start] >= p.window_s * 0.9          # a whole window behind the sample
    # running max/min over variable windows via a sparse table (O(S log S))
    lo_ok = _window_range(q, start) <= p.tolerance_deg * DEG
    still = full & np.all(lo_ok, axis=1)
    # a still sample vouches for its whole window
    mark = np.zeros(len(t) + 1, dtype=int)
    idx = np.flatnonzero(still)
    np.add.at(mark, start[idx], 1)
    np.add.at(mark, idx + 1, -1)
    covered = np.cumsum(mark[:-1]) > 0
    runs = _runs(covered)
    qs, spans, counts = [], [], []
    for a, b in runs:                              # [a, b) sample indices
        t0, t1 = t[a] + p.trim_s, t[b - 1] - p.trim_s
        if t[b - 1] - t[a] < p.min_hold_s or t1 <= t0:
            continue
        sel = slice(np.searchsorted(t, t0), np.searchsorted(t, t1, side='right'))
        if sel.stop - sel.start < 1:
            continue
        qs.append(q[sel].mean(axis=0))
        spans.append((t0, t1))
        counts.append(sel.stop - sel.start)
    if not qs:
        return empty
    return ExtractedPoses(np.array(qs), np.array(spans), np.array(counts))


def _window_range(q: np.ndarray, start: np.ndarray) -> np.ndarray:
    """max - min of q[start[i]:i+1] for every i, per column (sparse table)."""
    n = len(q)
    tab_max, tab_min = [q], [q]
    k = 1
    while 2 * k <= n:
        tab_max.append(np.maximum(tab_max[-1][:-k], tab_max[-1][k:]))
        tab_min.append(np.minimum(tab_min[-1][:-k], tab_min[-1][k:]))
        k *= 2
    end = np.arange(n)
    length = end - start + 1
    level = np.floor(np.log2(length)).astype(int)
    out = np.empty_like(q)
    for lv in np.unique(level):
        sel = np.flatnonzero(level == lv)
        span = 1 << lv
        a, b = start[sel], end[sel] - span + 1
        mx = np.maximum(tab_max[lv][a], tab_max[lv][b])
        mn = np.minimum(tab_min[lv][a], tab_min[lv][b])
        out[sel] = mx - mn
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate(([0], mask.astype(int), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))
