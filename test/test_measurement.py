"""
The measurement seam: ball-bar, distance and point instruments behind one interface.

Jacobians against finite differences, the sensor-frame registration, simulated sessions
of every type calibrating back to their truth, the null directions each type names,
model files, weights, outliers, accuracy, planning and markers of the new types.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from rvcal_ros.estimation.accuracy import predict_accuracy, realised_errors
from rvcal_ros.estimation.calibrate import CalibrationError, calibrate, instrument_baseline
from rvcal_ros.estimation.identifiability import analyse
from rvcal_ros.estimation.residual import Weights, pose_sigma, rows
from rvcal_ros.geometry import matrix_to_rpy_deg, rpy_deg_to_matrix
from rvcal_ros.measurement import TYPES, measurement_of, register
from rvcal_ros.model import ModelError, load_model, model_from_dict, model_from_yaml
from rvcal_ros.output.markers import markers
from rvcal_ros.output.result import format_table, result_to_dict, result_yaml
from rvcal_ros.planning import plan
from rvcal_ros.planning.placements import advise_next
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.simulate import simulate_session

from plan_helpers import log_det

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
BASES = {'paper': 'rv3aj_paper.yaml', 'six': 'ur_like_6axis.yaml', 'ur5e': 'ur5e.yaml',
         'cells': 'rv3aj_paper_cells.yaml'}
_LOADED: dict = {}


def _base(name: str):
    if name not in _LOADED:
        _LOADED[name] = load_model(CONFIG / BASES[name])
    return _LOADED[name]


def variant(base: str, kind: str, *, frame=None, relative=False, sigma=0.05,
            free=None, stations=None):
    """Return the base model with another instrument (its own parameters as given)."""
    m = _base(base)
    d = m.to_dict()
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'cups'):
        d.pop(k, None)
    robot = [n for n in m.free if m.layout.param(n).group in ('joint', 'tool')]
    d['uncertainty'] = {k: v for k, v in (d.get('uncertainty') or {}).items()
                        if m.layout.param(k).group in ('joint', 'tool')}
    if kind == 'point':
        d['measurement'] = {'type': 'point', 'sigma_mm': sigma,
                            'frame': 'auto' if frame is None else dict(zip(
                                ('x', 'y', 'z', 'roll', 'pitch', 'yaw'), frame))}
        own = [f'frame.{c}' for c in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')]
    else:
        d['measurement'] = {'type': 'distance', 'sigma_mm': sigma, 'relative': relative}
        stations = stations or [('', m.pivot_of(0), 0.0)]
        if len(stations) == 1 and stations[0][0] == '':
            d['pivot'] = dict(zip('xyz', map(float, stations[0][1])))
            d['length0'] = float(stations[0][2])
            own = ['pivot.x', 'pivot.y', 'pivot.z']
        else:
            d['setups'] = [{'name': n, 'pivot': dict(zip('xyz', map(float, p))),
                            'length0': float(l0)} for n, p, l0 in stations]
            own = [f'{n}.pivot.{c}' for n, _, _ in stations for c in 'xyz']
    if free == 'auto' or (free is None and m.free_auto):
        d['free'] = 'auto'
    else:
        d['free'] = (robot if free is None else list(free)) + (
            own if kind == 'distance' else [])
    return model_from_dict(d, f'{base}_{kind}')


def _fd_rows(model, q, S, V, vec, i=None, j=None, h=1e-6):
    """Central differences of every row w.r.t. parameter i (file units) or joint j."""
    if i is not None:
        a, b = vec.copy(), vec.copy()
        a[i] += h
        b[i] -= h
        return (rows(model, q, a, False, setup=S, values=V).r
                - rows(model, q, b, False, setup=S, values=V).r) / (2 * h)
    a, b = q.copy(), q.copy()
    a[:, j] += h
    b[:, j] -= h
    return (rows(model, a, vec, False, setup=S, values=V).r
            - rows(model, b, vec, False, setup=S, values=V).r) / (2 * h)


def _random_instrument(base: str, kind: str, rng):
    frame = [rng.uniform(-800, 800), rng.uniform(-800, 800), rng.uniform(-300, 300),
             rng.uniform(-170, 170), rng.uniform(-70, 70), rng.uniform(-170, 170)]
    if kind == 'point':
        return variant(base, kind, frame=frame, free='auto')
    if kind == 'distance':
        st_ = [(f'S{k}', rng.uniform(-500, 500, 3), rng.uniform(0, 400)) for k in range(2)]
        return variant(base, kind, relative=True, stations=st_, free='auto')
    return _base(base)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10 ** 6), base=st.sampled_from(['paper', 'six', 'ur5e']),
       kind=st.sampled_from(['ballbar', 'distance', 'point']))
def test_jacobians_match_finite_differences(seed, base, kind):
    rng = np.random.default_rng(seed)
    model = _random_instrument(base, kind, rng)
    lim = model.q_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(6, model.n_joints))
    S = rng.integers(0, model.n_setups, len(q))
    mt = measurement_of(model)
    V = None
    if mt.value_names:
        V = mt.predict(model, q, S) + rng.normal(0, 2.0, (len(q), mt.k))
    vec = model.vector.copy()
    res = rows(model, q, vec, setup=S, values=V)
    assert res.r.shape == (len(q), mt.k)
    scale = max(1.0, float(np.max(np.abs(res.dr_dp))))
    for i in range(len(vec)):
        fd = _fd_rows(model, q, S, V, vec, i=i)
        assert np.allclose(res.dr_dp[:, :, i], fd, atol=2e-6 * scale), model.layout.names[i]
    for j in range(model.n_joints):
        fd = _fd_rows(model, q, S, V, vec, j=j, h=1e-7)
        assert np.allclose(res.dr_dq[:, :, j], fd, atol=1e-4 * scale, rtol=1e-6), j
    # the columns asked for are the same as in the whole Jacobian; dr/dq complete
    idx = rng.choice(len(vec), size=min(5, len(vec)), replace=False)
    part = rows(model, q, vec, setup=S, values=V, columns=idx)
    assert np.array_equal(part.dr_dp[:, :, idx], res.dr_dp[:, :, idx])
    assert np.array_equal(part.dr_dq, res.dr_dq)


def test_registration_recovers_a_known_transform():
    rng = np.random.default_rng(3)
    E = rng.uniform(-400, 400, size=(30, 3))
    rpy = (37.0, -21.0, 128.0)
    R, t = rpy_deg_to_matrix(*rpy), np.array([812.0, -240.0, 95.0])
    p = E @ R.T + t
    R_est, t_est = register(E, p)
    assert np.allclose(R_est, R, atol=1e-12) and np.allclose(t_est, t, atol=1e-9)
    assert np.allclose(matrix_to_rpy_deg(R_est), rpy, atol=1e-9)
    # with noise: within the first-order error of a least-squares fit of N points
    sigma, errs, rot = 0.2, [], []
    for k in range(200):
        noisy = p + np.random.default_rng(k).normal(0, sigma, p.shape)
        R_n, t_n = register(E, noisy)
        errs.append(R_n @ E.mean(0) + t_n - p.mean(0))    # the centroid: sigma / sqrt(N)
        w = R_n @ R.T
        rot.append(np.arccos(np.clip((np.trace(w) - 1) / 2, -1, 1)))
    errs = np.array(errs)
    assert np.std(errs[:, 0]) == pytest.approx(sigma / np.sqrt(len(E)), rel=0.2)
    spread = np.sqrt(np.mean(np.sum((E - E.mean(0)) ** 2, axis=1)))
    assert np.sqrt(np.mean(np.square(rot))) < 3 * sigma / (spread * np.sqrt(len(E)))
    with pytest.raises(Exception, match='one line'):
        line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
        register(line, line)


def _close_to_truth(res, truth, k=5.0):
    for name, sd in res.std.items():
        err = res.calibrated.get(name) - truth.get(name)
        assert abs(err) < k * sd + 1e-9, (name, err, sd)


@pytest.mark.parametrize('kind', ['point', 'distance'])
def test_simulated_sessions_calibrate_back_to_the_truth(kind):
    m = (variant('paper', 'point', free=None) if kind == 'point' else
         variant('paper', 'distance', relative=True, sigma=0.01))
    for seed in (1, 2):
        sim = simulate_session(m, 40, seed=seed, rate_hz=50, hold_s=1.0)
        res = calibrate(m, sim.hold_means(), values=sim.values)
        assert not res.rejected
        _close_to_truth(res, sim.truth)
        assert 0.6 < res.sigma_scale < 1.5          # the noise model (sigma_mm included)
        assert res.rms_after < 0.3 < res.rms_before
        acc = predict_accuracy(res)
        realised = realised_errors(res.calibrated, sim.truth, res.poses)
        assert acc.quantity == ('position' if kind == 'point' else 'distance')
        assert 0.3 < np.sqrt(np.mean(realised ** 2)) / acc.rms_mm < 3.0


def test_point_frame_auto_is_started_by_registration_and_saved_back(tmp_path):
    m = variant('paper', 'point')
    assert m.measurement.frame_auto and all(f'frame.{c}' in m.free for c in 'xyz')
    sim = simulate_session(m, 30, seed=5, rate_hz=50, hold_s=1.0)
    res = calibrate(m, sim.hold_means(), values=sim.values)
    # the nominal is the registration: already within millimetres of the truth
    assert np.allclose(res.nominal.frame[:3], sim.truth.frame[:3], atol=5.0)
    assert np.allclose(res.calibrated.frame, sim.truth.frame, atol=0.2)
    text = result_yaml(res, res.poses)
    data = yaml.safe_load(text)
    assert data['model']['measurement']['type'] == 'point'
    assert data['model']['measurement']['frame']['x'] == pytest.approx(
        res.calibrated.get('frame.x'), abs=1e-6)
    assert {'position_rms_mm', 'position_p95_mm', 'poses'} <= set(data['accuracy'])
    assert 'distance_rms_mm' not in data['accuracy']
    assert len(data['residuals_mm']['after_rms_axis_mm']) == 3
    assert data['noise']['sigma_mm'] == pytest.approx(0.05)
    path = tmp_path / 'result.yaml'
    path.write_text(text)
    again = load_model(path)              # a result file loads as its calibrated model
    assert not again.measurement.frame_auto
    assert np.allclose(again.frame, res.calibrated.frame, atol=1e-6)
    assert set(again.free) == set(m.free)
    assert 'predicted position error' in format_table(res)


def test_point_gross_errors_are_rejected_pose_by_pose():
    m = variant('paper', 'point')
    sim = simulate_session(m, 50, seed=7, rate_hz=50, hold_s=1.0, n_gross=3,
                           gross_mm=(2.0, 4.0))
    res = calibrate(m, sim.hold_means(), values=sim.values)
    assert sorted(r.index for r in res.rejected) == sorted(sim.gross.tolist())
    assert all(r.residual_mm > 1.5 and r.z > 4.5 for r in res.rejected)
    _close_to_truth(res, sim.truth)
    d = result_to_dict(res, accuracy=False)
    assert d['poses']['rejected'] == sorted(sim.gross.tolist())


def _residual_change(model, q, S, V, d, t):
    v = model.vector.copy()
    for k, x in d.items():
        v[model.index(k)] += t * x
    return np.max(np.abs(rows(model, q, v, False, setup=S, values=V).r
                         - rows(model, q, setup=S, values=V).r))


def _null_directions_leave_the_residual(model, q, S, V, t=1e-3):
    if V is None:            # what the instrument read at the nominal, kept as the data
        V = measurement_of(model).predict(model, q, S)
    ident = analyse(model, q, setup=S, values=V)
    rng = np.random.default_rng(0)
    for d in ident.null_directions:
        other = {k: rng.normal() for k in model.free}
        null, generic = (_residual_change(model, q, S, V, d, t),
                         _residual_change(model, q, S, V, other, t))
        assert null < 1e-3 * generic, (d, null, generic)
    return ident


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10 ** 6))
def test_point_null_directions_are_the_base_pose_against_the_frame(seed):
    rng = np.random.default_rng(seed)
    m = variant('paper', 'point', free=['J1.theta_offset', 'J1.d', 'J2.theta_offset', 'J2.a',
                                        'J3.a', 'J4.a', 'tool.x', 'tool.z'])
    m = m.with_values({f'frame.{c}': v for c, v in zip(
        ('x', 'y', 'z', 'roll', 'pitch', 'yaw'), rng.uniform(-100, 100, 6))})
    q = sample_reachable(m, 30, rng)
    V = measurement_of(m).predict(m, q) + rng.normal(0, 0.05, (30, 3))
    ident = _null_directions_leave_the_residual(m, q, None, V)
    assert sorted(ident.held) == ['J1.d', 'J1.theta_offset']      # the frame takes it
    assert any('J1 offset against the sensor frame' in lab for lab in ident.labels)
    assert any('base origin shifted against the sensor frame' in lab
               for lab in ident.labels)


def test_point_on_a_urdf_chain_holds_the_base_and_estimates_the_frame():
    m = variant('ur5e', 'point', free='auto')
    q = sample_reachable(m, 80, np.random.default_rng(2))
    ident = _null_directions_leave_the_residual(m, q, None, None)
    assert not any(n.startswith('frame.') for n in ident.held)
    assert any('sensor frame' in lab for lab in ident.labels)


def test_distance_null_directions_station_and_length0():
    # station height and azimuth are a pivot's
    m = variant('paper', 'distance', free=['J1.theta_offset', 'J1.d', 'J2.a', 'J3.a',
                                           'J4.a', 'tool.z'])
    q = sample_reachable(m, 40, np.random.default_rng(4))
    ident = _null_directions_leave_the_residual(m, q, None, None)
    assert any('offset against pivot azimuth' in lab for lab in ident.labels)
    assert any('base height against pivot height' in lab for lab in ident.labels)
    # readings that never change (the bar-like case) cannot tell length0 from the scale
    rel = variant('paper', 'distance', relative=True, free=['J2.a', 'J3.a', 'J4.a', 'tool.z'])
    assert 'length0' in rel.free
    bar = _base('paper')
    q = sample_reachable(bar, 40, np.random.default_rng(5))
    rel = rel.with_values({'length0': bar.bar_length})
    V = np.zeros((len(q), 1))
    ident = _null_directions_leave_the_residual(rel, q, None, V)
    assert len(ident.held) == 1 and 'length0' in ident.null_directions[0]
    assert ident.labels == ['uniform scale of every length against the length at zero '
                            'reading (length0): the readings barely change']


def _stations_dict():
    m = variant('paper', 'distance', stations=[('A', (400.0, 0.0, 30.0), 0.0),
                                               ('B', (100.0, 350.0, 250.0), 1.5)])
    return m.to_dict()


@pytest.mark.parametrize('mutate, words', [
    (lambda d: d.update(setups=[]), 'setups must be a non-empty list of stations'),
    (lambda d: d['setups'][1].update(name='A'), "setup name 'A' is used twice"),
    (lambda d: d['setups'][1].update(name='tool'), "setup name 'tool' is reserved"),
    (lambda d: d['setups'][0].pop('pivot'), 'setup A has no pivot'),
    (lambda d: d['setups'][0].update(bar='short'),
     'unknown key setups[0].bar (a distance station takes name, pivot, length0)'),
    (lambda d: d['setups'].append(3), 'setups[2] must be a mapping'),
    (lambda d: d['setups'][1].update(length0='x'), 'B.length0'),
])
def test_bad_stations_name_the_problem(mutate, words):
    d = _stations_dict()
    assert model_from_dict(d, 'm').get('B.length0') == 1.5
    mutate(d)
    with pytest.raises(ModelError) as e:
        model_from_dict(d, 'm.yaml')
    assert words in str(e.value)


def test_bar_and_length0_of_a_setup_or_a_refusal():
    dist = model_from_dict(_stations_dict(), 'm')
    bar = _base('paper')
    assert dist.length0_of(1) == 1.5 and dist.length0_of(0) == 0.0
    assert bar.bar_of(0) == bar.get('bar_length') > 0
    with pytest.raises(ModelError, match="has no bar \\(its measurement is distance\\)"):
        dist.bar_of(0)
    with pytest.raises(ModelError, match="has no length0 \\(its measurement is ballbar\\)"):
        bar.length0_of(0)


def test_distance_stations_several_setups():
    stations = [('A', (400.0, 0.0, 30.0), 0.0), ('B', (100.0, 350.0, 250.0), 0.0),
                ('C', (150.0, -300.0, -50.0), 0.0)]
    m = variant('paper', 'distance', stations=stations, sigma=0.01)
    assert m.setup_names == ['A', 'B', 'C'] and 'B.length0' in m.layout
    assert 'B.length0' not in m.free                   # absolute: held at its value
    q, S, V = [], [], []
    sim = simulate_session(m, 25, seed=8, rate_hz=50, hold_s=1.0)
    q, S, V = sim.hold_means(), sim.hold_setup, sim.values
    assert set(S.tolist()) == {0, 1, 2}
    res = calibrate(m, q, setup=S, values=V)
    _close_to_truth(res, sim.truth)
    back = model_from_yaml(res.calibrated.to_yaml())
    assert back.setup_names == ['A', 'B', 'C']
    assert back.get('C.pivot.z') == pytest.approx(res.calibrated.get('C.pivot.z'), abs=1e-6)


def test_instrument_baseline_fits_only_the_instrument():
    m = variant('paper', 'point')
    sim = simulate_session(m, 30, seed=9, rate_hz=50, hold_s=1.0)
    res = calibrate(m, sim.hold_means(), values=sim.values)
    base, r = instrument_baseline(m, sim.hold_means(), values=sim.values)
    robot = [n for n in m.layout.names if m.layout.param(n).group in ('joint', 'tool')]
    assert all(base.get(n) == m.get(n) for n in robot)
    norms = np.linalg.norm(r, axis=1)
    assert np.sqrt(np.mean(norms ** 2)) > 5 * res.rms_after
    d = result_to_dict(res, accuracy=False, baseline=(base, r))
    assert d['baseline']['rms_mm'] > d['residuals_mm']['after_rms']
    assert set(d['baseline']['parameters']) == {f'frame.{c}' for c in
                                                ('x', 'y', 'z', 'roll', 'pitch', 'yaw')}


def test_weights_whiten_each_pose():
    m = variant('paper', 'point', sigma=0.1)
    q = sample_reachable(m, 10, np.random.default_rng(1))
    res = rows(m, q)
    w = Weights(m, res.dr_dq)
    G = res.dr_dq * m.q_sigma
    C = G @ G.transpose(0, 2, 1) + 0.01 * np.eye(3)
    white = w.Linv @ C @ w.Linv.transpose(0, 2, 1)
    assert np.allclose(white, np.eye(3), atol=1e-9)
    d = variant('paper', 'distance', sigma=0.02)
    g = rows(d, q).dr_dq[:, 0, :]
    assert np.allclose(pose_sigma(d, g) ** 2,
                       np.sum((g * d.q_sigma) ** 2, axis=1) + 0.02 ** 2)
    bar = _base('paper')
    gb = rows(bar, q).dr_dq[:, 0, :]
    assert np.array_equal(pose_sigma(bar, gb), np.maximum(
        np.linalg.norm(gb * bar.q_sigma, axis=1), 1e-9))    # a bar: encoder noise only


def test_model_files_refuse_bad_measurements_in_one_line():
    paper = yaml.safe_load((CONFIG / 'rv3aj_paper.yaml').read_text())

    def bad(change, match):
        d = dict(paper)
        d.update(change)
        with pytest.raises(ModelError, match=match) as e:
            model_from_dict(d)
        assert '\n' not in str(e.value)

    bad({'measurement': {'type': 'laser'}}, "measurement.type must be one of "
        f"{', '.join(TYPES)}, got 'laser'")
    bad({'measurement': {'type': 'point', 'sigma_mm': -1}}, 'sigma_mm must be positive')
    bad({'measurement': {'type': 'point'}}, 'sigma_mm is required')
    bad({'measurement': {'type': 'distance', 'sigma_mm': 0.1, 'frame': 'auto'}},
        r'unknown key measurement.frame \(a distance measurement takes')
    bad({'measurement': {'type': 'ballbar', 'relative': True}}, 'unknown key '
        'measurement.relative')
    bad({'measurement': {'type': 'point', 'sigma_mm': 0.1}}, 'pivot belongs to a ballbar '
        'or distance measurement')
    bad({'measurement': {'type': 'distance', 'sigma_mm': 0.1}}, 'bar_length belongs to a '
        'ballbar measurement')
    bad({'measurement': {'type': 'distance', 'sigma_mm': 0.1, 'relative': 'yes'}},
        'relative must be true or false')
    bad({'measurement': 'point'}, 'measurement must be a mapping')
    bad({'length0': 3.0}, 'length0 belongs to a distance measurement')
    d = {k: v for k, v in paper.items() if k not in ('pivot', 'bar_length')}
    d['uncertainty'] = {}
    d['free'] = ['J2.a']
    bad_frame = dict(d, measurement={'type': 'point', 'sigma_mm': 0.1,
                                     'frame': {'x': 1.0, 'tilt': 2.0}})
    with pytest.raises(ModelError, match='unknown key measurement.frame.tilt'):
        model_from_dict(bad_frame)


def test_every_shipped_model_is_a_ballbar_and_saves_as_before():
    """A model file that names no instrument is a ball-bar's (the point and distance ones do)."""
    for f in sorted(CONFIG.glob('*.yaml')):
        data = yaml.safe_load(f.read_text())
        if not isinstance(data, dict) or 'rvcal_model' not in data or 'measurement' in data:
            continue
        m = load_model(f)
        assert m.measurement.type == 'ballbar' and not m.measurement.explicit
        assert 'measurement' not in m.to_dict()
    explicit = model_from_dict(dict(yaml.safe_load((CONFIG / 'rv3aj_paper.yaml')
                                                   .read_text()),
                                    measurement={'type': 'ballbar'}))
    assert explicit.to_dict()['measurement'] == {'type': 'ballbar'}


