"""
URDF ``<mimic>`` joints on the chain: telescoping columns and a palletizer's parallelogram.

A mimic moves by multiplier * q_source + offset; its source is the measured joint, on the
chain or off it (a column's actuator). Import, FK against an independent library
(pytransform3d, the mimic joints set by hand from the file's tags), analytic Jacobians
against finite differences, a simulated session calibrated back, and the export (with and
without a template) read back to 1e-6 mm.
"""
from __future__ import annotations

import numpy as np
import pytest
from lxml import etree

from rvcal_ros.errors import ModelError
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.robot import model_from_yaml
from rvcal_ros.model.urdf import export_urdf, model_dict_from_urdf, parse_urdf
from rvcal_ros.simulate import perturb, simulate_session
from fk_helpers import joint_fd
from urdf_helpers import joint_xml, library_fk_many, robot_xml

BALL = (10.0, -20.0, 80.0)          # mm in the tip link


def column_urdf(stages: int) -> str:
    """
    Return a telescoping column of ``stages`` mimic stages carrying a 3R arm.

    ``lift`` (the measured column height, m) drives a pseudo tip off the chain; each stage
    slides by lift / stages + offset along z, the arm hangs on the last.
    """
    joints = [joint_xml('base_mount', 'fixed', 'base', 'column_base', (0.5, 0.0, 0.14)),
              joint_xml('lift', 'prismatic', 'column_base', 'pseudo_tip', axis=(0, 0, 1),
                        limits=(1.5, 3.9))]
    parent, links = 'column_base', ['base', 'column_base', 'pseudo_tip']
    for k in range(stages):
        child = f'stage{k}'
        joints.append(joint_xml(f'stage{k}_joint', 'prismatic', parent, child,
                                (0.001 * k, 0.0, 0.0), axis=(0, 0, 1), limits=(-1.5, 1.5),
                                extra=f'<mimic joint="lift" multiplier="{1.0 / stages!r}" '
                                      f'offset="{-0.7 - 0.01 * k}"/>'))
        links.append(child)
        parent = child
    joints += [joint_xml('top', 'fixed', parent, 'mount', (0.0, 0.0, 1.44),
                         (1.5707963, 0.0, 1.5707963)),
               joint_xml('j1', 'revolute', 'mount', 'l1', (0, 0, 0.15), axis=(0, 0, 1)),
               joint_xml('j2', 'revolute', 'l1', 'l2', (0, 0.03, 0), (0, -1.571, -1.571),
                         axis=(0, 0, 1)),
               joint_xml('j3', 'revolute', 'l2', 'tool', (0.62, 0, 0), (0, 0, 1.571),
                         axis=(0, 0, 1))]
    links += ['mount', 'l1', 'l2', 'tool']
    return robot_xml(links, joints, name=f'column{stages}')


def palletizer_urdf() -> str:
    """
    Return a palletizer-like arm: j3 mimics j2 with multiplier -1 (a parallelogram).

    The forearm keeps its orientation as the upper arm swings; j4 turns the flange.
    """
    joints = [joint_xml('j1', 'revolute', 'base', 'l1', (0, 0, 0.4), axis=(0, 0, 1)),
              joint_xml('j2', 'revolute', 'l1', 'l2', (0.2, 0, 0.3), axis=(0, 1, 0),
                        limits=(-1.2, 1.2)),
              joint_xml('j3', 'revolute', 'l2', 'l3', (0, 0, 1.1), axis=(0, 1, 0),
                        extra='<mimic joint="j2" multiplier="-1" offset="0.05"/>'),
              joint_xml('j_elbow', 'revolute', 'l3', 'l4', (0.05, 0, 0), axis=(0, 1, 0),
                        limits=(-1.0, 1.0)),
              joint_xml('j4', 'revolute', 'l4', 'l5', (1.2, 0, 0), axis=(0, 0, 1)),
              joint_xml('flange', 'fixed', 'l5', 'tool', (0, 0, -0.25))]
    return robot_xml(['base', 'l1', 'l2', 'l3', 'l4', 'l5', 'tool'], joints, name='pal')


ROBOTS = {'column2': (lambda: column_urdf(2), ['lift', 'j1', 'j2', 'j3']),
          'column3': (lambda: column_urdf(3), ['lift', 'j1', 'j2', 'j3']),
          'palletizer': (palletizer_urdf, ['j1', 'j2', 'j_elbow', 'j4'])}


def point_model(text: str, sigma: float = 0.01):
    doc = parse_urdf(text, '<test>')
    d = model_dict_from_urdf(doc, 'base', 'tool', ','.join(map(str, BALL)), '0,0,0', 1.0)
    for k in ('pivot', 'bar_length', 'uncertainty'):
        d.pop(k)
    d['measurement'] = {'type': 'point', 'sigma_mm': sigma, 'frame': 'auto'}
    return model_from_dict(d, '<test>'), d


def mimic_tags(text: str) -> dict:
    """Return {mimic joint: (source, multiplier, offset)} as the file's tags say."""
    root = etree.fromstring(text.encode() if isinstance(text, str) else text)
    out = {}
    for j in root.iter('joint'):
        m = j.find('mimic')
        if m is not None:
            out[j.get('name')] = (m.get('joint'), float(m.get('multiplier', 1)),
                                  float(m.get('offset', 0)))
    return out


def library_points(text: str, names, q, tip='tool', base='base', ball=BALL) -> np.ndarray:
    """Ball centres (mm) by pytransform3d, each mimic joint set from the file's tags."""
    tags = mimic_tags(text)
    names = list(names)
    cols = [q[:, names.index(s)] * m + o for s, m, o in tags.values()]
    full = np.column_stack([q] + cols) if cols else q
    return library_fk_many(text, base, tip, names + list(tags), full,
                           np.asarray(ball) / 1000.0) * 1000.0


