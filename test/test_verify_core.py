"""Verify captures: a calibration judged on poses it did not use (estimation/verify.py)."""
import numpy as np
import pytest

from rvcal_ros.estimation.calibrate import calibrate, instrument_baseline
from rvcal_ros.estimation.verify import held_out, verify_line
from rvcal_ros.model import load_model
from rvcal_ros.simulate import simulate_session

from fk_helpers import instrument_errors
from instrument_helpers import instrument_model


@pytest.mark.parametrize('kind', ['point', 'distance'])
def test_held_out_figures_equal_an_independent_computation(tmp_path, kind):
    model = load_model(instrument_model(tmp_path, kind, sigma_mm=0.05))
    sim = simulate_session(model, 40, seed=3, rate_hz=20.0, hold_s=0.5)
    q = sim.hold_means()
    V = sim.values
    fit, ver = np.arange(30), np.arange(30, 40)
    res = calibrate(model, q[fit], values=V[fit])
    base, _ = instrument_baseline(model, q[fit], values=V[fit])
    got = held_out(res, q[ver], values=V[ver], baseline=base)
    # independently (fk_helpers: the test's own kinematics and instrument, not the
    # product's predict): the calibrated and the nominal instrument's errors per pose
    # (a distance: minus the reading; a point: the vector)
    err = instrument_errors(res.calibrated.to_dict(), q[ver], V[ver], res.calibrated.get)
    nerr = instrument_errors(base.to_dict(), q[ver], V[ver], base.get)
    norm = np.linalg.norm(err, axis=1)
    assert got['poses'] == 10
    assert got['rms_mm'] == pytest.approx(np.sqrt(np.mean(norm ** 2)), abs=1e-5)
    assert got['max_mm'] == pytest.approx(norm.max(), abs=1e-5)
    assert got['nominal_rms_mm'] == pytest.approx(
        np.sqrt(np.mean(np.sum(nerr ** 2, axis=1))), abs=1e-5)
    if kind == 'point':
        np.testing.assert_allclose(got['rms_axis_mm'], np.sqrt(np.mean(err ** 2, axis=0)),
                                   atol=1e-5)
    else:
        assert got['rms_axis_mm'] is None
    # the calibration removes most of the nominal robot's error on poses it never saw, and
    # the prediction is of the size realised (instrument noise 0.05 mm, encoders 0.01 deg)
    assert got['rms_mm'] < 0.3 * got['nominal_rms_mm']
    assert 0.4 < got['rms_mm'] / got['predicted_rms_mm'] < 2.5
    line = verify_line(got)
    assert line.startswith('verify: 10 poses kept out of the fit, realised ')


def test_no_verify_poses():
    assert held_out(None, np.zeros((0, 5)))['poses'] == 0
    assert verify_line({'poses': 0}) == 'verify: no verify captures'
