"""Analytic Jacobians against central finite differences, both conventions, with beta."""
import numpy as np
from hypothesis import given, settings, strategies as st

from rvcal_ros.model.kinematics import forward
from rvcal_ros.estimation.residual import project_to_loop, residual


def _fd(f, x, h=1e-6):
    cols = []
    for k in range(len(x)):
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        cols.append((f(xp) - f(xm)) / (2 * h))
    return np.stack(cols, axis=-1)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), which=st.sampled_from(['paper', 'six']))
def test_residual_jacobians_match_finite_differences(seed, which, paper_model, six_model):
    m = paper_model if which == 'paper' else six_model
    rng = np.random.default_rng(seed)
    v = m.vector + rng.normal(0, 0.5, m.vector.shape)      # includes non-zero beta
    q = rng.uniform(-3, 3, (5, m.n_joints))
    res = residual(m, q, v)
    Jp = _fd(lambda x: residual(m, q, x, jacobians=False).r, v)
    assert np.allclose(res.dr_dp, Jp, atol=2e-5 * max(1, np.abs(Jp).max()))
    Jq = np.stack([_fd(lambda x: residual(m, x[None], v, jacobians=False).r, qi)[0]
                   for qi in q])
    assert np.allclose(res.dr_dq, Jq, atol=2e-5 * max(1, np.abs(Jq).max()))


def test_fk_is_vectorised_and_matches_single_pose(six_model):
    rng = np.random.default_rng(3)
    q = rng.uniform(-2, 2, (20, 6))
    E = forward(six_model, q, jacobians=False).E
    one = np.array([forward(six_model, qi[None], jacobians=False).E[0] for qi in q])
    assert np.allclose(E, one, atol=1e-12)


def test_paper_home_pose_by_hand(paper_model):
    # all joints 0 in the paper's MDH chain: J2 axis horizontal, arm along x then down
    E = forward(paper_model, np.zeros((1, 5)), jacobians=False).E[0]
    # x: a2 + a3 + a4 = 465, wrist alpha -90 turns the tool z to -y... check by chain
    assert np.isclose(E[0], 115 + 100 + 250, atol=1e-9)
    assert np.isclose(np.linalg.norm(E - [465, 0, 300]), 280, atol=1e-9)


def test_project_to_loop_closes(paper_model):
    q = np.random.default_rng(0).uniform(-1, 1, (50, 5))
    qc = project_to_loop(paper_model, q)
    assert np.abs(residual(paper_model, qc, jacobians=False).r).max() < 1e-8
