"""
``column_bending:``: a prismatic column bends under the moment of the arm it carries.

The top tilts by b L (r x g^) and shifts by (L / 2) theta x a (L the column's length, r the
measured point's reach from the top): analytic Jacobians against finite differences, the
model file round trip, a simulated bent column calibrated back (and chosen by the
cross-validation), and what is refused.
"""
from __future__ import annotations

import numpy as np
import pytest

from rvcal_ros.errors import ModelError
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.robot import model_from_yaml
from rvcal_ros.simulate import perturb, simulate_session
from fk_helpers import joint_fd
from test_urdf_mimic import column_urdf, point_model, poses

BEND = {'joint': 'lift', 'at': 'top'}       # the column's top: the parent link of 'top'


def bent_model(value: float = 0.0, **extra):
    _, d = point_model(column_urdf(2))
    d['column_bending'] = dict(BEND, value=value)
    d.update(extra)
    return model_from_dict(d, '<bent>'), d


def fresh_rms(a, b, q) -> float:
    e = measurement_of(a).predict(a, q) - measurement_of(b).predict(b, q)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def test_bending_tilts_the_top_with_extension_and_reach():
    model, _ = bent_model(0.05)
    flat, _ = bent_model(0.0)
    q = poses(model, 20, seed=2)
    d = np.linalg.norm(forward(model, q, False).E - forward(flat, q, False).E, axis=1)
    assert d.max() > 0.5
    short, long_ = q.copy(), q.copy()
    short[:, 0], long_[:, 0] = 1.6, 3.6
    ds = np.linalg.norm(forward(model, short, False).E - forward(flat, short, False).E, axis=1)
    dl = np.linalg.norm(forward(model, long_, False).E - forward(flat, long_, False).E, axis=1)
    assert np.all(dl > ds)                         # grows with the column's length


def test_bending_jacobians_match_finite_differences():
    model, _ = bent_model(0.05)
    rng = np.random.default_rng(4)
    model = model.with_vector(model.vector + rng.normal(0, 0.2, len(model.vector)))
    model = model.with_values({'lift.bending': 0.05})      # about 0.2 deg of tilt
    q = poses(model, 5, seed=6)
    kin = forward(model, q)
    dp, dq = kin.jacobians()
    for i in range(len(model.vector)):
        v = model.vector.copy()
        v[i] += 1e-5
        ep = forward(model, q, False, vector=v).E
        v[i] -= 2e-5
        fd = (ep - forward(model, q, False, vector=v).E) / 2e-5
        assert np.abs(fd - dp[:, :, i]).max() < 1e-5, model.layout.names[i]
    for j, fd in enumerate(np.moveaxis(joint_fd(model, q), 2, 0)):
        # first order in the tilt (milliradians): 1e-4 of the column
        assert np.abs(fd - dq[:, :, j]).max() < 1e-4 * np.abs(fd).max()
    u = rng.normal(size=(len(q), 3))
    pp, pq = kin.project(u)
    assert np.allclose(pq, np.einsum('nkj,nk->nj', dq, u), atol=1e-9)
    assert np.allclose(pp, np.einsum('nkp,nk->np', dp, u), atol=1e-9)


def test_the_model_file_keeps_the_block_and_geometry_only_drops_it():
    model, _ = bent_model(0.04)
    again = model_from_yaml(model.to_yaml())
    q = poses(model, 4)
    assert again.bending is not None and again.get('lift.bending') == pytest.approx(0.04)
    assert np.abs(forward(again, q, False).E - forward(model, q, False).E).max() < 1e-9
    geo = model.geometry_only()
    assert geo.bending is None and 'lift.bending' not in geo.layout.names
    assert 'lift.bending' in model.free                # free by itself, as a compliance


def test_a_simulated_bent_column_calibrates_back_and_is_chosen():
    model, d = bent_model(0.0)
    truth = perturb(model, np.random.default_rng(3)).with_values({'lift.bending': 0.06})
    sim = simulate_session(model, n_poses=60, seed=5, truth=truth)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    q = poses(model, 40, seed=8)
    assert res.calibrated.get('lift.bending') == pytest.approx(0.06, abs=0.005)
    with_bend = fresh_rms(res.calibrated, sim.truth, q)
    geo = calibrate(model.geometry_only(), sim.hold_means(), values=sim.values)
    assert with_bend < 0.1 < fresh_rms(geo.calibrated, sim.truth, q)
    auto = model_from_dict(dict(d, prior_scale='auto'), '<auto>')
    chosen = calibrate(auto, sim.hold_means(), values=sim.values)
    assert chosen.selection['chosen']['compliance'] is True
    assert 'lift.bending' in chosen.ident.estimated


@pytest.mark.parametrize('change, words', [
    ({'joint': 'j1'}, 'must be a measured prismatic joint'),
    ({'joint': 'stage0_joint'}, 'must be a measured prismatic joint'),
    ({'at': 'base_mount'}, 'must come after the column'),
    ({'at': 'nope'}, 'must be a joint on the chain'),
    ({'gravity': [0, 0, 0]}, 'gravity must not be zero'),
    ({'stiffness': 1}, 'column_bending must be a mapping'),
])
def test_bad_bending_blocks_are_refused(change, words):
    _, d = point_model(column_urdf(2))
    d['column_bending'] = dict(BEND, **change)
    with pytest.raises(ModelError, match=words):
        model_from_dict(d, '<bad>')


def test_import_adds_the_block_and_refuses_a_bad_one(tmp_path, capsys):
    from urdf_helpers import run_cli
    urdf = tmp_path / 'column.urdf'
    urdf.write_text(column_urdf(3))
    args = ['import', str(urdf), '--base', 'base', '--tip', 'tool', '--measure', 'point',
            '--ball', '10,-20,80', '--sigma-mm', '0.1']
    rc, _, err = run_cli(args + ['--column-bending', 'lift,top', '--out',
                                 str(tmp_path / 'm.yaml')], capsys)
    assert rc == 0, err
    model = model_from_yaml((tmp_path / 'm.yaml').read_text())
    assert model.bending.joint == 'lift' and 'lift.bending' in model.free
    rc, _, err = run_cli(args + ['--column-bending', 'j1,top', '--out',
                                 str(tmp_path / 'bad.yaml')], capsys)
    assert rc == 2 and 'must be a measured prismatic joint' in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / 'bad.yaml').exists()
