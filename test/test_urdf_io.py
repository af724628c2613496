"""
URDF in, calibrated URDF out.

Import against pytransform3d's URDF forward kinematics, export (template edited in
place, offsets folded in, ball frame), kinematic URDFs of dh/mdh models, and the
refusals of bad input.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from lxml import etree

from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.geometry import matrix_to_rpy_rad, rpy_rad_to_matrix
from rvcal_ros.model.urdf import export_urdf, model_from_urdf, parse_urdf
from rvcal_ros.errors import UrdfError

from conftest import PAPER, ROOT, SIX
from urdf_helpers import TOY_MOVING, joint_xml, library_fk_many, toy_urdf

UR5E = ROOT / 'config' / 'ur5e.urdf'
BALL = (15.0, -7.0, 60.0)


def toy_model(text=None, **kw):
    return model_from_urdf(text or toy_urdf(), 'base', 'tool0', BALL, (400, 100, 0), 350,
                           source='toy.urdf', **kw)


def _q(model, rng, n):
    lim = model.q_limits
    lo, hi = np.maximum(lim[:, 0], -3.0), np.minimum(lim[:, 1], 3.0)
    return rng.uniform(lo, hi, (n, model.n_joints))


# ===================================================================== import
def test_import_keeps_the_chain_and_ignores_branches():
    m = toy_model()
    assert [cj.name for cj in m.chain] == ['j1', 'mount', 'j2', 'slide', 'tilt', 'roll',
                                           'flange']
    assert m.joint_names == TOY_MOVING                   # no finger, no camera
    assert m.chain[1].type == 'fixed' and m.chain[3].type == 'prismatic'
    assert m.limits[0].tolist() == pytest.approx([-3 * 180 / math.pi, 3 * 180 / math.pi])
    assert m.limits[2].tolist() == pytest.approx([-50.0, 250.0])      # mm
    assert m.limits[4].tolist() == [-360.0, 360.0]                    # continuous
    assert m.get('j1.z') == pytest.approx(120.0) and m.get('j1.yaw') == pytest.approx(
        math.degrees(0.3))
    assert m.free_auto and 'bar_length' not in m.free and 'mount.roll' in m.free
    assert m.urdf == {'source': 'toy.urdf', 'base': 'base', 'tip': 'tool0'}


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_imported_fk_equals_the_urdf_library(seed):
    text = toy_urdf()
    m = toy_model(text)
    q = _q(m, np.random.default_rng(seed), 8)
    E = forward(m, q, jacobians=False).E / 1000.0
    ref = library_fk_many(text, 'base', 'tool0', TOY_MOVING, q, np.array(BALL) / 1000)
    assert np.abs(E - ref).max() < 1e-9                    # metres


def test_ur5e_import_equals_the_library_and_the_dh_model():
    text = UR5E.read_text()
    m = model_from_urdf(text, 'base_link', 'tool0', (30, 20, 10), (500, -200, 80), 400)
    q = _q(m, np.random.default_rng(3), 20)
    E = forward(m, q, jacobians=False).E
    ref = library_fk_many(text, 'base_link', 'tool0', m.joint_names, q,
                          np.array([30, 20, 10]) / 1000)
    assert np.abs(E / 1000 - ref).max() < 1e-9
    # the public UR5e DH parameters (config/ur_like_6axis.yaml), base turned 180 deg
    dh = load_model(SIX).with_values({'tool.x': 30, 'tool.y': 20, 'tool.z': 10})
    Edh = forward(dh, q, jacobians=False).E * [-1, -1, 1]
    assert np.abs(E - Edh).max() < 1e-9


def test_config_ur5e_model_is_what_import_writes():
    m = load_model(ROOT / 'config' / 'ur5e.yaml')
    fresh = model_from_urdf(UR5E.read_bytes(), 'base_link', 'tool0', (0, 0, 120),
                            (500, -200, 80), 400)
    assert m.layout.names == fresh.layout.names
    assert np.array_equal(m.vector, fresh.vector)
    assert m.urdf['source'] == str(UR5E)                   # relative to the model file
    assert len(m.free) == 66 and m.free_auto


# ===================================================================== export
def _canon(tree_or_text) -> bytes:
    root = (etree.fromstring(tree_or_text.encode()) if isinstance(tree_or_text, str)
            else tree_or_text)
    return etree.tostring(root, method='c14n')


def _strip_ball_frame(text: str, frame: str = 'rvcal_ball'):
    root = etree.fromstring(text.encode())
    for el in list(root):
        if (isinstance(el.tag, str) and el.get('name') in (frame, f'{frame}_joint')) or (
                isinstance(el, etree._Comment) and 'rvcal export' in el.text):
            prev = el.getprevious()
            if prev is not None:
                prev.tail = el.tail
            root.remove(el)
    return root


def test_round_trip_without_calibration_is_the_template():
    text = UR5E.read_text()
    m = load_model(ROOT / 'config' / 'ur5e.yaml')
    out = export_urdf(m, text, ball_frame=None)
    assert out == text                                   # nothing to change: unchanged
    out = export_urdf(m, text)
    assert _canon(_strip_ball_frame(out)) == _canon(text)
    q = _q(m, np.random.default_rng(5), 10)
    ref = library_fk_many(out, 'base_link', 'rvcal_ball', m.joint_names, q)
    assert np.abs(forward(m, q, jacobians=False).E / 1000 - ref).max() < 1e-9


def test_offsets_fold_into_the_origins():
    rng = np.random.default_rng(11)
    m = toy_model()
    changes = {'j1.theta_offset': 0.7, 'j2.theta_offset': -1.3, 'slide.offset': 2.5,
               'tilt.theta_offset': 0.4, 'roll.theta_offset': 12.0, 'mount.x': 0.2,
               'j2.pitch': 0.05, 'tool.z': 61.0}
    cal = m.with_values({k: m.get(k) + v for k, v in changes.items()})
    out = export_urdf(cal, toy_urdf())
    q = _q(cal, rng, 10)
    ref = library_fk_many(out, 'base', 'rvcal_ball', TOY_MOVING, q)
    assert np.abs(forward(cal, q, jacobians=False).E / 1000 - ref).max() < 1e-9
    # the file takes raw readings: re-importing it gives zero offsets and the same FK
    again = model_from_urdf(out, 'base', 'rvcal_ball', (0, 0, 0), (400, 100, 0), 350)
    assert all(again.get(f'{j}.{f}') == 0.0 for j, f in
               [('j1', 'theta_offset'), ('slide', 'offset')])
    Ea = forward(again, q, jacobians=False).E
    assert np.abs(Ea - forward(cal, q, jacobians=False).E).max() < 1e-6


def _diff(template: str, out: str):
    """(joints whose origin changed, other differences) between two URDF trees."""
    a, b = etree.fromstring(template.encode()), _strip_ball_frame(out)
    changed, other = set(), []
    ea, eb = list(a.iter()), list(b.iter())
    if len(ea) != len(eb):
        return changed, [f'{len(ea)} elements against {len(eb)}']
    for x, y in zip(ea, eb):
        if x.tag != y.tag or (x.text or '').strip() != (y.text or '').strip():
            other.append(f'{x.tag} text')
        elif dict(x.attrib) != dict(y.attrib):
            parent = x.getparent()
            if (x.tag == 'origin' and parent is not None and parent.tag == 'joint'
                    and set(x.attrib) == set(y.attrib) == {'xyz', 'rpy'}):
                changed.add(parent.get('name'))
            else:
                other.append(f'{x.tag} attributes')
    return changed, other


def test_calibrated_export_changes_only_chain_origins():
    text = UR5E.read_text()
    m = load_model(ROOT / 'config' / 'ur5e.yaml')
    rng = np.random.default_rng(2)
    cal = m.with_vector(m.vector + np.where([p.group == 'joint' for p in m.layout],
                                            rng.normal(0, 0.2, len(m.vector)), 0.0))
    out = export_urdf(cal, text, ball_frame='ball')
    changed, other = _diff(text, _rename(out, 'ball'))
    assert not other
    assert changed == {cj.name for cj in m.chain}
    root = etree.fromstring(out.encode())
    (bj,) = [j for j in root.findall('joint') if j.get('name') == 'ball_joint']
    assert bj.find('parent').get('link') == 'tool0' and bj.get('type') == 'fixed'
    assert bj.find('origin').get('xyz') == '0 0 0.12'
    assert out.count('<ros2_control') == 1 and 'libgz_ros2_control' in out
    assert 'xmlns:xacro="http://wiki.ros.org/xacro"' in out
    q = _q(cal, rng, 10)
    ref = library_fk_many(out, 'base_link', 'ball', cal.joint_names, q)
    assert np.abs(forward(cal, q, jacobians=False).E / 1000 - ref).max() < 1e-9


def _rename(out: str, frame: str) -> str:
    return out.replace(f'"{frame}_joint"', '"rvcal_ball_joint"').replace(
        f'"{frame}"', '"rvcal_ball"')


def test_export_into_an_earlier_export_moves_its_ball_frame():
    text = UR5E.read_text()
    m = load_model(ROOT / 'config' / 'ur5e.yaml')
    first = export_urdf(m.with_values({'tool.z': 100.0}), text)
    second = export_urdf(m, first)
    assert second.count('name="rvcal_ball"') == 1
    assert _canon(second) == _canon(export_urdf(m, text))


@pytest.mark.parametrize('path', [PAPER, SIX])
def test_dh_models_export_a_kinematic_urdf(path):
    m = load_model(path)
    rng = np.random.default_rng(4)
    # calibrated-looking values: offsets, twists, Hayati beta all non-zero
    cal = m.with_vector(m.vector + rng.normal(0, 0.3, len(m.vector)))
    out = export_urdf(cal)
    q = _q(cal, rng, 12)
    ref = library_fk_many(out, 'base_link', 'rvcal_ball', cal.joint_names, q)
    assert np.abs(forward(cal, q, jacobians=False).E / 1000 - ref).max() < 1e-9
    doc = parse_urdf(out, 'kinematic')
    assert [j for j in doc.joints if doc.joints[j].type != 'fixed'] == cal.joint_names


@settings(max_examples=200, deadline=None)
@given(r=st.floats(-math.pi, math.pi), y=st.floats(-math.pi, math.pi),
       p=st.one_of(st.floats(-math.pi / 2, math.pi / 2),
                   st.sampled_from([math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9,
                                    -math.pi / 2 + 1e-7])))
def test_rpy_round_trip_also_at_the_lock(r, p, y):
    R = rpy_rad_to_matrix(r, p, y)
    assert np.abs(rpy_rad_to_matrix(*matrix_to_rpy_rad(R)) - R).max() < 1e-12


# ===================================================================== bad input (core)
@pytest.mark.parametrize('text, base, tip, words', [
    ('<robot name="x">\n<link name="a"/>\n<joint name=">\n</robot>', 'a', 'b',
     ['not XML', 'line 4']),
    (toy_urdf(), 'bas', 'tool0', ["base link 'bas' does not exist", 'base']),
    (toy_urdf(), 'base', 'tool', ["tip link 'tool' does not exist", 'tool0']),
    (toy_urdf(), 'l3', 'l1', ["tip 'l1' is not below base 'l3'"]),
    (toy_urdf(), 'camera_link', 'tool0', ['is not below base']),
    (toy_urdf(j2=joint_xml('j2', 'floating', 'l1b', 'l2')), 'base', 'tool0',
     ["'j2'", 'floating: unsupported']),
    (toy_urdf(j2=joint_xml('j2', 'planar', 'l1b', 'l2', axis=(0, 0, 1))), 'base', 'tool0',
     ['planar: unsupported']),
    (toy_urdf(tilt=joint_xml('tilt', 'revolute', 'l3', 'l4', axis=(0, 0, 1),
                             extra='<mimic joint="nope"/>')), 'base', 'tool0',
     ["'tilt'", "mimics 'nope', which does not exist"]),
    (toy_urdf(tilt=joint_xml('tilt', 'revolute', 'l3', 'l4', axis=(0, 0, 0))), 'base',
     'tool0', ["'tilt' has a zero axis"]),
])
def test_bad_urdfs_are_refused_in_one_line(text, base, tip, words):
    with pytest.raises(UrdfError) as e:
        model_from_urdf(text, base, tip, (0, 0, 0), (1, 0, 0), 100, source='r.urdf')
    msg = str(e.value)
    assert '\n' not in msg and all(w in msg for w in words), msg


def test_a_template_whose_chain_differs_is_refused():
    m = toy_model()
    other = toy_urdf(tilt=joint_xml('tilt', 'revolute', 'l3', 'l4', axis=(0, 1, 0)))
    with pytest.raises(UrdfError, match="'tilt' has axis 0 1 0 in the template"):
        export_urdf(m, other)
    renamed = toy_urdf().replace('"roll"', '"wrist"')
    with pytest.raises(UrdfError, match="no joint 'roll'"):
        export_urdf(m, renamed)
    with pytest.raises(UrdfError, match='is dh'):
        export_urdf(load_model(SIX), UR5E.read_text())
    with pytest.raises(UrdfError, match="no joint 'J1'"):
        export_urdf(load_model(PAPER), UR5E.read_text())


def test_calibrated_urdf_from_a_published_result(tmp_path):
    """
    What the calibrator node will publish on /rvcal/robot_description.

    The URDF of a result file's dict, the template given as text (from
    /robot_description).
    """
    import yaml

    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.output.result import calibrated_urdf
    from rvcal_ros.planning.reachable import sample_reachable
    from rvcal_ros.output.result import result_yaml
    from rvcal_ros.simulate import perturb
    text = UR5E.read_text()
    m = model_from_urdf(text, 'base_link', 'tool0', (0, 0, 120), (500, -200, 80), 400,
                        source='topic:/robot_description')
    rng = np.random.default_rng(6)
    truth = perturb(m, rng)
    q = sample_reachable(truth, 60, rng)
    res = calibrate(m, q)
    published = yaml.safe_load(result_yaml(res))
    E = forward(res.calibrated, q, jacobians=False).E / 1000
    for out in (calibrated_urdf(published, text), calibrated_urdf(res, text.encode())):
        ref = library_fk_many(out, 'base_link', 'rvcal_ball', m.joint_names, q)
        assert np.abs(E - ref).max() < 1e-9
    with pytest.raises(UrdfError, match='give the template'):
        calibrated_urdf(published)


def test_a_joint_without_origin_gets_one():
    text = toy_urdf().replace('    <origin xyz="0.04 0.0 0.0" rpy="0 -0.5 0"/>\n', '')
    m = toy_model(text)
    assert m.get('j2.x') == 0.0 and m.get('j2.pitch') == 0.0
    cal = m.with_values({'j2.x': 1.5, 'j2.theta_offset': 0.3})
    out = export_urdf(cal, text, ball_frame=None)
    j2 = next(j for j in etree.fromstring(out.encode()).findall('joint')
              if j.get('name') == 'j2')
    assert j2.find('origin') is not None and '    <origin xyz="0.0015 0 0"' in out
    q = _q(cal, np.random.default_rng(1), 6)
    ref = library_fk_many(out, 'base', 'tool0', TOY_MOVING, q, np.array(BALL) / 1000)
    assert np.abs(forward(cal, q, jacobians=False).E / 1000 - ref).max() < 1e-9


def test_an_out_file_in_a_missing_folder_is_named_as_asked(tmp_path, capsys):
    """`rvcal import --out nodir/x.yaml`: the error names nodir/x.yaml, not a temp file."""
    from rvcal_ros.cli import main
    out = tmp_path / 'nodir' / 'ur.yaml'
    rc = main(['import', str(ROOT / 'config' / 'ur5e.urdf'), '--base', 'base_link', '--tip',
               'tool0', '--ball', '0,0,120', '--pivot', '500,-200,80', '--bar', '400',
               '--out', str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip() == (f'rvcal import: error: --out {out}: no folder '
                                       f'{out.parent} to write it in (nothing computed)')
    assert not out.parent.exists()
