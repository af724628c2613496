"""
Predicted distance accuracy: honest against simulated truths, gauge-free, reported.

Reported in the result file, the summary and the verdict; the markers as plain data.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main as cli_main
from rvcal_ros.estimation import accuracy as AC
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.output.markers import SPHERE, SPHERE_LIST, markers
from rvcal_ros.model import load_model, model_from_dict
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.output.result import format_table, result_to_dict
from rvcal_ros.simulate import perturb, simulate_session, write_session

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
CUPS = ROOT / 'config' / 'rv3aj_paper_cups.yaml'


def _session(model, truth, n, rng):
    q = sample_reachable(truth, n, rng)
    return q + rng.normal(0, 1, q.shape) * model.q_sigma


def _realised(res, truth):
    qe = res.poses[res.used]                   # every pose the calibration used
    return float(np.sqrt(np.mean(AC.realised_errors(res.calibrated, truth, qe) ** 2)))


def test_prediction_is_consistent_with_the_realised_error():
    """
    One placement, 25 deg cups: the prediction agrees with the realised error.

    Per session the realised RMS distance error is within a loose band of the prediction
    (it is one draw of a few-degree-of-freedom error), and over the sessions the two
    agree (the tight figure is bench/bench_cells.py's).
    """
    model = load_model(CUPS)
    rng = np.random.default_rng(17)
    real, pred = [], []
    for _ in range(8):
        truth = perturb(model, rng)
        res = calibrate(model, _session(model, truth, 60, rng))
        acc = AC.predict_accuracy(res, rng=rng)
        r = _realised(res, truth)
        assert r < 3.0 * acc.distance_rms_mm, (r, acc)
        real.append(r)
        pred.append(acc.distance_rms_mm)
    ratio = np.sqrt(np.mean(np.square(real)) / np.mean(np.square(pred)))
    assert 0.5 < ratio < 1.6, (real, pred)


def test_where_first_order_fails_the_bootstrap_is_used():
    """
    A placement in front of the robot, 25 deg cups: the bootstrap is used.

    The least-squares fit wanders along the valleys of its cost far beyond its
    first-order std. The prediction says so (bootstrap, several times the first-order
    figure) and is near the realised error.
    """
    model = load_model(CUPS).with_values({'pivot.x': 400.0, 'pivot.z': -150.0})
    rng = np.random.default_rng(23)
    real, pred, first = [], [], []
    for _ in range(3):
        truth = perturb(model, rng)
        res = calibrate(model, _session(model, truth, 90, rng))
        acc = AC.predict_accuracy(res, rng=rng, runs=60)
        assert acc.method == 'bootstrap' and acc.nonlinearity > AC.NONLINEARITY_LIMIT
        assert acc.distance_rms_mm > 2.0 * acc.linear_rms_mm
        real.append(_realised(res, truth))
        pred.append(acc.distance_rms_mm)
        first.append(acc.linear_rms_mm)
        assert 'bootstrap of' in acc.summary()
    ratio = np.sqrt(np.mean(np.square(real)) / np.mean(np.square(pred)))
    lin = np.sqrt(np.mean(np.square(real)) / np.mean(np.square(first)))
    assert 0.5 < ratio < 2.0 and lin > 2.0, (real, pred, first)


def test_prediction_is_gauge_free():
    """
    Holding pivot.y or the J1 offset changes the stds, not the predicted distance error.

    The two are the same null direction.
    """
    from conftest import PAPER_FREE_11
    model = load_model(PAPER)
    model.free = list(PAPER_FREE_11)          # the paper's own set: pivot.y free too
    rng = np.random.default_rng(3)
    q = _session(model, perturb(model, rng), 40, rng)
    a = calibrate(model, q)
    d = model.to_dict()
    d['uncertainty'] = {'bar_length': 0.01, 'J1.theta_offset': 0.001}
    b = calibrate(model_from_dict(d), q)
    assert a.ident.held == ['pivot.y'] and b.ident.held == ['J1.theta_offset']
    assert a.std['J1.theta_offset'] != pytest.approx(b.std['pivot.y'], rel=1e-3)
    pa = AC.predict_accuracy(a, method='linear').distance_rms_mm
    pb = AC.predict_accuracy(b, method='linear').distance_rms_mm
    assert pa == pytest.approx(pb, rel=1e-4)


def test_workspace_poses_and_the_verdict():
    model = load_model(PAPER)
    rng = np.random.default_rng(4)
    res = calibrate(model, _session(model, perturb(model, rng), 40, rng))
    task = sample_reachable(model, 12, rng)
    acc = AC.predict_accuracy(res, q_eval=task, method='linear')
    assert acc.source == 'workspace' and acc.poses == 12 and acc.pairs == 66
    assert len(acc.per_pose_mm) == 12
    good = AC.verdict(acc, 10 * acc.distance_rms_mm)
    # a forecast alone is at best predicted (only held-out evidence gives met)
    assert good.status == 'predicted' and not good.ok and 'meets the target' in good.line
    assert good.line.startswith('predicted to meet, not verified')
    bad = AC.verdict(acc, 0.5 * acc.distance_rms_mm)
    assert not bad.ok and 'worse than the target' in bad.line and 'plan --setups' in bad.line
    with pytest.raises(ValueError):
        AC.verdict(acc, 0.0)


def test_result_file_summary_and_cli(tmp_path, capsys):
    model = load_model(PAPER)
    sim = simulate_session(model, 30, seed=9, rate_hz=40, hold_s=1.5)
    write_session(sim, model, tmp_path / 's')
    res = calibrate(model, sim.hold_means())
    d = result_to_dict(res, target_accuracy=0.001)
    acc = d['accuracy']
    assert {'distance_rms_mm', 'distance_p95_mm', 'poses', 'method'} <= set(acc)
    assert acc['poses'] == len(res.used) and len(acc['per_pose_mm']) == len(res.used)
    assert d['verdict']['met'] is False
    table = format_table(res)
    assert 'predicted distance error (1 sigma, ball centre to ball centre)' in table
    out = tmp_path / 'r.yaml'
    assert cli_main(['calibrate', str(tmp_path / 's'), '--model', str(PAPER), '--out',
                     str(out), '--target-accuracy', '0.001']) == 0
    text = capsys.readouterr().out
    assert 'verdict: not met' in text and ('add a placement' in text or 'more poses' in text)
    saved = yaml.safe_load(out.read_text())
    assert saved['verdict']['target_mm'] == 0.001 and 'advice' in saved['verdict']
    assert cli_main(['calibrate', str(tmp_path / 's'), '--model', str(PAPER),
                     '--target-accuracy', '100']) == 0
    assert 'verdict: predicted to meet, not verified' in capsys.readouterr().out
    assert cli_main(['calibrate', str(tmp_path / 's'), '--model', str(PAPER),
                     '--target-accuracy', '-1']) == 2
    ws = tmp_path / 'w.yaml'
    ws.write_text(yaml.safe_dump([{j: 10.0 * k for j in model.joint_names} for k in range(1, 4)]))
    assert cli_main(['calibrate', str(tmp_path / 's'), '--model', str(PAPER), '--out',
                     str(out), '--workspace', str(ws), '--no-advice']) == 0
    assert yaml.safe_load(out.read_text())['accuracy']['source'] == 'workspace'
    report = tmp_path / 'rep.png'
    capsys.readouterr()
    assert cli_main(['report', str(out), '--out', str(report)]) == 0
    assert report.read_bytes()[:4] == b'\x89PNG'


def test_markers_are_plain_data_in_metres():
    cells = load_model(ROOT / 'config' / 'rv3aj_paper_cells.yaml')
    rng = np.random.default_rng(1)
    q = np.concatenate([sample_reachable(cells, 5, rng, setup=k) for k in range(3)])
    S = np.repeat(np.arange(3), 5)
    r = np.linspace(0, 0.3, 15)
    ms = markers(cells, q, S, residual_mm=r, next_q=q[0], next_setup=0,
                 residual_scale_mm=0.1)
    assert {m['ns'] for m in ms} == {'pivots', 'bar_sphere', 'balls', 'next'}
    assert all(m['header']['frame_id'] == 'base_link' for m in ms)
    piv = [m for m in ms if m['ns'] == 'pivots' and m['type'] == SPHERE]
    assert len(piv) == 3 and piv[1]['pose']['position']['x'] == pytest.approx(0.150)
    spheres = [m for m in ms if m['ns'] == 'bar_sphere']
    assert spheres[0]['scale']['x'] == pytest.approx(2 * 0.3079) and \
        spheres[0]['color']['a'] < 0.5
    balls = [m for m in ms if m['ns'] == 'balls']
    assert [m['type'] for m in balls] == [SPHERE_LIST] * 3
    assert sum(len(m['points']) for m in balls) == 15
    first, last = balls[0]['colors'][0], balls[2]['colors'][-1]
    assert first['g'] == 1.0 and first['r'] == 0.0          # 0 mm: green
    assert last['r'] == 1.0 and last['g'] == 0.0            # 3 x the scale: red
    assert yaml.safe_load(yaml.safe_dump(ms)) == ms         # plain data (also JSON-able)


def _misfit_session(seed=3):
    """Return a point session whose last 6 captures, near one configuration, are 2.2 mm off."""
    import sys
    sys.path.insert(0, str(ROOT / 'bench'))
    from bench_honesty import Holds, instruments
    from rvcal_ros.measurement import measurement_of
    from rvcal_ros.simulate import Unmodelled
    model, _ = instruments()['point']
    kind = measurement_of(model)
    truth = perturb(model, np.random.default_rng(seed))
    sim = Holds(model, 50, seed, truth, Unmodelled())
    rng = np.random.default_rng(9)
    qt = sim.true_poses[0] + rng.normal(0.0, 0.01, (6, model.n_joints))
    v = kind.simulate_values(sim.truth, qt, np.zeros(6, dtype=int), rng) + [2.0, 1.0, 0.0]
    q = np.concatenate([sim.q, qt + rng.normal(0.0, 1.0, qt.shape) * model.q_sigma])
    res = calibrate(model, q, values=np.concatenate([sim.values, v]))
    fresh = simulate_session(model, 30, seed=seed + 1000, truth=truth, rate_hz=50,
                             hold_s=1.0, setups=[0])
    return model, kind, res, fresh


def test_named_misfit_is_carried_where_it_sits_not_at_every_pose():
    """
    A group of poses the model cannot fit, named and kept, is not a floor of every pose.

    The goodness of fit's floor had carried the group's 2.2 mm to every prediction:
    held out on fresh poses away from it the predicted residual was 1.73 times the
    realised one (the column robot's 1.39). Split, the others' floor everywhere and the
    group's own where it sits: the fresh poses' prediction holds, the captured group's
    poses keep theirs (their elements carry it), and the verify path predicts the same.
    """
    from rvcal_ros.simulate import hold_captures
    model, kind, res, fresh = _misfit_session()
    assert [g['poses'] for g in res.outliers['misfit']] == [[50, 51, 52, 53, 54, 55]]
    assert res.fit.regime == 'unexplained' and len(res.used) == 56
    qf = hold_captures(fresh)
    e = kind.predict(res.calibrated, qf) - fresh.values
    real = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    pred = float(np.sqrt(np.mean(AC.predicted_residuals(res, qf) ** 2)))
    assert 0.8 <= pred / real <= 1.25, pred / real
    from rvcal_ros.estimation.misfit import misfit_poses, pose_floors
    assert list(misfit_poses(res)) == [50, 51, 52, 53, 54, 55]
    # the captured poses: the group's own floor on its poses, the others' on the rest
    fp, fu = pose_floors(res)
    assert np.all(fp[50:] == fp[50]) and np.all(fp[:50] == fp[0]) and fp[50] > 2 * fp[0]
    assert np.all(fu >= fp) and fp[0] <= res.fit.floor_point_mm
    cap = AC.predict_accuracy(res)
    per = np.asarray(cap.per_pose_mm)
    assert per[50:].min() > 2 * float(np.median(per[:50]))
    work = AC.predict_accuracy(res, q_eval=qf)
    assert work.rms_mm < 0.75 * cap.rms_mm and work.upper_mm >= work.rms_mm
    # a fresh pose at the group's configuration carries the group's floor
    near = AC.predicted_residuals(res, res.poses[50:51])[0]
    assert near > 2 * float(np.median(AC.predicted_residuals(res, qf)))


def _bench_cell(name: str, seed: int, un):
    """One session of bench_honesty's cell: the calibration, its truth and poses."""
    import sys
    sys.path.insert(0, str(ROOT / 'bench'))
    from bench_honesty import Holds, instruments
    model, n = instruments()[name]
    sim = Holds(model, n, seed, perturb(model, np.random.default_rng(seed)), un)
    res = calibrate(model, sim.q, setup=sim.setup, values=sim.values)
    u = np.asarray(res.used)
    real = AC.realised_errors(res.calibrated, sim.truth, sim.reported[u], sim.true[u])
    return res, float(np.sqrt(np.mean(real ** 2)))


def test_one_component_rows_bound_the_floor_as_a_joint_error(monkeypatch):
    """
    A distance from one station sees one component of the point; a joint error moves it.

    bench_honesty's cell distance x 1 station, compliance 0.002 deg/(N m), seed 19: the
    realised distance error 0.445 mm was above the 95 % bound (0.395 mm) when the floor's
    largest value went to a distance as a row's (sqrt(2) f). Read as a joint error (the
    encoders' shape) the same residuals allow 1.37 times that on the distances: the bound
    holds. The prediction itself (the point estimate) is the row's, unchanged.
    """
    from rvcal_ros.pipeline import forecast
    from rvcal_ros.simulate import Unmodelled
    res, real = _bench_cell('distance1', 19, Unmodelled(compliance=0.002))
    acc, _ = forecast(res, rng=np.random.default_rng(19))
    assert acc.upper_mm >= real > 1.5 * acc.rms_mm
    assert acc.joint_factor > 1.2
    assert acc.floor_upper_mm == pytest.approx(
        np.sqrt(2.0) * acc.joint_factor * res.fit.floor_upper_mm)
    # the floor's bound read as a row's (the old conversion): the bound fails
    monkeypatch.setattr(AC, 'joint_factor', lambda *a, **k: 1.0)
    row, _ = forecast(res, rng=np.random.default_rng(19))
    assert row.rms_mm == acc.rms_mm and row.joint_factor == 1.0
    assert row.upper_mm < real


def test_the_joint_reading_is_one_where_the_rows_see_the_whole_point():
    """A point instrument measures every component: nothing to convert; and no floor, none."""
    from rvcal_ros.simulate import Unmodelled
    res, _ = _bench_cell('point', 3, Unmodelled(compliance=0.002))
    assert res.fit.floor_upper_mm > 0
    assert AC.predict_accuracy(res, method='linear').joint_factor == 1.0
    res, _ = _bench_cell('ballbar', 3, Unmodelled())
    f = AC.joint_factor(res.calibrated, res.poses[res.used], res.poses[res.used], res.fit)
    assert f >= 1.0
    clean = AC.predict_accuracy(res, method='linear')
    assert clean.joint_factor == (f if res.fit.floor_upper_mm > 0 else 1.0)


def test_the_joint_floor_solves_its_equation_with_a_pose_shared_by_stations():
    """One joint error per pose: the rows of a pose seen from two stations share it."""
    from rvcal_ros.estimation.estimator import solve_floor
    rng = np.random.default_rng(5)
    n, k, J = 30, 1, 3
    q = rng.normal(size=(n, J))
    q = np.vstack([q, q])                                   # every pose from two stations
    r = rng.normal(size=(2 * n, k)) * 2.0
    C = np.full((2 * n, k, k), 1.0)
    D = rng.normal(size=(2 * n, k, J))
    e, Cb, Sb = AC._shared_pose_blocks(q, r, C, D)
    assert [x.shape for x in e] == [(n, 2)]
    # the groups in the order of their poses (sorted): compare as sets
    assert np.allclose(np.sort(Sb[0][:, 0, 1]),
                       np.sort(np.einsum('nj,nj->n', D[:n, 0], D[n:, 0])))
    assert np.allclose(Cb[0][:, 0, 1], 0.0) and np.allclose(Cb[0][:, 1, 1], 1.0)
    dof = 40.0
    t = AC._solve_joint_floor(e, Cb, Sb, dof)
    M = Cb[0] + t * t * Sb[0]
    assert np.einsum('ni,ni->', e[0], np.linalg.solve(M, e[0][..., None])[..., 0]) == \
        pytest.approx(dof, rel=1e-6)
    # independent rows and the row's own shape (S = I): the row floor's equation
    one = AC._shared_pose_blocks(np.arange(2 * n)[:, None], r, C,
                                 np.ones((2 * n, k, 1)))
    assert AC._solve_joint_floor(*one, dof) == pytest.approx(solve_floor(r, C, dof),
                                                             rel=1e-6)
