"""
Judge the prediction against simulated truths, with and without unmodelled errors.

Run by hand: .venv/bin/python bench/bench_honesty.py [--sessions 20] [--instruments a,b]

For every instrument (fixed ball-bar at one placement and at three, distance from one
station and from three that each measure every pose, each capture its own hold and
joint reading as a re-stationed tracer's, point on the paper robot; point6
on the 6-axis arm when asked) and every kind of error the truth may have beyond its
parameters (none; joint compliance under gravity, small (chi^2 looks clean) and large;
gear backlash 0.01 and 0.05 deg; a bent link of 0.05 deg:
:class:`rvcal_ros.simulate.Unmodelled`),
``--sessions`` sessions, each of a new true robot (new poses, noise and errors):
calibrate, predict the accuracy (the product's forecast, :func:`rvcal_ros.pipeline.forecast`:
the ``auto`` method with the cross-validation's model error laid on) and compare with the
realised error of the same quantity against the truth, over the captured poses and over
30 fresh poses of the same arm (the poses a user then works at). Reported per cell: the
goodness of fit (how often the noise model was found not to explain the residuals, the
median floor), realised / predicted (the root of the mean squared realised error over
the mean squared prediction), how often the realised error stays below the verdict's
upper bound, and the verdicts against the target (0.1 mm) by the product's verdict
(:func:`rvcal_ros.pipeline.judge`, forecast only: no verify poses): how many claim the
target (met, or predicted to meet) and how many of those realise more on the captured
or the fresh poses (a false "ok").

Then the few-pose cells: the paper robot with 15 poses, the cases of issue 12 (seeds
0-9 and 100 sessions), clean and with each unmodelled error: no "ok" verdict whose
realised error exceeds the target.
"""
from __future__ import annotations

import argparse
import datetime
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_measure import distance_model, point_model  # noqa: E402
from rvcal_ros.errors import RvcalError  # noqa: E402
from rvcal_ros.estimation.accuracy import realised_errors  # noqa: E402
from rvcal_ros.estimation.calibrate import calibrate  # noqa: E402
from rvcal_ros.model import load_model  # noqa: E402
from rvcal_ros.pipeline import forecast, judge  # noqa: E402
from rvcal_ros.simulate import Unmodelled, hold_captures, perturb, simulate_session  # noqa: E402

CONFIG = ROOT / 'config'
TARGET_MM = 0.1
ERRORS = {
    'none': Unmodelled(),
    'compliance small': Unmodelled(compliance=0.0005),     # chi^2 looks clean
    'compliance': Unmodelled(compliance=0.002),
    'backlash 0.01': Unmodelled(backlash_deg=0.01),
    'backlash': Unmodelled(backlash_deg=0.05),
    'bent link': Unmodelled(bent_link_deg=0.05),
}
FRESH = 30                  # fresh poses of the same arm per session
DETAIL = False              # --detail: every session's figures
TABLE: list = []            # every cell's figures, for the closing table


def instruments():
    paper = load_model(CONFIG / 'rv3aj_paper.yaml')
    return {
        'ballbar': (paper, 50),
        'ballbar3': (load_model(CONFIG / 'rv3aj_paper_cells.yaml'), 20),
        'distance1': (distance_model([('A', (417.0, 0.0, 30.0), 300.0)]), 40),
        'distance3': (distance_model([('A', (417.0, 0.0, 30.0), 300.0),
                                      ('B', (100.0, 350.0, 250.0), 300.0),
                                      ('C', (150.0, -300.0, -50.0), 300.0)]), 30),
        'point': (point_model('rv3aj_paper.yaml', extra=('J5.theta_offset', 'tool.x',
                                                         'tool.y')), 40),
        'point6': (point_model('ur_like_6axis.yaml'), 40),
    }


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


class Holds:
    """What a session gives the calibration: its holds, seen from every station."""

    def __init__(self, model, n_poses: int, seed: int, truth, un: Unmodelled):
        from rvcal_ros.measurement import measurement_of
        own = measurement_of(model).name == 'ballbar' and model.n_setups > 1
        sim = simulate_session(model, n_poses, seed=seed, truth=truth, rate_hz=50,
                               hold_s=1.0, unmodelled=un, setups=None if own else [0])
        self.truth = sim.truth
        if own:             # a ball-bar at each placement: its own poses there
            self.setup, self.q = sim.hold_setup, hold_captures(sim)
            self.reported = self.poses = sim.reported_poses
            self.true = self.true_poses = sim.true_poses
            self.values = None
            return
        k = model.n_setups
        # a distance instrument with several stations measures every pose from each
        # (multilateration) as a real cell does: one tracer re-stationed, the arm running
        # the same poses again (and the live recorder: one setup per capture), so each
        # station's capture is a hold of its own with its own joint reading (the noise
        # a hold capture has, noise_deg per joint); the poses, approach directions (their
        # play) and true positions the same. Not the first station's reading repeated:
        # rows sharing one reading share its encoder noise, which the noise model treats
        # as independent rows (realised/predicted 0.66 when every station reused it)
        rng = np.random.default_rng(seed + 31)
        self.setup = np.repeat(np.arange(k), len(sim.holds))
        own = hold_captures(sim)
        self.q = np.concatenate([own] + [
            sim.reported_poses + rng.normal(0.0, 1.0, own.shape) * model.q_sigma
            for _ in range(k - 1)])
        self.reported = np.tile(sim.reported_poses, (k, 1))
        self.true = np.tile(sim.true_poses, (k, 1))
        if k > 1:
            self.values = measurement_of(model).simulate_values(self.truth, self.true,
                                                                self.setup, rng)
        else:
            self.values = sim.values
        self.poses = sim.reported_poses             # the distinct poses (accuracy)
        self.true_poses = sim.true_poses


