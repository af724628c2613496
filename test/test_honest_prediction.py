"""
A prediction that holds: goodness of fit, the unexplained floor, few degrees of freedom.

The goodness of fit against the noise model and the floor it finds in sessions with
errors the estimator does not model (backlash, compliance, a bent link), the floor
carried into every prediction, the outlier test that no longer rejects ordinary poses of
a fit with few degrees of freedom, the Student t widening and the upper bound the verdict
judges, and the issue's cases: the paper robot with 15 poses (seeds 0-9, seed 7 through
the command line) and the UR5e with 40 poses (seed 2), which said "ok" for errors above
the target.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from rvcal_ros.cli import main as cli_main
from rvcal_ros.estimation import accuracy as AC
from rvcal_ros.estimation.calibrate import OUTLIER_MIN_DOF, calibrate
from rvcal_ros.estimation.estimator import f_to_z, noise_fit, solve_floor, t_to_z
from rvcal_ros.estimation.residual import Weights, rows
from rvcal_ros.model import load_model, model_from_dict
from rvcal_ros.output.result import format_table, result_to_dict
from rvcal_ros.simulate import (SimulationError, Unmodelled, backlash_offsets, hold_captures,
                                parse_bent_link, perturb, simulate_session)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
PAPER = CONFIG / 'rv3aj_paper.yaml'
TARGET = 0.1


def _session(model, n, seed, un=None, fresh=0):
    truth = perturb(model, np.random.default_rng(seed))
    sim = simulate_session(model, n, seed=seed, truth=truth, rate_hz=50, hold_s=1.0,
                           unmodelled=un)
    if not fresh:
        return sim, hold_captures(sim)
    other = simulate_session(model, fresh, seed=seed + 1000, truth=truth, rate_hz=50,
                             hold_s=1.0, unmodelled=un)
    return sim, hold_captures(sim), other


def _realised(res, sim, q=None, q_true=None):
    u = res.used
    q = sim.reported_poses[u] if q is None else q
    q_true = sim.true_poses[u] if q_true is None else q_true
    return float(np.sqrt(np.mean(AC.realised_errors(res.calibrated, sim.truth, q,
                                                    q_true) ** 2)))


# ----- goodness of fit ------------------------------------------------------------------
def test_a_clean_session_is_explained_by_the_noise_model():
    model = load_model(PAPER)
    sim, q = _session(model, 50, 3)
    res = calibrate(model, q)
    assert res.fit.regime == 'consistent' and res.fit.floor_mm == 0.0
    assert res.fit.dof == 50 - len(res.ident.estimated)
    assert res.fit.lower < res.fit.chi2_dof < res.fit.upper
    acc = AC.predict_accuracy(res)
    assert acc.floor_mm == 0.0 and acc.widening == 'none'
    data = result_to_dict(res, q)
    assert data['fit']['noise_model'] == 'consistent' and data['fit']['unexplained_rms_mm'] == 0
    assert 'unexplained by the noise model' not in format_table(res)


@pytest.mark.parametrize('un', [Unmodelled(backlash_deg=0.05), Unmodelled(compliance=0.004),
                                Unmodelled(bent_link_deg=0.05)],
                         ids=['backlash', 'compliance', 'bent link'])
def test_unmodelled_errors_leave_a_floor_that_is_named_and_added(un):
    """
    chi2/dof above its 99 % point: the floor f solves sum r^2 / (sigma^2 + f^2) = dof.

    It is in the result (``fit``), in one line of the summary, and in every prediction
    (sqrt(2) f for a distance between two poses).
    """
    model = load_model(PAPER)
    sim, q = _session(model, 50, 7, un)
    res = calibrate(model, q)
    assert res.fit.regime == 'unexplained' and res.fit.chi2_dof > res.fit.upper
    f = res.fit.floor_mm
    assert f > 0.02
    u = res.used
    r = rows(res.calibrated, q[u]).r
    sig = Weights(res.nominal, rows(res.nominal, q[u], columns=()).dr_dq).sigma
    assert np.sum(r[:, 0] ** 2 / (sig ** 2 + f ** 2)) == pytest.approx(res.fit.dof, rel=0.05)
    acc = AC.predict_accuracy(res)
    assert acc.floor_mm == pytest.approx(np.sqrt(2) * f)
    assert acc.rms_mm > acc.floor_mm and acc.widening == 'student_t'
    text = format_table(res, accuracy=acc)
    line = next(x for x in text.splitlines() if x.startswith('unexplained by the noise model'))
    assert f'{f:.3g} mm RMS per row' in line and 'chi²/dof' in line
    assert 'added to every prediction' in line
    data = result_to_dict(res, q, accuracy=acc)
    assert data['fit']['unexplained_rms_mm'] == pytest.approx(f, abs=1e-5)
    assert data['fit']['chi2_dof'] == pytest.approx(res.fit.chi2_dof, rel=1e-3)
    assert data['accuracy']['floor_mm'] == pytest.approx(np.sqrt(2) * f, abs=1e-5)


def test_backlash_prediction_holds_on_fresh_poses():
    """The floor is what calibration cannot remove: fresh poses of the same arm show it."""
    model = load_model(PAPER)
    ratios = []
    for seed in range(6):
        sim, q, other = _session(model, 50, 20 + seed, Unmodelled(backlash_deg=0.05), fresh=30)
        res = calibrate(model, q)
        acc = AC.predict_accuracy(res, q_eval=other.reported_poses)
        real = _realised(res, other, other.reported_poses, other.true_poses)
        ratios.append(real / acc.rms_mm)
    rms = float(np.sqrt(np.mean(np.square(ratios))))
    assert 0.7 < rms < 1.4, ratios


def test_a_point_floor_is_per_axis():
    from test_measurement import variant
    free = ['J2.theta_offset', 'J3.theta_offset', 'J4.theta_offset', 'J2.a', 'J3.a', 'J4.a',
            'tool.z']
    model = variant('paper', 'point', sigma=0.05, free=free)
    sim, q = _session(model, 40, 4, Unmodelled(backlash_deg=0.08))
    res = calibrate(model, q, values=sim.values)
    assert res.fit.regime == 'unexplained'
    acc = AC.predict_accuracy(res)
    assert acc.floor_mm == pytest.approx(np.sqrt(3) * res.fit.floor_mm)
    line = [x for x in format_table(res, accuracy=acc).splitlines()
            if x.startswith('unexplained')][0]
    assert 'per axis' in line and 'every predicted position' in line


def test_a_pessimistic_noise_model_is_scaled_down():
    """noise_deg five times the real noise: chi2/dof below its 0.1 % point, scaled by s."""
    model = load_model(PAPER)
    sim, q = _session(model, 60, 9)
    d = model.to_dict()
    d['noise_deg'] = 0.05
    res = calibrate(model_from_dict(d), q)
    assert res.fit.regime == 'pessimistic'
    assert res.fit.scale == pytest.approx(0.2, rel=0.3)
    assert any('smaller than the noise model says' in x
               for x in format_table(res).splitlines())
    acc = AC.predict_accuracy(res)
    base = AC.predict_accuracy(calibrate(model, q))
    assert acc.rms_mm == pytest.approx(base.rms_mm, rel=0.35)


def test_solve_floor_solves_its_equation():
    rng = np.random.default_rng(1)
    e = rng.normal(0, 1.0, (200, 3))
    lam = rng.uniform(0.05, 0.5, (200, 3))
    C = np.einsum('ni,ij->nij', lam, np.eye(3))
    f = solve_floor(e, C, 550.0)
    assert np.sum(e ** 2 / (lam + f * f)) == pytest.approx(550.0, rel=1e-9)
    assert solve_floor(0.01 * e, C, 550.0) == 0.0


def test_noise_fit_uses_the_effective_parameters():
    """The residual degrees of freedom are rows - effective parameters (MAP pays for fewer)."""
    model = load_model(PAPER)
    sim, q = _session(model, 30, 2)
    r = rows(model, q).r
    dq = rows(model, q, columns=()).dr_dq
    assert noise_fit(model, r, dq, 10).dof == 20
    assert noise_fit(model, r, dq, 7.5).dof == 22.5


# ----- outliers with few degrees of freedom ---------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 30.0), st.floats(1.0, 500.0))
def test_t_and_f_deviates_are_ordered_and_tend_to_the_normal(t, nu):
    z = float(t_to_z(np.array([t]), nu)[0])
    assert 0.0 <= z <= t + 1e-9                      # a t tail is heavier than the normal's
    assert float(t_to_z(np.array([t]), 1e7)[0]) == pytest.approx(t, abs=1e-3)
    assert float(t_to_z(np.array([-t]), nu)[0]) == pytest.approx(-z)
    assert float(f_to_z(np.array([t * t]), 1, nu)[0]) == pytest.approx(z, abs=1e-6)


def test_ordinary_poses_of_a_few_pose_fit_are_not_rejected():
    """15 poses, 10 parameters: 5 degrees of freedom, below the test's minimum of 10."""
    model = load_model(PAPER)
    sim, q = _session(model, 15, 7)
    res = calibrate(model, q)
    assert res.rejected == [] and not res.outliers['active']
    assert res.outliers['dof'] == 5 and str(OUTLIER_MIN_DOF) in res.outliers['why']
    assert 'outlier test off' in format_table(res)


