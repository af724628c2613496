"""
free: auto at URDF scale: what a distance can see of a 6-axis URDF chain.

What is held (uncertainty first, then fixed origins, origins, offsets, tool, pivot
last), the null directions in words, and that they are null.
"""
import numpy as np
import pytest

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.estimation.identifiability import analyse
from rvcal_ros.estimation.residual import project_to_loop, residual
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.urdf import model_dict_from_urdf, parse_urdf
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.simulate import perturb

from conftest import ROOT

UR5E = ROOT / 'config' / 'ur5e.urdf'
MOVING = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
          'wrist_2_joint', 'wrist_3_joint']


def ur_chain(base='base_link_inertia', tip='wrist_3_link', ball=(40, 0, 60), **extra):
    d = model_dict_from_urdf(parse_urdf(UR5E.read_text(), 'ur5e.urdf'), base, tip, ball,
                             (500, -200, 80), 400)
    d.update(extra)
    return model_from_dict(d, 'ur.yaml')


@pytest.fixture(scope='module')
def ur48():
    m = ur_chain()
    q = project_to_loop(m, sample_reachable(m, 100, np.random.default_rng(1)))
    return m, q, analyse(m, q)


def test_a_six_axis_chain_frees_48_and_a_distance_sees_half(ur48):
    m, q, a = ur48
    assert len(a.free) == 48 and m.free_auto
    assert 20 <= a.rank <= 26 and len(a.held) == 48 - a.rank
    assert np.isfinite(a.condition_number) and a.condition_number < 1e5
    est = set(a.estimated)
    # what a calibration is for: the encoder zeros it can see, the ball and the pivot
    assert {f'{j}.theta_offset' for j in MOVING[1:5]} <= est
    assert {'tool.x', 'tool.y', 'tool.z', 'pivot.x', 'pivot.y', 'pivot.z'} <= est
    # what it cannot: joint 1's zero against the pivot azimuth, the base height
    assert {'shoulder_pan_joint.theta_offset', 'shoulder_pan_joint.z'} <= set(a.held)


def test_null_directions_are_named_and_null(ur48):
    m, q, a = ur48
    labels = ' / '.join(a.labels)
    for words in ('rotation about shoulder_pan_joint axis (offset against pivot azimuth)',
                  'shift along shoulder_pan_joint axis (base height against pivot height)',
                  'shoulder_lift_joint: offset and origin rotations about one axis',
                  'origin shift along its own axis against',
                  'the ball centre turned about wrist_3_joint axis'):
        assert words in labels, labels
    assert 'not separable by distance data' not in labels
    r0 = residual(m, q, jacobians=False).r
    for d in a.null_directions:
        v = m.vector.copy()
        for k, c in d.items():
            v[m.index(k)] += 1e-4 * c
        assert np.abs(residual(m, q, v, jacobians=False).r - r0).max() < 1e-6


def test_fixed_joint_origins_are_held_before_anything_moving():
    m = ur_chain(base='base_link', tip='tool0', ball=(0, 0, 120))
    q = sample_reachable(m, 100, np.random.default_rng(2))
    a = analyse(m, q)
    fixed = {cj.name for cj in m.chain if not cj.moves}
    assert len(fixed) == 3 and len(a.free) == 66 and a.rank == 22
    assert not [n for n in a.estimated if n.split('.')[0] in fixed]
    # the ball on the flange axis: wrist 3's zero is invisible
    assert 'wrist_3_joint.theta_offset' in a.held
    assert any('axis through E' in lab for lab in a.labels)


def test_uncertainty_comes_first():
    m = ur_chain(uncertainty={'pivot.z': 0.001, 'bar_length': 0.01})
    m.free = m.free + ['bar_length']
    q = sample_reachable(m, 100, np.random.default_rng(3))
    a = analyse(m, q)
    assert a.held[:2] == ['pivot.z', 'bar_length']
    assert 'pivot.z' not in a.estimated and 'pivot.x' in a.estimated
    assert any('uniform scale' in lab for lab in a.labels)


def test_calibration_at_urdf_scale_recovers_distances():
    m = ur_chain()
    rng = np.random.default_rng(8)
    truth = perturb(m, rng)
    held_moved = [n for n in m.free if truth.get(n) != m.get(n)]
    assert len(held_moved) > 40                       # a urdf truth errs everywhere
    q = sample_reachable(truth, 100, rng)
    q = q + rng.normal(0, np.radians(0.01), q.shape)
    res = calibrate(m, q)
    assert res.ident.rank == 24 and res.rms_after < 0.1 < res.rms_before


def test_a_prismatic_offset_against_its_origin_shift():
    from urdf_helpers import toy_urdf
    from rvcal_ros.model.urdf import model_from_urdf
    m = model_from_urdf(toy_urdf(), 'base', 'tool0', (15, -7, 60), (400, 100, 0), 350)
    a = analyse(m, sample_reachable(m, 120, np.random.default_rng(0)))
    assert 'slide.offset' in a.estimated and 'slide.x' in a.held
    assert 'slide: offset and origin shift along its axis' in a.labels
