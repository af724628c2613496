"""
Measurement types: efficiency of each instrument's estimator, and the ball-bar's speed.

Run by hand: .venv/bin/python bench/bench_measure.py [--sessions 100] [--baseline-rev main]

1. Efficiency: for each instrument (fixed ball-bar, distance with one and three stations,
   point on the paper robot and on the 6-axis arm), ``--sessions`` simulated sessions of
   one true robot (new poses and noise each time, encoder noise 0.01 deg plus the
   instrument's own): the spread of every estimate against its Cramér-Rao bound, the
   reported std against the spread, and the realised error of the instrument's accuracy
   quantity against the predicted one.
2. Speed of the fixed ball-bar path, this tree against ``--baseline-rev`` (exported with
   ``git archive`` into a temporary folder) in the same run, alternating: the engine
   (calibrate + predicted accuracy + result YAML, in process) on the paper model, the
   UR5e and the three-placement cell; and the whole ``rvcal calibrate`` process on a
   captured session of the paper model. Medians.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvcal_ros.estimation.accuracy import predict_accuracy, realised_errors  # noqa: E402
from rvcal_ros.estimation.calibrate import calibrate, cramer_rao_std  # noqa: E402
from rvcal_ros.model import load_model, model_from_dict  # noqa: E402
from rvcal_ros.simulate import perturb, simulate_session  # noqa: E402

from benchlib import efficiency_figures, export, print_efficiency  # noqa: E402

CONFIG = ROOT / 'config'


# ----- the instruments ----------------------------------------------------------------
def _robot_free(model) -> list[str]:
    return [n for n in model.free if model.layout.param(n).group in ('joint', 'tool')]


def _without_bar(d: dict, model) -> dict:
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'cups'):
        d.pop(k, None)
    d['uncertainty'] = {k: v for k, v in (d.get('uncertainty') or {}).items()
                        if model.layout.param(k).group in ('joint', 'tool')}
    return d


def point_model(base: str, sigma: float = 0.05, extra=()):
    m = load_model(CONFIG / base)
    d = _without_bar(m.to_dict(), m)
    d['measurement'] = {'type': 'point', 'sigma_mm': sigma, 'frame': 'auto'}
    d['free'] = _robot_free(m) + list(extra)
    return model_from_dict(d, f'{m.name}_point')


def distance_model(stations, sigma: float = 0.01, relative: bool = True):
    m = load_model(CONFIG / 'rv3aj_paper.yaml')
    d = _without_bar(m.to_dict(), m)
    d['measurement'] = {'type': 'distance', 'sigma_mm': sigma, 'relative': relative}
    if len(stations) == 1:
        d['pivot'] = dict(zip('xyz', stations[0][1]))
        d['length0'] = stations[0][2]
        own = ['pivot.x', 'pivot.y', 'pivot.z']
        d['uncertainty'] = {'pivot.y': 0.05}
    else:
        d['setups'] = [{'name': n, 'pivot': dict(zip('xyz', p)), 'length0': l0}
                       for n, p, l0 in stations]
        own = [f'{n}.pivot.{c}' for n, _, _ in stations for c in 'xyz']
        d['uncertainty'] = {f'{stations[0][0]}.pivot.y': 0.05}
    d['free'] = _robot_free(m) + own
    return model_from_dict(d, f'{m.name}_distance{len(stations)}')


def cases():
    paper = load_model(CONFIG / 'rv3aj_paper.yaml')
    return [
        ('ballbar, paper robot', paper, 50),
        ('distance, 1 station (relative)', distance_model([('', (417.0, 0.0, 30.0), 300.0)]),
         50),
        ('distance, 3 stations (relative)', distance_model(
            [('A', (417.0, 0.0, 30.0), 300.0), ('B', (100.0, 350.0, 250.0), 300.0),
             ('C', (150.0, -300.0, -50.0), 300.0)]), 20),
        ('point, paper robot', point_model('rv3aj_paper.yaml', extra=('J5.theta_offset',
                                                                      'tool.x', 'tool.y')),
         40),
        ('point, 6-axis arm', point_model('ur_like_6axis.yaml'), 40),
    ]


def efficiency(label: str, model, n_poses: int, n_sessions: int) -> dict:
    truth = perturb(model, np.random.default_rng(1))
    errs, stds, crbs, ratios, times = [], [], [], [], []
    names = None
    for k in range(n_sessions):
        sim = simulate_session(model, n_poses, seed=1000 + k, truth=truth, rate_hz=50,
                               hold_s=1.0)
        q = sim.hold_means()
        t = time.perf_counter()
        res = calibrate(model, q, setup=sim.hold_setup, values=sim.values)
        times.append(time.perf_counter() - t)
        if names is None:
            names = res.ident.estimated
        assert res.ident.estimated == names
        errs.append([res.calibrated.get(n) - truth.get(n) for n in names])
        stds.append([res.std[n] for n in names])
        crb = cramer_rao_std(truth, sim.true_poses, names, setup=sim.hold_setup)
        crbs.append([crb[n] for n in names])
        acc = predict_accuracy(res, method='linear')
        real = realised_errors(res.calibrated, truth, q[res.used])
        ratios.append(float(np.sqrt(np.mean(real ** 2))) / acc.rms_mm)
    spread, crb, rep = efficiency_figures(errs, stds, crbs)
    print(f'\n{label}: {n_sessions} sessions x {n_poses} poses'
          f'{" per station" if model.n_setups > 1 else ""}, {len(names)} estimated, '
          f'held {", ".join(res.ident.held) or "none"}; calibrate median '
          f'{np.median(times) * 1e3:.1f} ms')
    print_efficiency(names, spread, crb, rep, 24)
    r = np.array(ratios)
    print(f'spread/CRB RMS over parameters {np.sqrt(np.mean((spread / crb) ** 2)):.3f} '
          f'(1-sigma sampling error of one ratio: {1 / np.sqrt(2 * (n_sessions - 1)):.3f})')
    print(f'max spread/CRB {np.max(spread / crb):.3f} (goal <= 1.1); std/spread '
          f'{np.min(rep / spread):.3f}-{np.max(rep / spread):.3f} (goal 0.8-1.25); '
          f'realised/predicted {acc.quantity} error: RMS over sessions '
          f'{np.sqrt(np.mean(r ** 2)):.3f}, median {np.median(r):.3f} (goal 0.8-1.25)')
    return {'label': label, 'max_spread_crb': float(np.max(spread / crb)),
            'ratio_rms': float(np.sqrt(np.mean(r ** 2)))}


# ----- speed: this tree against a baseline tree, same run --------------------------------
TIMER = r'''
import hashlib, json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from rvcal_ros.model import load_model
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.estimation.accuracy import predict_accuracy
from rvcal_ros.output.result import result_yaml
from rvcal_ros.simulate import perturb, simulate_session
C = sys.argv[1] + '/config/'
cases = {}
paper = load_model(C + 'rv3aj_paper.yaml')
q = simulate_session(paper, 50, seed=3, rate_hz=50, hold_s=1.0).hold_means()
cases['paper 50 poses'] = (paper, q, None)
ur = load_model(C + 'ur5e.yaml')
q = simulate_session(ur, 40, seed=2, rate_hz=40, hold_s=0.6).hold_means()
cases['ur5e 40 poses'] = (ur, q, None)
cells = load_model(C + 'rv3aj_paper_cells.yaml')
truth = perturb(cells, np.random.default_rng(31))
qs, S = [], []
for k in range(3):
    s = simulate_session(cells, 30, seed=40 + k, truth=truth, rate_hz=40, hold_s=0.6,
                         setups=[k])
    qs.append(s.hold_means()); S.append(np.full(30, k))
cases['cells 3 x 30 poses'] = (cells, np.concatenate(qs), np.concatenate(S))
def run(name):
    model, q, setup = cases[name]
    res = calibrate(model, q, setup=setup)
    acc = predict_accuracy(res)
    text = result_yaml(res, q, accuracy=acc)
    # the one line that differs between trees: the absolute path of the URDF
    text = '\n'.join(x for x in text.splitlines() if 'source:' not in x)
    return hashlib.sha256(text.encode()).hexdigest()[:12]
for name in cases:
    run(name)
print(json.dumps(list(cases)), flush=True)
for line in sys.stdin:
    name = line.strip()
    c, t = time.process_time(), time.perf_counter()
    h = run(name)
    print(json.dumps([time.process_time() - c, time.perf_counter() - t, h]), flush=True)
'''


class _Timer:
    """A process of one tree that times one engine case per request (interleaving)."""

    def __init__(self, tree: Path):
        self.p = subprocess.Popen([sys.executable, '-c', TIMER, str(tree)], text=True,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.cases = json.loads(self.p.stdout.readline())

    def time(self, name: str) -> list:
        self.p.stdin.write(name + '\n')
        self.p.stdin.flush()
        return json.loads(self.p.stdout.readline())

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait()


def _process(tree: Path, session: Path, model: Path, out: Path) -> float:
    env = dict(os.environ)
    env['PYTHONPATH'] = str(tree)
    t = time.perf_counter()
    subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'calibrate', str(session),
                    '--model', str(model), '--out', str(out)], check=True, env=env,
                   capture_output=True, cwd=str(tree))
    return time.perf_counter() - t


def speed(rev: str, rounds: int) -> None:
    old = export(rev, 'rvcal_baseline_')
    print(f'\nspeed: this tree against {rev} ({old}), interleaved run by run, {rounds} runs '
          f'each; CPU time of the process (wall clock in brackets)')
    timers = {'old': _Timer(old), 'new': _Timer(ROOT)}
    print(f'{"engine (calibrate + accuracy + result YAML)":<46}{"now ms":>14}{rev + " ms":>14}'
          f'{"now/before":>12}')
    for name in timers['new'].cases:
        got = {'old': [], 'new': []}
        for _ in range(rounds):
            for side in ('old', 'new'):
                got[side].append(timers[side].time(name))
        a, b = (np.median([r[0] for r in got[k]]) * 1e3 for k in ('new', 'old'))
        wa, wb = (np.median([r[1] for r in got[k]]) * 1e3 for k in ('new', 'old'))
        same = len({r[2] for r in got['new'] + got['old']}) == 1
        print(f'{name:<46}{a:>7.2f} ({wa:.1f}){b:>7.2f} ({wb:.1f}){a / b:>12.3f}'
              + ('  same result' if same else '  RESULTS DIFFER'))
    for t in timers.values():
        t.close()
    tmp = Path(tempfile.mkdtemp(prefix='rvcal_speed_'))
    model = CONFIG / 'rv3aj_paper.yaml'
    subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'simulate', '--model', str(model),
                    '--out', str(tmp / 'session'), '--poses', '50', '--seed', '4',
                    '--captures'], check=True, capture_output=True, cwd=str(ROOT))
    times = {'new': [], 'old': []}
    for _ in range(rounds):
        times['old'].append(_process(old, tmp / 'session', model, tmp / 'old.yaml'))
        times['new'].append(_process(ROOT, tmp / 'session', model, tmp / 'new.yaml'))
    a, b = np.median(times['new']), np.median(times['old'])
    same = (tmp / 'old.yaml').read_bytes() == (tmp / 'new.yaml').read_bytes()
    print(f'{"rvcal calibrate, whole process, 50 poses":<46}{a * 1e3:>10.1f}{b * 1e3:>12.1f}'
          f'{a / b:>12.3f}  (result files byte-identical: {same})')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--sessions', type=int, default=100)
    ap.add_argument('--baseline-rev', default='main')
    ap.add_argument('--rounds', type=int, default=20)
    ap.add_argument('--skip-speed', action='store_true')
    ap.add_argument('--skip-efficiency', action='store_true')
    ap.add_argument('--cases', default='', help='only the efficiency cases whose label '
                    'contains this text')
    a = ap.parse_args()
    print(f'{datetime.date.today()} {platform.platform()} {platform.machine()} '
          f'cpus={os.cpu_count()} python {platform.python_version()} numpy {np.__version__}')
    if not a.skip_speed:
        speed(a.baseline_rev, a.rounds)
    if not a.skip_efficiency:
        for label, model, n in cases():
            if a.cases in label:
                efficiency(label, model, n, a.sessions)


if __name__ == '__main__':
    main()