def test_gross_errors_are_still_rejected_and_capped_by_the_dof():
    model = load_model(PAPER)
    truth = perturb(model, np.random.default_rng(4))
    sim = simulate_session(model, 60, seed=4, truth=truth, rate_hz=50, hold_s=1.0, n_gross=4)
    res = calibrate(model, hold_captures(sim))
    assert sorted(r.index for r in res.rejected) == sorted(int(g) for g in sim.gross)
    assert all(abs(r.z) > 4.5 for r in res.rejected)
    # 22 poses, 10 parameters: at most 2 may go (12 - 10 dof), however many look gross
    sim = simulate_session(model, 22, seed=5, truth=truth, rate_hz=50, hold_s=1.0, n_gross=4)
    res = calibrate(model, hold_captures(sim))
    assert len(res.rejected) <= 2 and res.outliers['max_rejected'] == 2


# ----- widening, the upper bound, the verdict -------------------------------------------
def test_an_estimated_scale_is_widened_by_student_t_and_bounded():
    """A floor from few degrees of freedom: x sqrt(dof / (dof - 2)); the bound from F."""
    model = load_model(PAPER)
    sim, q = _session(model, 22, 3, Unmodelled(backlash_deg=0.1))
    res = calibrate(model, q)
    assert res.fit.regime == 'unexplained'
    acc = AC.predict_accuracy(res, method='linear')
    dof = res.fit.dof
    assert acc.scale_dof == dof and acc.widening == 'student_t'
    assert acc.widen_factor == pytest.approx(np.sqrt(dof / (dof - 2)))
    base = np.hypot(acc.parameters_rms_mm, acc.floor_mm)
    assert acc.rms_mm == pytest.approx(base * acc.widen_factor, rel=1e-3)
    assert acc.upper_mm > acc.rms_mm
    v = AC.verdict(acc, acc.rms_mm * 1.01)
    assert not v.ok and v.status == 'not_proven' and 'upper bound' in v.line
    assert AC.verdict(acc, acc.upper_mm * 1.01).status == 'predicted'