def session(model, n_poses: int, seed: int, un: Unmodelled) -> dict | None:
    """Calibrate one simulated session and judge its prediction against the truth."""
    truth = perturb(model, np.random.default_rng(seed))
    sim = Holds(model, n_poses, seed, truth, un)
    t0 = time.perf_counter()
    try:
        res = calibrate(model, sim.q, setup=sim.setup, values=sim.values)
    except RvcalError as exc:
        return {'refused': str(exc)}
    acc, cv = forecast(res, rng=np.random.default_rng(seed))     # the product's, CV laid on
    took = time.perf_counter() - t0
    u = np.asarray(res.used)
    real = _rms(realised_errors(res.calibrated, sim.truth, sim.reported[u], sim.true[u]))
    fresh = simulate_session(model, FRESH, seed=seed + 100000, truth=truth, rate_hz=50,
                             hold_s=1.0, unmodelled=un, setups=[0])
    acc_f, _ = forecast(res, fresh.reported_poses, cv=cv, rng=np.random.default_rng(seed))
    real_f = _rms(realised_errors(res.calibrated, fresh.truth, fresh.reported_poses,
                                  fresh.true_poses))
    v = judge(res, acc, TARGET_MM)
    # the fresh poses as verify captures (measured, kept out of the fit): evidence first
    from rvcal_ros.estimation.verify import held_out
    figs = held_out(res, hold_captures(fresh), values=fresh.values, setup=(
        None if model.n_setups == 1 else np.zeros(len(fresh.holds), dtype=int)))
    ev = judge(res, acc, TARGET_MM, None, figs, [model.setup_names[0]])
    return {'regime': res.fit.regime, 'floor': res.fit.floor_point_mm, 'pred': acc.rms_mm,
            'upper': acc.upper_mm, 'real': real, 'pred_f': acc_f.rms_mm,
            'upper_f': acc_f.upper_mm, 'real_f': real_f, 'status': v.status,
            'verified': ev.status, 'ev_upper': (ev.evidence.upper_mm if ev.evidence
                                                 else math.nan),
            'rejected': len(res.rejected), 'method': acc.method, 'time': took,
            'cv_ratio': cv.ratio if cv is not None else math.nan,
            'cv_widened': bool(cv is not None and cv.widened)}