def test_point_model_refuses_missing_values_and_too_few_poses():
    m = variant('paper', 'point')
    q = sample_reachable(m, 40, np.random.default_rng(2))
    with pytest.raises(CalibrationError, match=r'needs its measured values \(x, y, z'):
        calibrate(m, q)
    V = measurement_of(m).predict(m, q)
    with pytest.raises(CalibrationError, match='at least 3 poses'):
        calibrate(m, q[:2], values=V[:2])
    with pytest.raises(CalibrationError, match=r'must be an \(40, 3\) array'):
        calibrate(m, q, values=V[:, :2])
    V[3, 1] = np.nan
    with pytest.raises(CalibrationError, match='pose 3 are NaN'):
        calibrate(m, q, values=V)
    with pytest.raises(CalibrationError, match='measures nothing'):
        calibrate(_base('paper'), q, values=V)


def test_block_choice_equals_row_choice_for_one_row():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(300, 8))
    M0 = 1e-3 * np.eye(8)
    rows_ = plan.greedy_exchange(A, 12, M0)
    blocks = plan.greedy_exchange(A[:, None, :], 12, M0)
    assert sorted(rows_.tolist()) == sorted(blocks.tolist())


def test_planning_and_guidance_with_three_rows_per_pose():
    m = variant('paper', 'point')
    rng = np.random.default_rng(3)
    cand = plan.prepare_candidates(m, n=400, rng=rng)
    assert cand.rows.shape[1] == 3
    chosen = cand.q[plan.d_optimal(m, cand, 15)]
    random = cand.q[rng.choice(len(cand.q), 15, replace=False)]
    assert (log_det(m, chosen, cand.names, cand.scale)
            > log_det(m, random, cand.names, cand.scale) + 1.0)
    nxt = plan.next_targets(m, chosen[:5], 2, candidates=cand)
    assert nxt.shape == (2, m.n_joints)
    adv = advise_next(m, chosen, k=10, rng=np.random.default_rng(0))
    assert adv.here_mm < adv.now_mm and adv.pivot is None
    assert 'position error' in adv.text()
    with pytest.raises(ModelError, match='for a fixed ball-bar'):
        plan.search_placements(m)


