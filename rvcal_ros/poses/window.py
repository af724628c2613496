"""
The recorder's still window: which samples a live capture is judged and averaged over.

More in docs/modules.md, ``rvcal_ros/poses/window.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import WindowRefusal
from .extract import window_motion

# A stamp may run ahead of its receive time by this much more than the least lag before
# it: receive-time jitter, and a simulation running faster than real time (20 times at
# 200 Hz moves the floor by 95 ms per message) stay below it.
JUMP_SLACK_NS = 250_000_000
GAP_FRACTION = 0.5              # the longest gap in a window, as a fraction of it
MIN_SAMPLES = 3                 # samples a window must hold
RECENT_NS = 1_000_000_000       # at least this much receive time describes the stamps


@dataclass
class StillWindow:
    """A window the arm was still over."""

    mean: np.ndarray          # (J,) mean joint values (the units of q)
    samples: int              # samples averaged
    stamp_ns: int             # stamp of its newest sample
    span_ns: int              # stamps from its first sample to its newest


def duration(ns: float) -> str:
    """Format a duration of ``ns`` nanoseconds for a message (us, ms, s, min or h)."""
    s = abs(float(ns)) / 1e9
    if s < 1e-3:
        return f'{s * 1e6:.0f} us'
    if s < 1.0:
        return f'{s * 1e3:.0f} ms'
    if s < 120.0:
        return f'{s:.2f} s'
    if s < 3600.0:
        return f'{s / 60:.1f} min'
    return f'{s / 3600:.1f} h'


def inconsistent_steps(t: np.ndarray, r: np.ndarray, zero: np.ndarray) -> tuple:
    """
    Return (back, jump, mixed): per step between consecutive samples, what is wrong.

    ``t`` stamps (ns), ``r`` receive times (ns, monotonic), ``zero`` whether the message
    carried no stamp; each array of the samples in arrival order. ``jump``: the later
    sample's lag (receive time minus stamp) is below the least lag of the samples before
    it, back to the last step back or change of stamping, by more than ``JUMP_SLACK_NS``.
    """
    t = np.asarray(t, dtype=np.int64)
    r = np.asarray(r, dtype=np.int64)
    ds = np.diff(t)
    back = ds < 0
    mixed = zero[1:] != zero[:-1]
    lag = r - t
    floor = np.empty(len(t) - 1 if len(t) else 0, dtype=np.int64)
    # the floor restarts after every step back or change of stamping (few: a stream
    # with many is refused whatever its jumps)
    starts = [0, *(np.flatnonzero(back | mixed) + 1).tolist(), len(t)]
    for a, b in zip(starts[:-1], starts[1:]):
        if b - 1 > a:
            floor[a:b - 1] = np.minimum.accumulate(lag[a:b - 1])
        # the step into the next segment is judged by back/mixed alone
        if b < len(t) and b - 1 >= a:
            floor[b - 1] = np.iinfo(np.int64).min
    jump = np.zeros(len(floor), dtype=bool)
    ok = floor != np.iinfo(np.int64).min
    jump[ok] = lag[1:][ok] < floor[ok] - JUMP_SLACK_NS
    return back, jump, mixed


def describe_stamps(t: np.ndarray, r: np.ndarray, zero: np.ndarray, topic: str,
                    recent_ns: int = RECENT_NS) -> str:
    """
    Say what is wrong with the stamps of these samples ('' when nothing is).

    Judged over the steps received in the last ``recent_ns`` (so that a stream that is
    wrong all the time is told from one that went wrong once), and the newest
    inconsistency when none is that recent.
    """
    if len(t) < 2:
        return ''
    t, r, zero = (np.asarray(a) for a in (t, r, zero))
    back, jump, mixed = inconsistent_steps(t, r, zero)
    bad = back | jump | mixed
    if not bad.any():
        return ''
    ds, dr = np.diff(t), np.diff(r)
    recent = r[1:] >= r[-1] - recent_ns
    n = int(recent.sum())
    what = f'the JointState stamps on {topic}'
    if (mixed & recent).any():
        k = int(zero[1:][recent].sum())
        return (f'some JointStates on {topic} carry no stamp (zero) and others do ({k} '
                f'of the last {n} unstamped): two publishers, one not stamping?')
    nb = int((bad & recent).sum())
    if n >= 2 and back[recent].all():
        return (f'{what} run backwards (each of the last {n} messages is stamped '
                f'{duration(np.median(-ds[recent]))} before the one before it)')
    if nb >= 2 and not back[recent].any():
        size = ds[jump & recent].max()
        return (f'{what} run ahead of the receive time ({nb} of the last {n} messages '
                f'stamped up to {duration(size)} after the one before it: a clock much '
                'faster than real time?)')
    if nb >= 2:
        size = np.abs(ds[bad & recent]).max()
        return (f'{what} jump back and forth ({nb} of the last {n} messages, by up to '
                f'{duration(size)}): two time bases, e.g. two publishers with different '
                'clocks?')
    i = int(np.flatnonzero(bad)[-1])
    age = (r[-1] - r[i + 1]) / 1e9
    if back[i]:
        return (f'{what} went back {duration(-ds[i])} {age:.2f} s ago (a restarted driver, '
                'clock or bag replay?)')
    if jump[i]:
        return (f'{what} jumped {duration(ds[i])} ahead in {duration(dr[i])} of receive '
                f'time {age:.2f} s ago (a clock step?)')
    return (f'the JointStates on {topic} changed from {"un" if zero[i] else ""}stamped to '
            f'{"un" if zero[i + 1] else ""}stamped {age:.2f} s ago')


def judge_window(t: np.ndarray, r: np.ndarray, q: np.ndarray, zero: np.ndarray,
                 window_ns: int, tolerance, names: list[str], topic: str,
                 unit='deg', scale=1.0) -> StillWindow:
    """
    Return the still window ending at the newest sample; WindowRefusal when there is none.

    ``t``, ``r``, ``zero`` as for :func:`inconsistent_steps`, ``q`` (N, J) the joint
    values; ``scale`` (a number, or one per joint) converts them to ``unit`` (one, or one
    per joint: deg, mm for a prismatic joint), in which every joint's peak-to-peak over
    the window must be within ``tolerance`` (a number, or one per joint).
    """
    t = np.asarray(t, dtype=np.int64)
    r = np.asarray(r, dtype=np.int64)
    zero = np.asarray(zero, dtype=bool)
    n = len(t)
    window_s = window_ns / 1e9
    if n == 0:
        raise WindowRefusal(f'no data yet: no JointState received on {topic}', wait=True)
    back, jump, mixed = inconsistent_steps(t, r, zero)
    bad = np.flatnonzero(back | jump | mixed)
    cut = int(bad[-1]) + 1 if len(bad) else 0
    tr = t[cut:]
    newest = int(tr[-1])
    since = newest - window_ns
    have = (newest - int(tr[0])) / 1e9
    if tr[0] > since:                       # the run does not reach back a whole window
        if cut:
            raise WindowRefusal(
                f'{describe_stamps(t, r, zero, topic, max(RECENT_NS, 2 * window_ns))}: the '
                f'still window is timed by the stamps and needs {window_s:g} s of them '
                f'running forward (have {have:.2f} s)', wait=True)
        held = (int(r[-1]) - int(r[cut])) / 1e9
        if len(tr) >= MIN_SAMPLES and have == 0.0 and held >= window_s:
            raise WindowRefusal(
                f'the last {len(tr)} JointStates on {topic} all carry the same stamp '
                f'({newest / 1e9:.3f} s) over {held:.2f} s of receive time (a paused '
                f'clock?): the still window is timed by the stamps', wait=True)
        raise WindowRefusal(f'only {have:.2f} s of data, need {window_s:g} s', wait=True)
    first = cut + int(np.searchsorted(tr, since, side='left'))
    lo = max(first - 1, cut)                # the sample before the window's start
    gaps = np.diff(t[lo:])
    limit = GAP_FRACTION * window_ns
    if len(gaps) and np.median(gaps) > limit:
        period = float(np.median(gaps))
        raise WindowRefusal(
            f'the JointStates on {topic} come every {duration(period)} (about '
            f'{1e9 / period:.2g} Hz): too few for a still window of {window_s:g} s (at most '
            f'{duration(limit)} apart): raise still_window_s or the publish rate', wait=True)
    if len(gaps) and gaps.max() > limit:
        g = int(np.argmax(gaps))
        ago = (newest - int(t[lo + g + 1])) / 1e9
        raise WindowRefusal(
            f'no JointState on {topic} for {duration(gaps[g])} (stamps), {ago:.2f} s before '
            f'the newest: messages lost or the driver stalled, and nothing vouches for the '
            f'arm over the gap (a window of {window_s:g} s allows {duration(limit)})',
            wait=True)
    k = n - first
    if k < MIN_SAMPLES:
        raise WindowRefusal(
            f'only {k} JointState{"s" if k != 1 else ""} on {topic} in the last '
            f'{window_s:g} s (stamps), need {MIN_SAMPLES}: raise still_window_s or the '
            'publish rate', wait=True)
    qw = np.asarray(q)[first:]
    ptp = window_motion(qw) * scale
    tol = np.broadcast_to(np.asarray(tolerance, dtype=float), ptp.shape)
    units = [unit] * len(ptp) if isinstance(unit, str) else list(unit)
    j = int(np.argmax(ptp / tol))
    if ptp[j] > tol[j]:
        raise WindowRefusal(f'{names[j]} moved {ptp[j]:.2f} {units[j]} in the last '
                            f'{window_s:g} s (tolerance {tol[j]:g} {units[j]})', wait=True)
    return StillWindow(qw.mean(axis=0), k, newest, newest - int(t[first]))