def cell(label: str, model, n_poses: int, un: Unmodelled, seeds) -> dict:
    rows = [session(model, n_poses, s, un) for s in seeds]
    if DETAIL:
        for s, r in zip(seeds, rows):
            if r and 'refused' not in r:
                print(f'  seed {s}: realised {r["real"]:.4f}/{r["real_f"]:.4f} predicted '
                      f'{r["pred"]:.4f}/{r["pred_f"]:.4f} upper {r["upper"]:.4f}/'
                      f'{r["upper_f"]:.4f} floor {r["floor"]:.4f} cv ratio '
                      f'{r["cv_ratio"]:.2f}{" widened" if r["cv_widened"] else ""} '
                      f'{r["status"]}')
    ok = [r for r in rows if r is not None and 'refused' not in r]
    refused = len(rows) - len(ok)
    if not ok:
        print(f'{label}: every session refused')
        return {'label': label, 'calibrated': 0}

    def col(k):
        return np.array([r[k] for r in ok], dtype=float)
    real, pred, real_f, pred_f = col('real'), col('pred'), col('real_f'), col('pred_f')
    out = {
        'label': label, 'calibrated': len(ok), 'refused': refused,
        'unexplained': sum(r['regime'] == 'unexplained' for r in ok),
        'pessimistic': sum(r['regime'] == 'pessimistic' for r in ok),
        'floor_median': float(np.median(col('floor'))),
        'ratio': _rms(real) / _rms(pred), 'ratio_fresh': _rms(real_f) / _rms(pred_f),
        'median_ratio': float(np.median(real / pred)),
        'within_upper': float(np.mean(real <= col('upper'))),
        'within_upper_fresh': float(np.mean(real_f <= col('upper_f'))),
        'real_mm': _rms(real), 'pred_mm': _rms(pred), 'real_fresh_mm': _rms(real_f),
        'pred_fresh_mm': _rms(pred_f),
        'ok': sum(r['status'] in ('met', 'predicted') for r in ok),
        'not_proven': sum(r['status'] == 'not_proven' for r in ok),
        # a false ok: met or predicted to meet while realised (captured or fresh) above
        'ok_but_worse': sum(r['status'] in ('met', 'predicted') and max(
            r['real'], r['real_f']) > TARGET_MM for r in ok),
        # with the fresh poses as verify captures: met only on evidence
        'met': sum(r['verified'] == 'met' for r in ok),
        'met_but_worse': sum(r['verified'] == 'met' and r['real_f'] > TARGET_MM for r in ok),
        'verify_not_met': sum(r['verified'] == 'not_met' for r in ok),
        'within_verify_upper': float(np.mean(col('real_f') <= col('ev_upper'))),
        'rejected_poses': int(sum(r['rejected'] for r in ok)),
        'bootstrap': sum(r['method'] == 'bootstrap' for r in ok),
        'time_ms': 1e3 * float(np.median(col('time'))),
        'cv_widened': sum(r['cv_widened'] for r in ok),
    }
    print(f'{label}: {len(ok)} calibrated ({refused} refused), noise model not explaining '
          f'{out["unexplained"]} (scaled down {out["pessimistic"]}), floor median '
          f'{out["floor_median"]:.4f} mm; realised/predicted {out["ratio"]:.3f} captured, '
          f'{out["ratio_fresh"]:.3f} fresh (median {out["median_ratio"]:.3f}; realised '
          f'{out["real_mm"]:.4f}/{out["real_fresh_mm"]:.4f} mm); within the upper bound '
          f'{100 * out["within_upper"]:.0f} %/{100 * out["within_upper_fresh"]:.0f} %; '
          f'verdicts met/predicted {out["ok"]}, not proven {out["not_proven"]}, false ok '
          f'(met/predicted, realised > '
          f'{TARGET_MM:g} mm): {out["ok_but_worse"]}; with {FRESH} verify poses: met '
          f'{out["met"]}, met but realised above {out["met_but_worse"]}, not met '
          f'{out["verify_not_met"]}, verify bound held {100 * out["within_verify_upper"]:.0f} '
          f'%; {out["rejected_poses"]} poses rejected, '
          f'bootstrap {out["bootstrap"]}; widened by the cross-validation '
          f'{out["cv_widened"]}; calibrate + predict {out["time_ms"]:.0f} ms', flush=True)
    TABLE.append(out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--sessions', type=int, default=20,
                    help='sessions per cell (2-3 for a quick check)')
    ap.add_argument('--instruments', default='ballbar,ballbar3,distance1,distance3,point')
    ap.add_argument('--errors', default=','.join(ERRORS))
    ap.add_argument('--no-few', action='store_true', help='skip the 15-pose cells')
    ap.add_argument('--only-few', action='store_true', help='only the 15-pose cells')
    ap.add_argument('--detail', action='store_true', help="every session's figures")
    ap.add_argument('--seed0', type=int, default=0,
                    help='first seed of the sessions (another range: a check that a change '
                         'is not tuned to the default seeds)')
    args = ap.parse_args(argv)
    global DETAIL
    DETAIL = args.detail
    print(f'{platform.machine()}, {datetime.date.today()}, {args.sessions} sessions per cell '
          f'(seeds from {args.seed0}), target {TARGET_MM:g} mm')
    errors = [e.strip() for e in args.errors.split(',') if e.strip()]
    seeds = range(args.seed0, args.seed0 + args.sessions)
    if not args.only_few:
        inst = instruments()
        for name in args.instruments.split(','):
            model, n = inst[name]
            for e in errors:
                many = (' x 3 placements' if name.startswith('ballbar') else ' x 3 stations')
                cell(f'{name} x {n}{many if model.n_setups > 1 else ""}, {e}',
                     model, n, ERRORS[e], seeds)
    if not args.no_few:
        paper = load_model(CONFIG / 'rv3aj_paper.yaml')
        cell('paper robot, 15 poses, seeds 0-9 (issue 12)', paper, 15, Unmodelled(),
             range(10))
        for e in errors:
            cell(f'paper robot, 15 poses, {e}', paper, 15, ERRORS[e], seeds)
    print('\ncell | sessions | realised/predicted captured, fresh | bound held captured, '
          'fresh | met or predicted | false ok')
    for o in TABLE:
        if o.get('calibrated'):
            print(f'{o["label"]} | {o["calibrated"]} | {o["ratio"]:.2f}, '
                  f'{o["ratio_fresh"]:.2f} | {100 * o["within_upper"]:.0f} %, '
                  f'{100 * o["within_upper_fresh"]:.0f} % | {o["ok"]} | {o["ok_but_worse"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
