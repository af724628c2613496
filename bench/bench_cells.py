"""
Real cells: the honesty of the predicted distance accuracy, what placements and plans give.

    .venv/bin/python bench/bench_cells.py [--sessions 100] [--only honesty,volume,plan,poses]

1. honesty: over N simulated sessions per cell (truth: the model's identifiable free
   parameters moved by 0.5 deg / 1 mm; poses drawn from the truth's reachable set under
   the cups; 0.01 deg encoder noise), RMS realised distance error / RMS predicted, over
   the pairs of the captured poses (goal 0.9-1.1). Cells: 45 deg and 25 deg cups, one and
   three placements (and, beyond the goal, one poorly conditioned placement in front of
   the robot, where the first-order figure fails).
2. volume: three placements x 30 poses against one x 90, 25 deg cups: realised distance
   error over the working volume of all three (every pose the three placements reach).
3. plan: `rvcal plan --setups 3` against three placements drawn at random from the
   candidate placements of the plate region (30 random poses each): predicted distance
   accuracy over the plan's workspace; median of 20 draws (goal plan <= 0.7 x median).
4. poses: 20 planned (I-optimal) poses against 50 random reachable poses at one
   placement: predicted distance accuracy over what that placement reaches (goal: no
   worse).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvcal_ros.errors import RvcalError  # noqa: E402
from rvcal_ros.estimation import accuracy as AC  # noqa: E402
from rvcal_ros.estimation.calibrate import calibrate  # noqa: E402
from rvcal_ros.model import load_model, model_from_dict  # noqa: E402
from rvcal_ros.planning import placements as PL  # noqa: E402
from rvcal_ros.planning.reachable import sample_reachable  # noqa: E402
from rvcal_ros.simulate import perturb  # noqa: E402

PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
CUPS = ROOT / 'config' / 'rv3aj_paper_cups.yaml'
CELLS = ROOT / 'config' / 'rv3aj_paper_cells.yaml'


def with_cups(path: Path, tilt: float, **values) -> object:
    d = load_model(path).to_dict()
    d['cups'] = {'pivot': {'axis': [0, 0, 1], 'limits_deg': [tilt, tilt]},
                 'tool': {'axis': [0, 0, 1], 'limits_deg': [tilt, tilt]}}
    m = model_from_dict(d, str(path))
    return m.with_values(values) if values else m


def cells():
    return [
        ('45 deg, 1 placement (paper)', with_cups(PAPER, 45.0), 90),
        ('45 deg, 3 placements', with_cups(CELLS, 45.0), 30),
        ('25 deg, 1 placement (cups model)', load_model(CUPS), 90),
        ('25 deg, 3 placements (cells model)', load_model(CELLS), 30),
        ('25 deg, 1 placement in front (400, 0, -150)',
         load_model(CUPS).with_values({'pivot.x': 400.0, 'pivot.z': -150.0}), 90),
    ]


def session(model, truth, per_setup: int, rng):
    """Return captured poses of every setup (truth's reachable set, encoder noise) and setups."""
    qs, S = [], []
    for k in range(model.n_setups):
        q = sample_reachable(truth, per_setup, rng, setup=k)
        qs.append(q + rng.normal(0.0, 1.0, q.shape) * model.q_sigma)
        S.append(np.full(per_setup, k))
    return np.concatenate(qs), np.concatenate(S)


def honesty(n: int) -> None:
    print(f'\n== 1. honesty: realised / predicted distance error over the captured poses '
          f'({n} sessions per cell)')
    head = (f'{"cell":<46}{"ok":>5}{"real RMS":>10}{"pred RMS":>10}{"ratio":>7}'
            f'{"1st-order":>10}{"ratio":>7}{"bootstr.":>9}{"in 0.5-2x":>10}{"s/sess":>8}')
    print(head)
    print('-' * len(head))
    for name, model, per in cells():
        rng = np.random.default_rng(2024)
        real, pred, lin, boot, band, times, refused = [], [], [], 0, 0, [], 0
        for _ in range(n):
            truth = perturb(model, rng)
            q, S = session(model, truth, per, rng)
            t0 = time.perf_counter()
            try:
                res = calibrate(model, q, setup=S if model.n_setups > 1 else None)
            except RvcalError:
                refused += 1
                continue
            acc = AC.predict_accuracy(res, rng=rng)
            times.append(time.perf_counter() - t0)
            qe = res.poses[res.used][AC._spread_subset(len(res.used))]
            r = float(np.sqrt(np.mean(AC.realised_errors(res.calibrated, truth, qe) ** 2)))
            real.append(r)
            pred.append(acc.distance_rms_mm)
            lin.append(acc.linear_rms_mm)
            boot += acc.method == 'bootstrap'
            band += 0.5 <= r / acc.distance_rms_mm <= 2.0
        real, pred, lin = map(np.array, (real, pred, lin))
        k = len(real)
        rr = math.sqrt(np.mean(real ** 2))
        rp = math.sqrt(np.mean(pred ** 2))
        rl = math.sqrt(np.mean(lin ** 2))
        print(f'{name:<46}{k:>5}{rr:>10.3f}{rp:>10.3f}{rr / rp:>7.2f}{rl:>10.3f}'
              f'{rr / rl:>7.2f}{boot:>9}{band:>7}/{k:<2}{np.median(times):>8.2f}'
              + (f'  ({refused} refused)' if refused else ''), flush=True)


def volume(n: int) -> None:
    print(f'\n== 2. realised distance error over the working volume of all three placements '
          f'(25 deg cups; {n} robots)')
    cells_m = load_model(CELLS)
    single = load_model(CUPS)
    front = single.with_values({'pivot.x': 400.0, 'pivot.z': -150.0})
    robot = PL.robot_names(cells_m)
    rng = np.random.default_rng(7)
    out = {'3 x 30 (cells model)': [], '1 x 90 (cups model)': [],
           '1 x 90 in front (400, 0, -150)': []}
    for _ in range(n):
        t3 = perturb(cells_m, rng)
        vals = {r: t3.get(r) for r in robot}
        q_vol = np.concatenate([sample_reachable(t3, 100, rng, setup=k) for k in range(3)])
        q_vol = q_vol[rng.permutation(len(q_vol))[:200]]
        for label, m, per in (('3 x 30 (cells model)', cells_m, 30),
                              ('1 x 90 (cups model)', single, 90),
                              ('1 x 90 in front (400, 0, -150)', front, 90)):
            truth = t3 if m is cells_m else perturb(m, rng).with_values(vals)
            q, S = session(m, truth, per, rng)
            try:
                res = calibrate(m, q, setup=S if m.n_setups > 1 else None)
            except RvcalError:
                out[label].append(np.nan)
                continue
            e = AC.realised_errors(res.calibrated, truth, q_vol)
            out[label].append(float(np.sqrt(np.mean(e ** 2))))
    print(f'{"calibration":<34}{"median":>10}{"RMS":>10}{"max":>10}{"refused":>9}')
    for label, v in out.items():
        v = np.array(v)
        ok = v[np.isfinite(v)]
        print(f'{label:<34}{np.median(ok):>10.3f}{math.sqrt(np.mean(ok ** 2)):>10.3f}'
              f'{ok.max():>10.3f}{np.sum(~np.isfinite(v)):>9}')


def plan_vs_random(draws: int = 20) -> None:
    print(f'\n== 3. plan --setups 3 against three random placements of the plate region '
          f'(30 poses each; {draws} draws)')
    model = load_model(CUPS)
    rng = np.random.default_rng(11)
    region = ((150.0, 550.0, 5), (-200.0, 200.0, 3), (-300.0, 0.0, 4))
    t0 = time.perf_counter()
    cands = PL.candidates(model, PL.pivot_grid(region), PL.model_bars(model),
                          PL.CANDIDATE_POSES, rng)
    crit = PL.DistanceCriterion(model, PL.workspace_sample(cands, PL.WORKSPACE_POSES, rng))
    res = PL.plan_from(model, cands, crit, 3, 30)
    t_plan = time.perf_counter() - t0
    rand = [PL.random_setups(model, cands, 3, 30, crit.M, rng) for _ in range(draws)]
    rand_opt = [PL.random_setups(model, cands, 3, 30, crit.M, rng, optimal_poses=True)
                for _ in range(draws)]
    med = float(np.median(rand))
    print(f'{len(cands)} candidate placements reach a closed loop; workspace '
          f'{len(crit.q)} poses; plan {t_plan:.1f} s')
    print(f'  plan (placements + I-optimal poses)        {res.predicted_rms_mm:8.3f} mm '
          f'= {res.predicted_rms_mm / med:.2f} x the random median (goal <= 0.7)')
    print(f'  plan placements, 30 random poses each      {res.random_rms_mm:8.3f} mm')
    print(f'  random placements, random poses: median    {med:8.3f} mm '
          f'(quartiles {np.percentile(rand, 25):.3f} .. {np.percentile(rand, 75):.3f})')
    print(f'  random placements, I-optimal poses: median {np.median(rand_opt):8.3f} mm')


def planned_poses(draws: int = 20) -> None:
    print('\n== 4. 20 planned poses against 50 random reachable poses at one placement '
          '(cups model)')
    from rvcal_ros.planning import plan
    model = load_model(CUPS)
    rng = np.random.default_rng(5)
    cand = PL.candidates(model, model.pivot[None], PL.model_bars(model), 600, rng)[0]
    crit = PL.DistanceCriterion(model, cand.q)
    A, owner = PL.full_rows([cand], [0])
    pick = PL.i_optimal(A, owner, [20], crit.M)
    planned = PL.distance_rms(A[pick].T @ A[pick], crit.M)
    rand = []
    for _ in range(draws):
        sel = rng.choice(len(A), 50, replace=False)
        rand.append(PL.distance_rms(A[sel].T @ A[sel], crit.M))
    dopt = plan.d_optimal(model, cand.q, 20)
    dval = PL.distance_rms(A[dopt].T @ A[dopt], crit.M)
    med = float(np.median(rand))
    print(f'  20 I-optimal poses        {planned:8.3f} mm = {planned / med:.2f} x the random '
          f'median (goal <= 1)')
    print(f'  20 D-optimal poses        {dval:8.3f} mm')
    print(f'  50 random poses: median   {med:8.3f} mm (quartiles '
          f'{np.percentile(rand, 25):.3f} .. {np.percentile(rand, 75):.3f})')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--sessions', type=int, default=100)
    ap.add_argument('--robots', type=int, default=20)
    ap.add_argument('--only', default='honesty,volume,plan,poses')
    args = ap.parse_args()
    parts = set(args.only.split(','))
    if 'honesty' in parts:
        honesty(args.sessions)
    if 'volume' in parts:
        volume(args.robots)
    if 'plan' in parts:
        plan_vs_random()
    if 'poses' in parts:
        planned_poses()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
