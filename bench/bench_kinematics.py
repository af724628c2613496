"""
Kinematics against a baseline revision, in one process (run by hand).

    .venv/bin/python bench/bench_kinematics.py [--baseline REV] [--rounds 15]

``Kin.project`` (the ball-bar's residual Jacobian), ``Kin.jacobians`` (a point
instrument's) and ``Kin.joint_jacobian`` (compensation) of this tree and of REV (exported
with ``git archive``; its package imported under another name, which its relative imports
allow), interleaved round by round (who goes first alternating) on the same poses: the
paper robot at 50 poses and the 6-axis arm at 20 000. Each figure is the median over the
rounds of one round's mean time. The results of both trees are checked equal first.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvcal_ros.model import load_model  # noqa: E402
from rvcal_ros.model.kinematics import forward  # noqa: E402
from rvcal_ros.planning.reachable import sample_reachable  # noqa: E402

from benchlib import export  # noqa: E402

CASES = (('rv3aj_paper', 50, 200), ('ur_like_6axis', 20000, 3))   # model, poses, calls


def _mean_time(fn, calls: int) -> float:
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t) / calls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--baseline', default='main', help='git revision (default main)')
    ap.add_argument('--rounds', type=int, default=15)
    args = ap.parse_args()
    tree = export(args.baseline, 'bench_kin_')
    pkgs = Path(tempfile.mkdtemp(prefix='bench_kin_pkg_'))
    try:
        shutil.copytree(tree / 'rvcal_ros', pkgs / 'rvcal_baseline')
        sys.path.insert(0, str(pkgs))
        import rvcal_baseline.model as base_model
        import rvcal_baseline.model.kinematics as base_kin
        print(f'{platform.machine()}, {os.cpu_count()} cores; baseline {args.baseline}; '
              f'median of {args.rounds} rounds')
        for name, n, calls in CASES:
            path = ROOT / 'config' / f'{name}.yaml'
            ours, theirs = load_model(path), base_model.load_model(path)
            rng = np.random.default_rng(1)
            q = sample_reachable(ours, n, rng)
            u = rng.normal(size=(n, 3))
            u /= np.linalg.norm(u, axis=1)[:, None]
            kins = {'this tree': forward(ours, q), 'baseline': base_kin.forward(theirs, q)}
            a, b = kins['this tree'], kins['baseline']
            for x, y in zip((*a.project(u), *a.jacobians(), *a.joint_jacobian()),
                            (*b.project(u), *b.jacobians(), *b.joint_jacobian())):
                assert np.allclose(x, y, rtol=0, atol=1e-12)
            for what in ('project', 'jacobians', 'joint_jacobian'):
                t = {k: [] for k in kins}
                for r in range(args.rounds):       # who goes first alternates
                    for k, kin in list(kins.items())[::1 if r % 2 else -1]:
                        fn = (lambda kin=kin: kin.project(u)) if what == 'project' else \
                            getattr(kin, what)
                        t[k].append(_mean_time(fn, calls))
                now, was = np.median(t['this tree']), np.median(t['baseline'])
                print(f'{name:<14}{n:>6} poses  {what:<15} this tree {now * 1e3:8.3f} ms   '
                      f'baseline {was * 1e3:8.3f} ms   ratio {now / was:.3f}')
    finally:
        shutil.rmtree(tree, ignore_errors=True)
        shutil.rmtree(pkgs, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
