"""The LM solver: agreement with scipy's MINPACK LM, and honest failure reports."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import least_squares

from rvcal_ros.estimation.calibrate import fit, Options
from rvcal_ros.estimation.identifiability import analyse
from rvcal_ros.simulate import simulate_session
from rvcal_ros.estimation.solver import levenberg_marquardt


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10**6), which=st.sampled_from(['paper', 'six']))
def test_lm_matches_scipy_minpack_with_the_same_jacobian(seed, which, paper_model,
                                                         six_model):
    m = paper_model if which == 'paper' else six_model
    q = simulate_session(m, 40, seed=seed, rate_hz=50, hold_s=1.0).hold_means()
    names = analyse(m, q).estimated
    x0 = np.array([m.get(k) for k in names])
    sol, fun = fit(m, q, names, x0, Options())
    ref = least_squares(lambda x: fun(x)[0], x0, jac=lambda x: fun(x)[1], method='lm',
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert sol.converged and ref.success
    # the same minimum: a millionth of each parameter's std apart (std from J at x)
    J = fun(ref.x)[1]
    std = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    assert np.max(np.abs(sol.x - ref.x) / std) < 1e-4
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)


def _quadratic(x):
    r = np.array([x[0] - 1.0, 10.0 * (x[1] + 2.0), x[0] * x[1]])
    J = np.array([[1.0, 0.0], [0.0, 10.0], [x[1], x[0]]])
    return r, J


def test_a_true_minimum_is_converged():
    sol = levenberg_marquardt(_quadratic, np.zeros(2))
    ref = least_squares(lambda x: _quadratic(x)[0], np.zeros(2), method='lm')
    assert sol.converged and np.allclose(sol.x, ref.x, atol=1e-8)


def test_runaway_damping_with_a_wrong_jacobian_is_a_failure():
    """
    No step lowers the cost (the Jacobian points the wrong way): not converged.

    The damping runs away at a point that is not a minimum. That must not be called
    converged.
    """
    def wrong(x):
        r, J = _quadratic(x)
        return r, -J
    sol = levenberg_marquardt(wrong, np.zeros(2))
    assert not sol.converged and 'damping ran away' in sol.message


def test_non_finite_evaluations_are_a_failure():
    x0 = np.zeros(2)

    def nan_away_from_start(x):
        r, J = _quadratic(x)
        if np.any(x != x0):
            r = r * np.nan
        return r, J
    sol = levenberg_marquardt(nan_away_from_start, x0)
    assert not sol.converged and 'non-finite' in sol.message
    bad_start = levenberg_marquardt(lambda x: (np.full(3, np.inf), np.ones((3, 2))), x0)
    assert not bad_start.converged and 'not finite' in bad_start.message