def test_too_few_degrees_of_freedom_withhold_the_verdict():
    acc = AC.Accuracy(0.02, 0.03, 12, 66, 'linear', 0.02, None, widening='withheld',
                      scale_dof=1.5, upper_mm=1e6)
    v = AC.verdict(acc, 0.1)
    assert not v.ok and v.status == 'not_proven' and 'too few to bound' in v.line
    assert v.upper_mm is None and v.to_dict()['status'] == 'not_proven'


def test_a_floor_above_the_target_says_more_poses_cannot_help():
    acc = AC.Accuracy(0.5, 0.6, 50, 1225, 'linear', 0.05, None, floor_mm=0.45,
                      widening='student_t', scale_dof=40.0, upper_mm=0.6)
    v = AC.verdict(acc, 0.1)
    assert v.status == 'not_met' and 'more poses cannot remove it' in v.line


def test_paper_robot_15_poses_no_ok_above_the_target():
    """Issue 12: seeds 0-9 said ok for 5 realised errors above 0.1 mm (seed 7: 19x)."""
    model = load_model(PAPER)
    for seed in range(10):
        sim, q = _session(model, 15, seed)
        res = calibrate(model, q)
        acc = AC.predict_accuracy(res, rng=np.random.default_rng(0))
        v = AC.verdict(acc, TARGET)
        real = float(np.sqrt(np.mean(AC.realised_errors(
            res.calibrated, sim.truth, sim.true_poses[res.used]) ** 2)))
        assert not (v.claims and real > TARGET), (seed, acc.rms_mm, real)
        assert res.rejected == []


