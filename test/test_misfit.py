"""Misfit is not an outlier (issue 20, item 4): groups kept and named, gross errors by CV."""
import numpy as np

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.estimation.misfit import ranges
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import DEG
from rvcal_ros.output.result import format_table, result_to_dict
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.simulate import perturb

POINT = 'config/rv3aj_paper_point.yaml'


def _bent_at_the_top(seed, gross=(), n=60, bend=0.03):
    """
    Return a sweep up J2 whose top eighth bends: J3 sags by ``bend`` rad per rad of J2 there.

    The model has no parameter for it (a compliance that grows with one joint in one
    region), so the top poses, consecutive captures, misfit; ``gross`` poses carry an
    isolated 3 mm error of the instrument.
    """
    m = load_model(POINT)
    rng = np.random.default_rng(seed)
    truth = perturb(m, rng)
    q = sample_reachable(truth, n, rng)
    q = q[np.argsort(q[:, 1])]
    top = np.quantile(q[:, 1], 0.88)
    bent = q.copy()
    bent[:, 2] += bend * np.maximum(q[:, 1] - top, 0.0)
    V = measurement_of(truth).simulate_values(truth, bent, np.zeros(n, dtype=int), rng)
    g = np.asarray(gross, dtype=int)
    if len(g):
        V[g] += rng.choice([-1.0, 1.0], size=(len(g), 1)) * 3.0
    reported = q + rng.normal(0.0, m.noise_deg * DEG, q.shape)
    return m, reported, V, np.flatnonzero(q[:, 1] > top)


def test_a_group_the_model_cannot_fit_is_kept_and_named():
    m, q, V, bent = _bent_at_the_top(3)
    res = calibrate(m, q, values=V)
    groups = res.outliers['misfit']
    assert res.rejected == [] and len(res.used) == len(q)
    assert len(groups) == 1
    named = set(groups[0]['poses'])
    assert named <= set(bent.tolist()) and len(named) >= 3
    assert groups[0]['region'].startswith('J2 above')
    d = result_to_dict(res)
    assert d['poses']['rejected'] == [] and d['outlier_test']['misfit'][0]['poses'] == \
        sorted(named)
    cv = d['outlier_test']['cross_validation']
    # both ways: what rejecting them would have shown and done
    assert cv['every_pose_rejecting_mm'] > 0 and cv['every_pose_keeping_mm'] > 0
    text = format_table(res)
    assert 'systematic misfit, kept (not outliers): poses ' + ranges(sorted(named)) in text
    assert 'the model lacks something there' in text
    assert 'outlier decision (10-fold cross-validation)' in text


def test_isolated_gross_errors_are_still_rejected_beside_a_misfit_group():
    m, q, V, bent = _bent_at_the_top(0, gross=(7, 30))
    res = calibrate(m, q, values=V)
    assert sorted(r.index for r in res.rejected) == [7, 30]
    assert res.outliers['misfit'] and set(res.outliers['misfit'][0]['poses']) <= set(
        bent.tolist())
    cv = res.outliers['cross_validation']
    assert cv['rejecting_isolated_mm'] < cv['keeping_isolated_mm']
    assert cv['decision'].startswith('2 isolated gross errors rejected')


def test_ranges_are_runs():
    assert ranges([199, 200, 201, 202, 203, 234, 235, 236, 237, 255, 256, 300]) == \
        '199–203, 234–237, 255–256, 300'


def test_a_pair_whose_rows_point_the_same_way_is_misfit_too():
    """Three runs at the top of a sweep, one of two captures: all named, nothing rejected."""
    m, q, V, bent = _bent_at_the_top(3)
    res = calibrate(m, q, values=V)
    from rvcal_ros.estimation.misfit import groups
    from rvcal_ros.estimation.residual import rows
    r = rows(res.calibrated, q, jacobians=False, values=V).r
    S = np.zeros(len(q), dtype=int)
    far = np.array([10, 40])                 # linked by nothing: two captures apart
    pair = np.array([20, 21])
    same = r.copy()
    same[21] = 2.0 * same[20]
    got = groups(m, q, S, np.concatenate([pair, far]), same)
    assert [g.tolist() for g in got] == [[20, 21]]
    opposite = r.copy()
    opposite[21] = -same[20]
    assert groups(m, q, S, pair, opposite) == []
