"""
The whole ``rvcal calibrate`` process, this tree against a baseline, side by side.

Run by hand: .venv/bin/python bench/bench_calibrate_speed.py [--rounds 5] [--baseline-rev main]
(with PYTHONDONTWRITEBYTECODE unset: otherwise the baseline, a fresh folder, compiles
every module on every run, ~0.1 s, and this tree may not.)

Issue 20's speed goal: with the cross-validation and the placement advice included, a
UR5e calibration (40 poses, ``config/ur5e.yaml``) within 2 s and the paper's robot (50
poses, ``config/rv3aj_paper.yaml``) within 0.8 s, whole process; and the paper's robot
from 15 poses, whose verdict misses the target and so plans the advice. The sessions are
simulated (``rvcal simulate``, seed 1) into a temporary folder; the baseline is
``git archive``d from ``--baseline-rev``. Runs alternate (baseline, this tree with its
reachable-sample cache cold: a fresh ``RVCAL_CACHE_DIR``, this tree with it warm: the
cache of a previous run of the same model), so that a load on the machine hits all
alike; the baseline runs with a fresh ``RVCAL_CACHE_DIR`` too (a baseline that has the
cache would otherwise read the user's, warm). Printed: medians of wall clock and of CPU
time (user + sys of the process), and whether the verdict line (the advice in it) is
the same as the baseline's.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
CASES = (('UR5e, 40 poses', 'ur5e.yaml', 40, 2.0),
         ('paper robot, 50 poses', 'rv3aj_paper.yaml', 50, 0.8),
         ('paper, 15 poses, advice', 'rv3aj_paper.yaml', 15, 0.8))


def export(rev: str) -> Path:
    """Return a folder holding ``git archive rev`` of this repository."""
    out = Path(tempfile.mkdtemp(prefix='rvcal_speed_base_'))
    tar = subprocess.run(['git', 'archive', rev], cwd=ROOT, check=True,
                         capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(out)], input=tar, check=True)
    return out


def run(tree: Path, session: Path, model: Path, out: Path, cache: str | None
        ) -> tuple[float, float, str]:
    """Return (wall s, CPU s, the verdict line) of one ``rvcal calibrate`` process."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if cache is not None:
        env['RVCAL_CACHE_DIR'] = cache
    if out.exists():
        out.unlink()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'calibrate', str(session),
                        '--model', str(model), '--out', str(out)], env=env, cwd=str(tree),
                       capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    line = next((x for x in p.stdout.splitlines() if x.startswith('verdict')), '')
    return wall, cpu, line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--rounds', type=int, default=5)
    ap.add_argument('--baseline-rev', default='main')
    a = ap.parse_args()
    old = export(a.baseline_rev)
    tmp = Path(tempfile.mkdtemp(prefix='rvcal_speed_'))
    print(f'rvcal calibrate, whole process: this tree against {a.baseline_rev} ({old}), '
          f'{a.rounds} rounds interleaved; medians, wall clock s (CPU s)')
    print(f'{"case":<24}{"baseline":>16}{"new, cold cache":>20}{"new, warm cache":>20}'
          f'{"goal":>8}  advice')
    for label, cfg, n, goal in CASES:
        model = CONFIG / cfg
        session = tmp / f'{cfg}_{n}.mcap'
        subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'simulate', '--model',
                        str(model), '--out', str(session), '--poses', str(n), '--seed', '1'],
                       check=True, capture_output=True, cwd=str(ROOT))
        warm = str(tmp / f'cache_{cfg}_{n}')
        run(ROOT, session, model, tmp / 'prime.yaml', warm)       # prime the warm cache
        got = {'old': [], 'cold': [], 'warm': []}
        lines = {'old': set(), 'cold': set(), 'warm': set()}
        for r in range(a.rounds):
            for side in ('old', 'cold', 'warm'):
                tree = old if side == 'old' else ROOT
                cache = {'old': str(tmp / f'old_{cfg}_{n}_{r}'),     # cold too
                         'cold': str(tmp / f'cold_{cfg}_{n}_{r}'), 'warm': warm}[side]
                w, c, line = run(tree, session, model, tmp / f'{side}.yaml', cache)
                got[side].append((w, c))
                lines[side].add(line)

        def med(side):
            x = np.array(got[side])
            return f'{np.median(x[:, 0]):.2f} ({np.median(x[:, 1]):.2f})'
        same = lines['old'] == lines['cold'] == lines['warm']
        print(f'{label:<24}{med("old"):>16}{med("cold"):>20}{med("warm"):>20}{goal:>8.1f}  '
              + ('same verdict line' if same else 'VERDICT LINES DIFFER: '
                 + ' | '.join(f'{k}: {sorted(v)}' for k, v in lines.items())))


if __name__ == '__main__':
    main()