def test_seed_7_through_the_command_line(tmp_path):
    """Simulate --poses 15 --seed 7 and calibrate: no ordinary pose rejected, no "ok"."""
    s, out = tmp_path / 's7', tmp_path / 'r.yaml'
    assert cli_main(['simulate', '--model', str(PAPER), '--out', str(s), '--poses', '15',
                     '--seed', '7']) == 0
    assert cli_main(['calibrate', str(s), '--model', str(PAPER), '--out', str(out)]) == 0
    data = yaml.safe_load(out.read_text())
    assert data['poses']['rejected'] == []
    assert data['verdict']['met'] is False
    assert data['accuracy']['distance_rms_mm'] > 0.05          # was 0.012 mm
    assert data['outlier_test']['active'] is False


def test_ur5e_40_poses_seed_2_is_not_ok():
    """Issue 12: predicted 0.058 mm "ok", realised 0.129 mm (an ordinary pose rejected)."""
    model = load_model(CONFIG / 'ur5e.yaml')
    sim, q = _session(model, 40, 2)
    res = calibrate(model, q)
    acc = AC.predict_accuracy(res, rng=np.random.default_rng(0))
    v = AC.verdict(acc, TARGET)
    real = _realised(res, sim, sim.true_poses[res.used], sim.true_poses[res.used])
    assert not (v.claims and real > TARGET)
    assert acc.upper_mm >= real or not v.claims


def test_predicted_residuals_of_held_out_poses():
    """The predicted held-out rows against a second session of the same arm (a floor)."""
    model = load_model(PAPER)
    ratios = []
    for seed in range(5):
        sim, q, other = _session(model, 50, 40 + seed, Unmodelled(backlash_deg=0.05), fresh=30)
        res = calibrate(model, q)
        qo = hold_captures(other)
        pred = AC.predicted_residuals(res, qo)
        real = rows(res.calibrated, qo).r[:, 0]
        ratios.append(np.sqrt(np.mean(real ** 2) / np.mean(pred ** 2)))
    assert 0.7 < float(np.sqrt(np.mean(np.square(ratios)))) < 1.4, ratios


# ----- the simulator's unmodelled errors ------------------------------------------------
def test_backlash_follows_the_last_direction_of_motion():
    model = load_model(CONFIG / 'ur5e.yaml')
    poses = np.array([[0.0] * 6, [0.1] * 6, [0.2, 0.1, 0.0, 0.3, 0.3, 0.1], [0.1] * 6])
    off = backlash_offsets(model, poses, 0.2, np.random.default_rng(0))
    half = np.radians(0.1)
    assert np.allclose(np.abs(off), half)
    assert np.allclose(off[1], half)                                   # all moved up
    assert np.allclose(off[2], [half, half, -half, half, half, half])  # joint 2 kept still
    assert np.allclose(off[3], [-half, half, half, -half, -half, half])


