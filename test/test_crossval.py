"""The k-fold cross-validated accuracy beside the first-order one (issue 20, item 5)."""
import numpy as np
import pytest

from rvcal_ros.estimation.calibrate import Options, calibrate, fit
from rvcal_ros.estimation.crossval import cross_validate, fold_of
from rvcal_ros.estimation.residual import rows
from rvcal_ros.model import load_model
from rvcal_ros.pipeline import CalibrationOptions, CalibrationPoses, PoseListing, \
    calibrate_session
from rvcal_ros.simulate import Unmodelled, simulate_session

POINT = 'config/rv3aj_paper_point.yaml'
BALLBAR = 'config/rv3aj_paper.yaml'


def _session(cfg, n=40, seed=0, un=None):
    m = load_model(cfg)
    sim = simulate_session(m, n, seed=seed, rate_hz=20, hold_s=0.5, unmodelled=un)
    return m, sim.hold_means(), sim.values


def _report(m, q, values, **kw):
    poses = CalibrationPoses(q, None, values, PoseListing(list(range(len(q))), len(q)))
    return calibrate_session(poses, m, CalibrationOptions(advice=False, **kw))


@pytest.mark.parametrize('cfg', [POINT, BALLBAR])
def test_the_folds_are_the_refits_warm_started(cfg):
    """One Gauss-Newton step per fold from the full fit: the refits' held-out rows."""
    m, q, values = _session(cfg, seed=3)
    res = calibrate(m, q, values=values)
    cv = cross_validate(res)
    assert cv.folds == 10 and cv.poses == len(res.used)
    names = res.ident.estimated
    idx = res.calibrated.layout.indices(names)
    fold = fold_of(res.used, cv.folds)
    total = 0.0
    for f in range(cv.folds):
        tr, te = res.used[fold != f], res.used[fold == f]
        sol, _ = fit(res.calibrated, q[tr], names, res.calibrated.vector[idx], Options(),
                     values=None if values is None else values[tr], est=res.estimator)
        v = res.calibrated.vector.copy()
        v[idx] = sol.x
        total += float(np.sum(rows(res.calibrated, q[te], v, jacobians=False,
                                   values=None if values is None else values[te]).r ** 2))
    # within 1 % (the ball-bar's sphere is not linear; a point instrument: 1e-4)
    assert cv.rms_mm == pytest.approx(np.sqrt(total / len(res.used)), rel=1e-2)
    again = cross_validate(calibrate(m, q, values=values))
    assert again.rms_mm == cv.rms_mm                    # deterministic folds


def test_clean_session_is_not_widened_and_reports_both_figures():
    m, q, values = _session(BALLBAR, n=50, seed=2)
    rep = _report(m, q, values)
    cv = rep.crossval
    assert not cv.exceeds and not cv.widened
    assert 0.7 < cv.ratio < 1.25
    d = rep.result()['cross_validation']
    assert d['rms_mm'] == pytest.approx(cv.rms_mm, abs=1e-5) and d['widened'] is False
    assert d['quantity'] == 'bar length' and d['folds'] == 10
    assert any(line.startswith('cross-validation (10 folds, 50 held-out poses)')
               for line in rep.summary())
    # the ball-bar's calibrated values are the calibration's own
    res = calibrate(m, q)
    assert np.array_equal(rep.fit.calibrated.vector, res.calibrated.vector)


def test_held_out_error_beyond_the_forecast_widens_the_prediction():
    """Compliance the model lacks: the folds show more than the forecast; it is widened."""
    m, q, values = _session(POINT, seed=4, un=Unmodelled(compliance=0.001))
    plain = calibrate_session(CalibrationPoses(q, None, values, PoseListing(
        list(range(len(q))), len(q))), m, CalibrationOptions(advice=False))
    cv = plain.crossval
    assert cv.exceeds and cv.widened and cv.ratio > 1.1
    # significant: all of the excess (no soft threshold), per row
    assert cv.excess_mm == pytest.approx(np.sqrt((cv.rms_mm ** 2 - cv.predicted_mm ** 2) / 3))
    from rvcal_ros.pipeline import _accuracy
    first = _accuracy(plain.fit, None, CalibrationOptions())
    assert plain.accuracy.rms_mm > first.rms_mm * 1.05
    assert plain.accuracy.upper_mm > first.upper_mm
    d = plain.result()['cross_validation']
    assert d['widened'] is True and d['excess_mm'] > 0 and 'does not explain' in d['why']
    assert plain.result()['accuracy']['position_rms_mm'] == pytest.approx(
        plain.accuracy.rms_mm, abs=1e-5)
    assert any('prediction widened' in line for line in plain.summary())


