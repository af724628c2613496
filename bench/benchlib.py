"""
What several benches share: a tree of another revision, median times, efficiency figures.

Imported by the bench scripts (run as ``python bench/bench_*.py``, their folder first on
the path); not a bench itself.
"""
from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def export(ref: str, prefix: str) -> Path:
    """Export the tree of git revision ``ref`` into a new temporary folder (``prefix``...)."""
    out = Path(tempfile.mkdtemp(prefix=f'{prefix}{ref.replace("/", "_")}_'))
    archive = subprocess.run(['git', '-C', str(REPO), 'archive', ref], check=True,
                             capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(out)], input=archive, check=True)
    return out


def median_time(fn, repeat: int, warm: bool = True) -> float:
    """Return the median wall time of ``repeat`` calls of fn (s), after one untimed call."""
    if warm:
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def median_times(runs: int, *fns) -> list[float]:
    """Return the median wall time (s) of each of fns, called in turn ``runs`` times."""
    ts = [[] for _ in fns]
    for _ in range(runs):
        for fn, t in zip(fns, ts):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in ts]


def efficiency_figures(errs, stds, crbs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return per parameter the spread of the estimates, the CRB, and the reported std.

    ``errs``, ``stds``, ``crbs``: (sessions, parameters) estimate minus truth, reported
    std, Cramér-Rao bound. The spread is the sample std over sessions; the CRB depends on
    each session's poses, so its RMS over sessions; the reported std its median.
    """
    errs, stds, crbs = (np.asarray(x, dtype=float) for x in (errs, stds, crbs))
    return (errs.std(axis=0, ddof=1), np.sqrt(np.mean(crbs ** 2, axis=0)),
            np.median(stds, axis=0))


def print_efficiency(names, spread, crb, rep, width: int) -> None:
    """Print the efficiency table: a row per parameter (spread, CRB and their ratios)."""
    print(f'{"parameter":<{width}}{"spread":>10}{"CRB":>10}{"spread/CRB":>12}'
          f'{"std/spread":>12}')
    for i, n in enumerate(names):
        print(f'{n:<{width}}{spread[i]:>10.4f}{crb[i]:>10.4f}{spread[i] / crb[i]:>12.3f}'
              f'{rep[i] / spread[i]:>12.3f}')
