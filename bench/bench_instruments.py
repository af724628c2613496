"""
Pose tables, verify and the ball-bar path's cost of the stored baseline.

Run by hand: .venv/bin/python bench/bench_instruments.py [--baseline-src PATH]

1. The fixed ball-bar path, whole process: ``rvcal calibrate SESSION --model
   rv3aj_paper.yaml --out R.yaml`` (a simulated 40-hold captured session), this tree
   against the source tree ``--baseline-src`` (the same interpreter, runs interleaved,
   medians): what the baseline fit written into every result costs.
2. In process: ``calibrate`` against ``instrument_baseline`` on the same poses (medians).
3. Reading a pose table of 20 000 poses of a point instrument (``read_table``) and
   writing it (``write_table``), medians.
4. ``rvcal verify`` of a point result on a 200-pose held-out table, whole process.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import datetime
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvcal_ros.cli import main  # noqa: E402
from rvcal_ros.estimation.calibrate import calibrate, instrument_baseline  # noqa: E402
from rvcal_ros.model import load_model, model_from_dict  # noqa: E402
from rvcal_ros.poses.table import read_table, write_table  # noqa: E402
from rvcal_ros.simulate import hold_captures, simulate_session  # noqa: E402

from benchlib import median_times  # noqa: E402

PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'


def _run(src: Path, argv: list[str]) -> float:
    code = (f'import sys; sys.path.insert(0, {str(src)!r}); import rvcal_ros; '
            f'assert rvcal_ros.__file__.startswith({str(src)!r}); '
            f'from rvcal_ros.cli import main; sys.exit(main({argv!r}))')
    t0 = time.perf_counter()
    subprocess.run([sys.executable, '-c', code], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _point_model():
    m = load_model(PAPER)
    d = m.to_dict()
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'cups'):
        d.pop(k, None)
    d['uncertainty'] = {}
    d['free'] = [n for n in m.free if m.layout.param(n).group in ('joint', 'tool')]
    d['measurement'] = {'type': 'point', 'sigma_mm': 0.05, 'frame': 'auto'}
    return model_from_dict(d, 'paper_point')


def _quiet(argv: list[str]) -> int:
    """Run rvcal in process with its output swallowed."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def main_bench() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--baseline-src', type=Path, default=None,
                    help='a source tree to compare the ball-bar path with (e.g. a clone of '
                    'main checked out beside this one)')
    ap.add_argument('--runs', type=int, default=7)
    args = ap.parse_args()
    print(f'{platform.machine()}, {datetime.date.today()}, runs {args.runs} (medians)')
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bag = tmp / 'bag'
        assert _quiet(['simulate', '--model', str(PAPER), '--out', str(bag), '--poses', '40',
                       '--seed', '3', '--captures']) == 0
        argv = ['calibrate', str(bag), '--model', str(PAPER), '--out', str(tmp / 'r.yaml')]
        if args.baseline_src is not None:
            ours, base = [], []
            for _ in range(args.runs):
                base.append(_run(args.baseline_src, argv))
                ours.append(_run(ROOT, argv))
            print(f'ball-bar rvcal calibrate --out, whole process: {np.median(ours):.2f} s '
                  f'(baseline {args.baseline_src}: {np.median(base):.2f} s, ratio '
                  f'{np.median(ours) / np.median(base):.3f})')
        model = load_model(PAPER)
        q = hold_captures(simulate_session(model, 40, seed=3))
        tc, tb = median_times(args.runs, lambda: calibrate(model, q),
                              lambda: instrument_baseline(model, q))
        print(f'in process, 40 poses: calibrate {tc * 1e3:.1f} ms, '
              f'instrument_baseline {tb * 1e3:.1f} ms')
        point = _point_model()
        rng = np.random.default_rng(0)
        lim = point.q_limits
        n = 20000
        qq = lim[:, 0] + rng.random((n, point.n_joints)) * (lim[:, 1] - lim[:, 0])
        vv = rng.normal(0.0, 500.0, (n, 3))
        path = tmp / 'big.csv'
        tw, tr = median_times(args.runs, lambda: write_table(path, point, qq, vv),
                              lambda: read_table(path, point))
        print(f'pose table of {n} point poses ({path.stat().st_size / 1e6:.1f} MB): write '
              f'{tw:.3f} s, read {tr:.3f} s')
        mfile, cal, val, res = (tmp / 'point.yaml', tmp / 'cal.csv', tmp / 'val.csv',
                                tmp / 'pr.yaml')
        point.save(mfile)
        truth = tmp / 'truth.yaml'
        assert _quiet(['simulate', '--model', str(mfile), '--out', str(cal), '--poses', '40',
                       '--seed', '1', '--truth-out', str(truth)]) == 0
        assert _quiet(['simulate', '--model', str(mfile), '--out', str(val), '--poses', '200',
                       '--seed', '2', '--true-model', str(truth)]) == 0
        assert _quiet(['calibrate', str(cal), '--model', str(mfile), '--out', str(res)]) == 0
        tv = [_run(ROOT, ['verify', str(res), str(val)]) for _ in range(args.runs)]
        print(f'rvcal verify, point result, 200 held-out poses, whole process: '
              f'{np.median(tv):.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main_bench())