def _said(m, rep):
    from rvcal_ros.output.status import calibrator_status, status_values
    from rvcal_ros.pipeline import live_verdict
    targets = {n: 0.05 for n in m.free}
    values = status_values(m, rep.poses.q, rep.fit.ident.estimated, targets, 5)
    return calibrator_status(m, values, [], targets, None, 0.1, live_verdict(rep), '', [])


def test_the_live_status_says_the_held_out_error_beside_the_prediction():
    """The calibrator's status (and so ``rvcal status``) carries the cross-validation."""
    m, q, values = _session(BALLBAR, n=50, seed=2)
    rep = _report(m, q, values)
    cv = rep.crossval
    said = _said(m, rep)
    d = dict(said.values)
    assert d['cross_validated_mm'].startswith(f'{cv.rms_mm:.4g} (bar length residual held '
                                              'out, 10 folds over 50 poses)')
    assert d['cross_validated_predicted_mm'].startswith(f'{cv.predicted_mm:.4g} (first order')
    assert d['prediction_widened'] == 'no'
    assert 'widened' not in d['calibrated_distance_mm']
    keys = [k for k, _ in said.values]
    assert keys.index('calibrated_distance_mm') < keys.index('cross_validated_mm')
    assert (f'; cross-validated bar length residual {cv.rms_mm:.4g} mm held out (first '
            f'order {cv.predicted_mm:.4g} mm)') in said.message
    assert 'prediction widened' not in said.message


def test_the_live_status_says_when_the_prediction_was_widened():
    m, q, values = _session(POINT, seed=4, un=Unmodelled(compliance=0.001))
    rep = _report(m, q, values)
    assert rep.crossval.widened
    said = _said(m, rep)
    d = dict(said.values)
    assert d['prediction_widened'] == f'yes: {rep.crossval.why}'
    assert d['calibrated_distance_mm'].endswith(', widened by the cross-validation)')
    assert 'mm held out (first order' in said.message
    assert said.message.endswith(', prediction widened')


def test_a_model_error_too_small_to_be_significant_is_carried_in_the_bound():
    """
    Held out within the 99 % point is not no model error: its 95 % bound is in the bound.

    bench_honesty's point cell with compliance 0.0005, seed 1: the folds show 0.99 of the
    forecast, chi^2 looks clean, the forecast said "predicted" (bound 0.090 mm) while the
    realised error is 0.126 mm. The model error the folds allow (up to ~0.1 mm per pose
    at this noise and 40 poses) goes into the upper bound: no claim.
    """
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))
    from bench_honesty import Holds, instruments
    from rvcal_ros.pipeline import _accuracy
    from rvcal_ros.simulate import perturb
    model, n = instruments()['point']
    sim = Holds(model, n, 1, perturb(model, np.random.default_rng(1)),
                Unmodelled(compliance=0.0005))
    rep = _report(model, sim.q, sim.values)
    cv = rep.crossval
    assert not cv.exceeds and not cv.widened and 0.9 < cv.ratio < 1.1
    assert cv.excess_upper_mm > cv.excess_mm >= 0.0 and cv.carried
    first = _accuracy(rep.fit, None, CalibrationOptions())
    el_up = np.sqrt(3.0) * cv.excess_upper_mm               # per row -> a position
    assert rep.accuracy.upper_mm >= np.hypot(first.upper_mm, el_up) - 1e-12
    assert rep.accuracy.upper_mm > 0.1 > first.upper_mm
    assert rep.verdict.status == 'not_proven' and not rep.verdict.claims
    d = rep.result()['cross_validation']
    assert d['widened'] is False and d['excess_upper_mm'] > 0
    assert any('model error the held-out poses allow' in line for line in rep.summary())


def test_the_point_estimate_is_soft_thresholded_and_the_bound_always_carried():
    """A clean session's folds: nothing (or little) in the prediction, a bound above."""
    m, q, values = _session(POINT, seed=0)
    rep = _report(m, q, values)
    cv = rep.crossval
    first = _accuracy_of(rep)
    if cv.ratio <= 1.0:
        assert cv.excess_mm == 0.0
        assert rep.accuracy.rms_mm == first.rms_mm
    assert rep.accuracy.upper_mm > first.upper_mm


def _accuracy_of(rep):
    from rvcal_ros.pipeline import _accuracy
    return _accuracy(rep.fit, None, CalibrationOptions())