def test_simulate_flags_write_the_unmodelled_truth(tmp_path):
    out, truth = tmp_path / 's', tmp_path / 't.yaml'
    assert cli_main(['simulate', '--model', str(PAPER), '--out', str(out), '--poses', '8',
                     '--compliance', '0.003', '--bent-link', '0.05', '--backlash-deg', '0.05',
                     '--truth-out', str(truth)]) == 0
    t = load_model(truth)
    assert t.compliance is not None and t.get('J2.compliance') == 0.003
    assert t.get('J3.beta') == pytest.approx(0.05)
    for bad in (['--backlash-deg', '-1'], ['--bent-link', 'J2.a=1'],
                ['--bent-link', 'nonsense'], ['--bent-link', 'J9.beta=1']):
        assert cli_main(['simulate', '--model', str(PAPER), '--out', str(tmp_path / 'x'),
                         '--poses', '3', *bad]) == 2, bad
        assert not (tmp_path / 'x').exists()
    with pytest.raises(SimulationError, match='urdf chain'):
        simulate_session(load_model(CONFIG / 'ur5e.yaml'), 3,
                         unmodelled=Unmodelled(bent_link_deg=0.1))
    want = (0.0, (('J3.beta', 0.1), ('J2.beta', -0.2)))
    assert parse_bent_link('J3.beta=0.1,J2.beta=-0.2') == want


# x without subnormals: at x = 5e-324 scipy's betainc(0.5, 0.25, x) is 2 % off the series'
# first term x^a / (a B(a, b)) = 8.477e-163, which the in-house one gives
@settings(max_examples=60, deadline=None)
@given(st.floats(0.2, 300.0), st.floats(0.2, 300.0), st.floats(0.0, 1.0, allow_subnormal=False),
       st.floats(0.001, 0.999), st.floats(0.0, 40.0))
def test_the_distribution_functions_agree_with_scipy(a, b, x, p, t):
    """The in-house tails and quantiles (scipy.special's import costs 0.3-0.45 s) match it."""
    import scipy.special as sp

    from rvcal_ros.estimation import stats as S
    e = sp.betainc(a, b, x)
    assert S.betainc_array(a, b, np.array([x]))[0] == pytest.approx(e, rel=1e-9, abs=1e-280)
    assert S.gammainc(a, 2 * b * x) == pytest.approx(sp.gammainc(a, 2 * b * x), abs=1e-12)
    assert S.chi2_ppf(p, a) == pytest.approx(sp.chdtri(a, 1 - p), rel=1e-9)
    assert S.f_ppf(p, a, b) == pytest.approx(sp.fdtri(a, b, p), rel=1e-8)
    want = sp.stdtr(b, -t)
    assert S.t_sf(np.array([t]), b)[0] == pytest.approx(want, rel=1e-8, abs=1e-280)
    q = 0.5 * p
    assert S.normal_isf(np.array([q]))[0] == pytest.approx(-sp.ndtri(q), rel=1e-12)


def test_three_stations_read_each_pose_with_their_own_joint_reading():
    """
    bench_honesty's multilateration: each station's capture a hold of its own (its reading).

    A real three-station cell re-stations one tracer and runs the poses again (the live
    recorder: one setup per capture); the bench had reused the first station's joint
    reading for all three, noise the noise model treats as independent, and the clean
    cell's forecast came out pessimistic (realised/predicted 0.66 over 20 sessions).
    """
    import sys
    sys.path.insert(0, str(ROOT / 'bench'))
    from bench_honesty import Holds, instruments
    from rvcal_ros.estimation.accuracy import realised_errors
    from rvcal_ros.pipeline import forecast
    model, n = instruments()['distance3']
    real, pred = [], []
    for seed in range(12):
        truth = perturb(model, np.random.default_rng(seed))
        sim = Holds(model, n, seed, truth, Unmodelled())
        q = sim.q.reshape(3, n, -1)
        # the same poses, each station's reading off the others' by the capture noise
        d = (q[1:] - q[0]) / model.q_sigma
        assert np.all(np.abs(d).max(axis=(0, 2)) > 0)
        assert 0.8 < float(np.std(d)) / np.sqrt(2.0) < 1.25
        res = calibrate(model, sim.q, setup=sim.setup, values=sim.values)
        acc, _ = forecast(res, rng=np.random.default_rng(seed))
        u = np.asarray(res.used)
        real.append(float(np.sqrt(np.mean(realised_errors(
            res.calibrated, sim.truth, sim.reported[u], sim.true[u]) ** 2))))
        pred.append(acc.rms_mm)
    ratio = float(np.sqrt(np.mean(np.square(real)) / np.mean(np.square(pred))))
    assert 0.8 <= ratio <= 1.25, ratio
