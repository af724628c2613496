"""
Calibration engine benchmarks (run by hand: .venv/bin/python bench/bench_engine.py).

1. Efficiency: over many simulated sessions (paper model, 50 poses, sigma 0.01 deg) the
   spread of every identifiable estimate against its Cramér-Rao bound, and the
   reported std against the observed spread.
2. Outliers: 4 of 60 poses with a 2-4 mm gross error: how many are rejected, and the
   accuracy against the same session without them.
3. Speed: one calibration of 50 poses x 11 parameters; 20,000 poses x 14 parameters
   (6-axis) against scipy.optimize.least_squares with a finite-difference Jacobian.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvcal_ros.estimation.calibrate import Options, calibrate, cramer_rao_std  # noqa: E402
from rvcal_ros.model import load_model  # noqa: E402
from rvcal_ros.estimation.residual import pose_sigma, residual  # noqa: E402
from rvcal_ros.simulate import perturb, simulate_session  # noqa: E402
from rvcal_ros.estimation.solver import levenberg_marquardt  # noqa: E402

from benchlib import efficiency_figures, median_time, print_efficiency  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = load_model(ROOT / 'config' / 'rv3aj_paper.yaml')
SIX = load_model(ROOT / 'config' / 'ur_like_6axis.yaml')


def efficiency(n_sessions: int) -> None:
    truth = perturb(PAPER, np.random.default_rng(1))
    errs, stds, crbs = [], [], []
    for k in range(n_sessions):
        sim = simulate_session(PAPER, 50, seed=1000 + k, truth=truth, rate_hz=50, hold_s=1.0)
        res = calibrate(PAPER, sim.hold_means())
        names = res.ident.estimated
        errs.append([res.calibrated.get(n) - truth.get(n) for n in names])
        stds.append([res.std[n] for n in names])
        crb = cramer_rao_std(truth, sim.true_poses, names)
        crbs.append([crb[n] for n in names])
    errs = np.array(errs)
    # the CRB depends on the poses, which differ per session: compare with its RMS
    spread, crb, rep = efficiency_figures(errs, stds, crbs)
    print(f'\n1. efficiency over {n_sessions} sessions (50 poses, 0.01 deg)')
    print_efficiency(names, spread, crb, rep, 18)
    print(f'max spread/CRB {np.max(spread / crb):.3f} (goal <= 1.1); std/spread in '
          f'[{np.min(rep / spread):.3f}, {np.max(rep / spread):.3f}] (goal 0.8-1.25); '
          f'mean bias/spread max {np.max(np.abs(errs.mean(0)) / spread):.3f}')


def outliers(n_sessions: int) -> None:
    caught, false_pos, ratio = 0, 0, []
    for k in range(n_sessions):
        sim = simulate_session(PAPER, 60, seed=5000 + k, rate_hz=50, hold_s=1.0, n_gross=4)
        q = sim.hold_means()
        res = calibrate(PAPER, q)
        rej = {r.index for r in res.rejected}
        caught += len(rej & set(sim.gross.tolist()))
        false_pos += len(rej - set(sim.gross.tolist()))
        clean = calibrate(PAPER, np.delete(q, sim.gross, axis=0))
        names = clean.ident.estimated
        e_out = np.array([res.calibrated.get(n) - sim.truth.get(n) for n in names])
        e_cln = np.array([clean.calibrated.get(n) - sim.truth.get(n) for n in names])
        s = np.array([clean.std[n] for n in names])
        ratio.append(np.sqrt(np.mean((e_out / s) ** 2)) / np.sqrt(np.mean((e_cln / s) ** 2)))
    print(f'\n2. outliers over {n_sessions} sessions (60 poses, 4 with 2-4 mm)')
    print(f'gross errors rejected {caught} of {4 * n_sessions}; false rejections '
          f'{false_pos}; accuracy ratio (std-normalised RMS error, with/without the 4) '
          f'median {np.median(ratio):.3f}, max {np.max(ratio):.3f} (goal <= 1.2)')


def speed() -> None:
    sim = simulate_session(PAPER, 50, seed=3, rate_hz=50, hold_s=1.0)
    q = sim.hold_means()
    t_full = median_time(lambda: calibrate(PAPER, q), 30)
    t_plain = median_time(lambda: calibrate(PAPER, q, Options(robust=False)), 30)
    print('\n3. speed (median)')
    print(f'50 poses x 11 params: {t_full * 1e3:.1f} ms with robust pass and outlier '
          f'check, {t_plain * 1e3:.1f} ms plain (solve + identifiability + std; goal 20 ms)')
    rng = np.random.default_rng(8)
    truth = perturb(SIX, rng)
    from rvcal_ros.planning.reachable import sample_reachable
    qb = sample_reachable(truth, 20000, rng)
    qb += rng.normal(0, np.radians(SIX.noise_deg), qb.shape)
    t_ours = median_time(lambda: calibrate(SIX, qb, Options(robust=False)), 3)
    t_rob = median_time(lambda: calibrate(SIX, qb), 3)
    idx = np.array([SIX.index(n) for n in SIX.free])
    sigma = pose_sigma(SIX, residual(SIX, qb).dr_dq)

    def vec(x):
        v = SIX.vector.copy()
        v[idx] = x
        return v

    def fun_r(x):
        return residual(SIX, qb, vec(x), jacobians=False).r / sigma

    def fun_j(x):
        return residual(SIX, qb, vec(x), columns=idx).dr_dp[:, idx] / sigma[:, None]

    def fun_rj(x):
        res = residual(SIX, qb, vec(x), columns=idx)
        return res.r / sigma, res.dr_dp[:, idx] / sigma[:, None]

    x0 = SIX.vector[idx]
    t_lm = median_time(lambda: levenberg_marquardt(fun_rj, x0), 3)
    t_fd = median_time(lambda: least_squares(fun_r, x0, jac='2-point', method='trf',
                                             x_scale='jac'), 3)
    t_an = median_time(lambda: least_squares(fun_r, x0, jac=fun_j, method='trf',
                                             x_scale='jac'), 3)
    x_fd = least_squares(fun_r, x0, jac='2-point', method='trf', x_scale='jac').x
    x_lm = levenberg_marquardt(fun_rj, x0).x
    print('20000 poses x 14 params (6-axis), same weighted problem, same start:')
    print(f'  solve only: ours LM analytic {t_lm:.3f} s | scipy trf 2-point FD {t_fd:.3f} s '
          f'({t_fd / t_lm:.1f}x) | scipy trf with our analytic Jacobian {t_an:.3f} s')
    print(f'  whole calibration (identifiability at a consistent point, solve, std, '
          f'leave-one-out): {t_ours:.3f} s plain, {t_rob:.3f} s with robust pass and '
          f'outlier check; {t_fd / t_ours:.1f}x faster than the scipy FD solve alone')
    print(f'  max parameter difference ours vs scipy FD: {np.max(np.abs(x_fd - x_lm)):.2e}')


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--sessions', type=int, default=200)
    ap.add_argument('--outlier-sessions', type=int, default=50)
    a = ap.parse_args()
    print(f'{datetime.date.today()} {platform.platform()} {platform.processor()} '
          f'cpus={os.cpu_count()} python {platform.python_version()} numpy {np.__version__}')
    speed()
    outliers(a.outlier_sessions)
    efficiency(a.sessions)


if __name__ == '__main__':
    main()
