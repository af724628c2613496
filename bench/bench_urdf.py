"""
URDF-scale benchmarks (run by hand: .venv/bin/python bench/bench_urdf.py).

1. Forward kinematics: a 6-joint URDF chain (config/ur5e.urdf, base_link_inertia ->
   wrist_3_link) against the same arm in standard DH (config/ur_like_6axis.yaml), with and
   without the Jacobians the residual needs, at 100 and 20,000 poses.
2. free: auto speed: the whole calibration (identifiability, robust fit, outlier check,
   uncertainty) of the 48-parameter chain from 100 and from 20,000 poses, beside
   scipy.optimize.least_squares (trf, and lm) solving the same weighted problem (the
   same estimated set, residuals and analytic Jacobian) from the same start.
3. Monte-Carlo: 100 simulated UR-class sessions (80 poses, sigma 0.01 deg): spread of
   every estimated parameter against its Cramer-Rao bound, reported std against the
   spread, and the ball-centre distance error of the calibrated URDF.

Figures are medians of repeated runs; the machine is shared, so compare columns of one
run, not runs. ``--quick`` runs fewer sessions and repeats.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvcal_ros.estimation.calibrate import (Options, calibrate,  # noqa: E402
                                            cramer_rao_std, fit)
from rvcal_ros.estimation.identifiability import analyse  # noqa: E402
from rvcal_ros.estimation.residual import pose_sigma, residual  # noqa: E402
from rvcal_ros.model import load_model, model_from_dict  # noqa: E402
from rvcal_ros.model.kinematics import forward  # noqa: E402
from rvcal_ros.model.urdf import model_dict_from_urdf, parse_urdf  # noqa: E402
from rvcal_ros.planning.reachable import sample_reachable  # noqa: E402
from rvcal_ros.simulate import perturb, simulate_session  # noqa: E402

from benchlib import efficiency_figures, median_time, print_efficiency  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DH = load_model(ROOT / 'config' / 'ur_like_6axis.yaml')
# the same numbers read as modified DH: another chain, the same 5 steps per joint
MDH = model_from_dict({**DH.to_dict(), 'convention': 'mdh'}, 'mdh')


def ur_chain() -> object:
    doc = parse_urdf((ROOT / 'config' / 'ur5e.urdf').read_bytes(), 'ur5e.urdf')
    d = model_dict_from_urdf(doc, 'base_link_inertia', 'wrist_3_link', (40, 0, 60),
                             (500, -200, 80), 400)
    return model_from_dict(d, 'ur48')


def fk_speed(m, repeat: int) -> None:
    print('\n1. forward kinematics, 6 joints: urdf chain vs standard and modified DH '
          '(median ms; E alone, and E with the projected Jacobians)')
    print(f'{"poses":>7}{"urdf E":>10}{"dh E":>10}{"mdh E":>10}{"urdf E+J":>11}'
          f'{"dh E+J":>10}{"mdh E+J":>10}')
    rng = np.random.default_rng(0)
    for n in (100, 20000):
        q = rng.uniform(-3, 3, (n, 6))
        u = rng.normal(size=(n, 3))
        r = max(3, repeat if n == 100 else repeat // 10)
        row = []
        for jac in (False, True):
            for model in (m, DH, MDH):
                if jac:
                    fn = lambda model=model: forward(model, q).project(u)   # noqa: E731
                else:
                    fn = lambda model=model: forward(model, q, jacobians=False)  # noqa: E731
                row.append(median_time(fn, r, warm=False) * 1e3)
        print(f'{n:>7}' + ''.join(f'{x:>10.3f}' if i != 3 else f'{x:>11.3f}'
                                  for i, x in enumerate(row)))
    print('   (parameters per joint: urdf 7, dh/mdh 5)')


def _scipy_fit(m, q, names, method):
    from scipy.optimize import least_squares
    idx = m.layout.indices(names)
    base = m.vector.copy()
    sigma = pose_sigma(m, residual(m, q, base, columns=()).dr_dq)

    def parts(x):
        v = base.copy()
        v[idx] = x
        return residual(m, q, v, columns=idx)

    cache = {}

    def fun(x):
        res = parts(x)
        cache['J'] = (x.copy(), res.dr_dp[:, idx] / sigma[:, None])
        return res.r / sigma

    def jac(x):
        if 'J' in cache and np.array_equal(cache['J'][0], x):
            return cache['J'][1]
        return parts(x).dr_dp[:, idx] / sigma[:, None]

    return least_squares(fun, m.vector[idx], jac=jac, method=method, xtol=1e-10,
                         ftol=1e-10, gtol=1e-10)


def speed(m, repeat: int) -> None:
    print(f'\n2. free: auto calibration, {len(m.free)} free parameters (median s)')
    print(f'{"poses":>7}{"rvcal calibrate":>17}{"  (of which analyse)":>20}'
          f'{"rvcal LM fit":>14}{"scipy trf":>11}{"scipy lm":>10}{"rank":>6}'
          f'{"max |dx| vs scipy":>19}')
    rng = np.random.default_rng(3)
    truth = perturb(m, rng)
    for n in (100, 20000):
        q = sample_reachable(truth, n, rng, batch=max(4000, n))
        q = q + rng.normal(0, np.radians(0.01), q.shape)
        calibrate(m, q)                      # warm the generic-rank cache
        r = repeat if n == 100 else max(3, repeat // 10)
        t_cal = median_time(lambda: calibrate(m, q), r, warm=False)
        t_an = median_time(lambda: analyse(m, q), r, warm=False)
        res = calibrate(m, q)
        names = res.ident.estimated
        idx = m.layout.indices(names)
        t_fit = median_time(lambda: fit(m, q, names, m.vector[idx], Options()), r, warm=False)
        t_trf = median_time(lambda: _scipy_fit(m, q, names, 'trf'), r, warm=False)
        t_lm = median_time(lambda: _scipy_fit(m, q, names, 'lm'), r, warm=False)
        # the same problem: the plain (non-robust) fit on all poses
        plain = calibrate(m, q, options=Options(robust=False))
        x = _scipy_fit(m, q, names, 'trf').x
        dx = np.max(np.abs(x - plain.calibrated.vector[m.layout.indices(names)]))
        print(f'{n:>7}{t_cal:>17.3f}{t_an:>20.3f}{t_fit:>14.3f}{t_trf:>11.3f}{t_lm:>10.3f}'
              f'{res.ident.rank:>6}{dx:>19.2e}')
    print('   (rvcal calibrate: identifiability, robust fits, outlier check, refit and '
          'uncertainty; rvcal LM fit and scipy: the plain weighted fit alone)')


def _pairs(E):
    iu = np.triu_indices(len(E), 1)
    return np.linalg.norm(E[:, None] - E[None], axis=2)[iu]


def monte_carlo(m, n_sessions: int) -> None:
    # a truth that differs only where the data can see (comparable parameter by
    # parameter); the distance check below uses a truth that errs everywhere
    truth = perturb(m, np.random.default_rng(1), origins=False)
    everywhere = perturb(m, np.random.default_rng(2))
    errs, stds, crbs, dist = [], [], [], []
    names = None
    changed = 0
    t0 = time.perf_counter()
    for k in range(n_sessions):
        sim = simulate_session(m, 80, seed=1000 + k, truth=truth, rate_hz=50, hold_s=1.0)
        res = calibrate(m, sim.hold_means())
        if names is None:
            names = res.ident.estimated
        if res.ident.estimated != names:       # the held set is the model's, not noise's
            changed += 1
            continue
        errs.append([res.calibrated.get(n) - truth.get(n) for n in names])
        stds.append([res.std[n] for n in names])
        crb = cramer_rao_std(truth, sim.true_poses, names)
        crbs.append([crb[n] for n in names])
        if k < 20:
            sim2 = simulate_session(m, 80, seed=5000 + k, truth=everywhere, rate_hz=50,
                                    hold_s=1.0)
            cal = calibrate(m, sim2.hold_means()).calibrated
            qt = sim2.true_poses
            d_true = _pairs(forward(everywhere, qt, False).E)
            dist.append((np.sqrt(np.mean((_pairs(forward(m, qt, False).E) - d_true) ** 2)),
                         np.sqrt(np.mean((_pairs(forward(cal, qt, False).E) - d_true) ** 2))))
    spread, crb, rep = efficiency_figures(errs, stds, crbs)
    print(f'\n3. Monte-Carlo over {n_sessions} sessions (80 poses, 0.01 deg), '
          f'{len(names)} estimated of {len(m.free)} free '
          f'({time.perf_counter() - t0:.0f} s)')
    print_efficiency(names, spread, crb, rep, 34)
    print(f'sessions whose held set differed from the first one: {changed}')
    print(f'max spread/CRB {np.max(spread / crb):.3f} (goal <= 1.1); std/spread in '
          f'[{np.min(rep / spread):.3f}, {np.max(rep / spread):.3f}] (goal 0.8-1.25)')
    d = np.array(dist)
    print(f'ball-centre distances, truth erring in every origin ({len(d)} sessions): '
          f'nominal {np.median(d[:, 0]):.3f} mm RMS, calibrated {np.median(d[:, 1]):.4f} '
          f'mm RMS (median ratio {np.median(d[:, 1] / d[:, 0]):.4f}; goal < 0.05)')


if __name__ == '__main__':
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--sessions', type=int, default=100)
    a = ap.parse_args()
    model = ur_chain()
    rep = 5 if a.quick else 15
    fk_speed(model, rep * 4)
    speed(model, rep)
    monte_carlo(model, 20 if a.quick else a.sessions)
