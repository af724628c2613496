"""
The recorder's still-window check in process: what a capture costs, beside main's.

Run by hand: .venv/bin/python bench/bench_still_window.py [--rate 1000] [--ring 10]
[--repeat 2000]

A full ring (``--ring`` seconds at ``--rate`` Hz, 6 joints, a still arm with noise) and
the check a capture runs on it: this tree's (the samples received in the last two
windows plus 1 s, then :func:`rvcal_ros.poses.window.judge_window`: stamps, gaps,
samples, motion) and main's (its ``Ring.window`` and peak-to-peak test, copied here from
main at 33e7a9f, since main's recorder cannot be imported beside this one). Median and
p99 of ``--repeat`` calls, microseconds.
"""
import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rvcal_ros.poses.capture import TAIL_NS, Ring  # noqa: E402
from rvcal_ros.poses.window import judge_window  # noqa: E402

WINDOW_NS = 500_000_000


def main_window(t, q, size, nxt, since_ns):
    """Main's Ring.window: the samples with t >= since (oldest first), and the oldest."""
    order = (np.arange(size) + (nxt - size)) % len(t)
    tt = t[order]
    keep = tt >= since_ns
    return tt[keep].copy(), q[order[keep]], int(tt[0])


def main_check(t, q, size, nxt, newest, tol_deg):
    tw, qw, oldest = main_window(t, q, size, nxt, newest - WINDOW_NS)
    if len(tw) == 0 or oldest > newest - WINDOW_NS:
        raise RuntimeError('short')
    ptp = np.degrees(qw.max(axis=0) - qw.min(axis=0))
    if ptp.max() > tol_deg:
        raise RuntimeError('moved')
    return qw.mean(axis=0), len(tw), int(tw[-1])


def ours_check(ring, last_r, tol_deg, names):
    t, r, z, q = ring.samples(last_r - 2 * WINDOW_NS - TAIL_NS)
    w = judge_window(t, r, q, z, WINDOW_NS, tol_deg, names, '/joint_states', 'deg',
                     180.0 / math.pi)
    return w.mean, w.samples, w.stamp_ns


def timed(f, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        f()
        out.append((time.perf_counter_ns() - t0) / 1000)
    return np.median(out), np.percentile(out, 99)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--ring', type=float, default=10.0, help='seconds held (ring_s)')
    ap.add_argument('--repeat', type=int, default=2000)
    args = ap.parse_args()
    cap = int(args.ring * 2000)                  # the recorder's capacity: ring_s * 2 kHz
    n = int(args.ring * args.rate)
    rng = np.random.default_rng(0)
    period = int(1e9 / args.rate)
    t = np.zeros(cap, dtype=np.int64)
    r = np.zeros(cap, dtype=np.int64)
    z = np.zeros(cap, dtype=bool)
    q = np.zeros((cap, 6))
    t[:n] = 1_700_000_000 * 10**9 + np.arange(n) * period
    r[:n] = 10**9 + np.arange(n) * period + rng.integers(0, 200_000, n).cumsum() // n
    r[:n] = np.maximum.accumulate(r[:n])
    q[:n] = np.radians([10, -40, 60, 20, 30, -15]) + rng.normal(0, np.radians(0.002), (n, 6))
    names = [f'J{k + 1}' for k in range(6)]
    size, nxt = n, n % cap
    ring = Ring(cap, 6)                          # this tree's ring, the same samples
    for k in range(n):
        ring.push(int(t[k]), int(r[k]), bool(z[k]), q[k])
    a = main_check(t, q, size, nxt, int(t[n - 1]), 0.1)
    b = ours_check(ring, int(r[n - 1]), 0.1, names)
    assert a[1] == b[1] and a[2] == b[2] and np.allclose(a[0], b[0])
    base = timed(lambda: main_check(t, q, size, nxt, int(t[n - 1]), 0.1), args.repeat)
    ours = timed(lambda: ours_check(ring, int(r[n - 1]), 0.1, names), args.repeat)
    print(f'ring {args.ring:g} s at {args.rate:g} Hz ({n} samples of {cap}), window 0.5 s '
          f'({a[1]} samples), {args.repeat} checks')
    print(f'  main (33e7a9f)   median {base[0]:8.1f} us   p99 {base[1]:8.1f} us')
    print(f'  this tree        median {ours[0]:8.1f} us   p99 {ours[1]:8.1f} us')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