def poses(model, n=6, seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = model.q_limits.T
    return rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0), (n, model.n_joints))


@pytest.mark.parametrize('robot', list(ROBOTS))
def test_mimic_chains_import_and_match_an_independent_fk(robot):
    make, measured = ROBOTS[robot]
    text = make()
    model, d = point_model(text)
    assert model.joint_names == measured
    mimics = {cj.name: cj.mimic for cj in model.chain if cj.mimic is not None}
    assert set(mimics) == set(mimic_tags(text))
    q = poses(model)
    E = forward(model, q, jacobians=False).E
    assert np.abs(E - library_points(text, measured, q)).max() < 1e-7      # mm
    again = model_from_yaml(model.to_yaml())          # the model file keeps the relation
    assert [c.mimic for c in again.chain] == [c.mimic for c in model.chain]
    assert np.abs(forward(again, q, jacobians=False).E - E).max() < 1e-12


@pytest.mark.parametrize('robot', list(ROBOTS))
def test_mimic_jacobians_match_finite_differences(robot):
    model, _ = point_model(ROBOTS[robot][0]())
    rng = np.random.default_rng(3)
    model = model.with_vector(model.vector + rng.normal(0, 0.3, len(model.vector)))
    q = poses(model, 4, seed=5)
    dp, dq = forward(model, q).jacobians()
    h = 1e-5
    for i in range(len(model.vector)):
        v = model.vector.copy()
        v[i] += h
        ep = forward(model, q, False, vector=v).E
        v[i] -= 2 * h
        fd = (ep - forward(model, q, False, vector=v).E) / (2 * h)
        assert np.abs(fd - dp[:, :, i]).max() < 1e-5, model.layout.names[i]
    for j, fd in enumerate(np.moveaxis(joint_fd(model, q), 2, 0)):
        assert np.abs(fd - dq[:, :, j]).max() < 1e-4 * max(1.0, np.abs(fd).max())


def test_a_source_offset_shows_through_every_stage_it_drives():
    model, _ = point_model(column_urdf(3))
    dp, _ = forward(model, poses(model, 3)).jacobians()
    stages = [model.index(f'stage{k}_joint.offset') for k in range(3)]
    src = dp[:, :, model.index('lift.offset')]
    assert np.abs(src).max() > 0.5
    assert np.allclose(src, sum(dp[:, :, i] for i in stages) / 3.0, atol=1e-12)


def test_a_simulated_column_session_calibrates_back():
    model, _ = point_model(column_urdf(2))
    truth = perturb(model, np.random.default_rng(7))
    sim = simulate_session(model, n_poses=60, seed=2, truth=truth)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    cal = res.calibrated
    q = poses(model, 40, seed=9)
    kind = measurement_of(cal)
    err = kind.predict(cal, q) - kind.predict(sim.truth, q)
    nominal = kind.predict(res.nominal, q) - kind.predict(sim.truth, q)
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < 0.1
    assert np.sqrt(np.mean(np.sum(nominal ** 2, axis=1))) > 1.0


@pytest.mark.parametrize('robot', list(ROBOTS))
@pytest.mark.parametrize('template', [True, False])
def test_the_export_keeps_the_mimic_tags_and_reproduces_the_fit(robot, template):
    make, measured = ROBOTS[robot]
    text = make()
    model, _ = point_model(text)
    cal = perturb(model, np.random.default_rng(11))      # every origin and offset moved
    cal = cal.with_values({'frame.x': 0.0, 'frame.y': 0.0, 'frame.z': 0.0,
                           'frame.roll': 0.0, 'frame.pitch': 0.0, 'frame.yaw': 0.0})
    out = export_urdf(cal, text if template else None, ball_frame=None)
    tags = mimic_tags(out)
    if template:
        assert tags == mimic_tags(text)
    else:
        assert {k: (s, m) for k, (s, m, _) in tags.items()} == {
            k: (s, m) for k, (s, m, _) in mimic_tags(text).items()}
    q = poses(model, 8, seed=4)
    tip, base = ('tool', 'base') if template else ('tool0', 'base_link')
    got = library_points(out, measured, q, tip=tip, base=base, ball=cal.tool)
    assert np.abs(got - forward(cal, q, jacobians=False).E).max() < 1e-6


def test_bad_mimics_in_a_model_file_are_refused():
    _, d = point_model(column_urdf(2))
    bad = [dict(j) for j in d['joints']]
    k = next(i for i, j in enumerate(bad) if 'mimic' in j)
    bad[k]['mimic'] = {'joint': 'nope', 'multiplier': 0.5}
    with pytest.raises(ModelError, match="mimics 'nope', which is not in joints"):
        model_from_dict(dict(d, joints=bad))
    bad[k]['mimic'] = {'joint': 'lift', 'multiplier': 0.0}
    with pytest.raises(ModelError, match='multiplier must not be zero'):
        model_from_dict(dict(d, joints=bad))
    lone = [j for j in d['joints'] if 'mimic' not in j]
    with pytest.raises(ModelError, match='off the chain but no joint mimics it'):
        model_from_dict(dict(d, joints=lone))


def test_a_simulated_column_is_noisy_in_its_own_unit():
    model, _ = point_model(column_urdf(2))
    sim = simulate_session(model, n_poses=5, seed=1)
    spread = [np.std(sim.q[a:b], axis=0) for a, b in sim.holds]
    col = model.joint_names.index('lift')
    # noise_mm (0.01 mm) in metres, not noise_deg (0.01 deg = 1.7e-4 rad) read as metres
    assert np.median([s[col] for s in spread]) < 2e-5
    assert np.median([s[1] for s in spread]) > 5e-5