def test_markers_ask_the_instrument():
    m = variant('paper', 'point')
    sim = simulate_session(m, 12, seed=2, rate_hz=50, hold_s=1.0)
    res = calibrate(m, sim.hold_means(), values=sim.values)
    out = markers(res.calibrated, res.poses, values=res.values)
    ns = {mk['ns'] for mk in out}
    assert {'measured', 'balls'} <= ns and 'pivots' not in ns
    measured = next(mk for mk in out if mk['ns'] == 'measured' and mk['id'] == 0)
    assert len(measured['points']) == 12
    d = variant('paper', 'distance', sigma=0.01)
    sim = simulate_session(d, 12, seed=2, rate_hz=50, hold_s=1.0)
    out = markers(d, sim.hold_means(), values=sim.values)
    assert {'stations', 'ranges', 'balls'} <= {mk['ns'] for mk in out}
    assert len(next(mk for mk in out if mk['ns'] == 'ranges')['points']) == 24


def test_registry_names_every_type():
    assert {'ballbar', 'distance', 'point'} <= set(TYPES)      # and any module added
    for name, kind in TYPES.items():
        assert kind.name == name and kind.k >= 1


def test_cli_refuses_a_point_session_without_measurements_in_one_line(tmp_path, capsys):
    from rvcal_ros.cli import main as cli_main
    from rvcal_ros.simulate import write_session
    m = variant('paper', 'point')
    path = tmp_path / 'point.yaml'
    m.save(path)
    assert load_model(path).measurement.frame_auto        # saved back as it was read
    sim = simulate_session(m, 12, seed=1, rate_hz=40, hold_s=0.6)
    sim.values = None            # a session of joint states and captures only
    write_session(sim, m, tmp_path / 'S', captures=True)
    rc = cli_main(['calibrate', str(tmp_path / 'S'), '--model', str(path),
                   '--out', str(tmp_path / 'r.yaml')])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not (tmp_path / 'r.yaml').exists()
    assert len(err.splitlines()) == 1 and 'no /rvcal/measurements' in err
    assert 'its captures have no measured values' in err


def test_planned_poses_for_stations_and_points():
    from rvcal_ros.planning.placements import plan_poses
    stations = [('A', (400.0, 0.0, 30.0), 0.0), ('B', (100.0, 350.0, 250.0), 0.0)]
    d = variant('paper', 'distance', stations=stations, sigma=0.01)
    poses, pred, crit = plan_poses(d, 8, np.random.default_rng(1), n_candidate=150)
    assert sorted(poses) == ['A', 'B'] and all(len(v) == 8 for v in poses.values())
    assert np.isfinite(pred) and pred > 0
    m = variant('paper', 'point')
    poses, pred, _ = plan_poses(m, 10, np.random.default_rng(2), n_candidate=300)
    rng = np.random.default_rng(3)
    res_opt = calibrate(m, poses[''], values=measurement_of(m).predict(m, poses['']) +
                        rng.normal(0, 0.05, (10, 3)))
    assert res_opt.ident.rank == len(res_opt.ident.estimated)
    assert pred < 0.2
