"""
One unit rule for joint values: deg for a revolute joint, mm for a prismatic one.

On a chain with a prismatic joint (``slide``, limits -50..250 mm, q in metres), everywhere
a joint value is shown or compared: coverage, uncovered ranges, pose files in and out,
the still-window test and its refusal text, extraction and its hint, the calibrator's
status values and text, capture events, the degenerate-pose-set refusal.
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.estimation.calibrate import CalibrationError, calibrate
from rvcal_ros.model import ModelError
from rvcal_ros.output.status import next_target_entry, status_text, status_values
from rvcal_ros.planning import plan, posefiles
from rvcal_ros.poses.extract import StillExtractor, StillnessProbe, StillParams, extract_poses
from rvcal_ros.poses.window import WindowRefusal, judge_window

from plan_helpers import read_pose_set, read_setup_poses
from test_urdf_kinematics import urdf_model

SLIDE = 2            # the prismatic joint's column


@pytest.fixture(scope='module')
def toy():
    m = urdf_model()
    assert m.joint_units == ['deg', 'deg', 'mm', 'deg', 'deg']
    return m


def _poses(model, n=100, slide=(-0.05, 0.25)):
    q = np.tile(np.radians([10.0, -20.0, 0.0, 30.0, 5.0]), (n, 1))
    q[:, SLIDE] = np.linspace(*slide, n)
    return q


def test_the_model_converts_by_kind(toy):
    q = np.array([np.radians(30.0), 0.0, 0.1234, 0.0, np.radians(-90.0)])
    assert toy.q_file(q) == pytest.approx([30.0, 0.0, 123.4, 0.0, -90.0])
    assert toy.q_from_file(toy.q_file(q)) == pytest.approx(q)
    assert toy.joint_tolerance(0.1, 0.05).tolist() == [0.1, 0.1, 0.05, 0.1, 0.1]
    by = toy.positions_by_unit(q)
    assert by['positions_mm'] == {'slide': 123.4}
    assert by['positions_deg']['base_yaw'] == 30.0 and 'slide' not in by['positions_deg']
    text = toy.joints_text(q)
    assert 'slide=123.400mm' in text and 'base_yaw=30.000deg' in text


def test_a_prismatic_joint_swept_over_its_range_is_covered(toy):
    cov = plan.coverage(toy, _poses(toy))
    assert cov.units[SLIDE] == 'mm'
    assert cov.low[SLIDE] == pytest.approx(-50.0) and cov.high[SLIDE] == pytest.approx(250.0)
    assert cov.fraction[SLIDE] == pytest.approx(1.0)          # was 0.0057 (metres as rad)
    d = cov.to_dict()
    assert d['slide'] == {'min_mm': -50.0, 'max_mm': 250.0, 'fraction': 1.0}
    assert set(d['base_yaw']) == {'min_deg', 'max_deg', 'fraction'}
    half = plan.coverage(toy, _poses(toy, slide=(0.0, 0.15)))
    assert half.fraction[SLIDE] == pytest.approx(0.5)


def test_uncovered_ranges_of_a_prismatic_joint_are_in_mm(toy):
    captured = _poses(toy, 20, slide=(0.0, 0.05))
    reachable = _poses(toy, 300)
    gaps = plan.uncovered_ranges(toy, captured, reachable)[SLIDE]
    assert gaps, gaps
    lo, hi = min(a for a, _ in gaps), max(b for _, b in gaps)
    assert lo == pytest.approx(-50.0) and hi == pytest.approx(250.0)
    assert not any(a < 25.0 < b for a, b in gaps)             # 0..50 mm was captured


def test_pose_files_carry_mm_for_a_prismatic_joint(toy, tmp_path):
    q = _poses(toy, 3, slide=(0.0, 0.2))
    path = tmp_path / 'poses.yaml'
    posefiles.write_pose_set(path, toy, q)
    rows = yaml.safe_load(path.read_text())
    assert [r['slide'] for r in rows] == pytest.approx([0.0, 100.0, 200.0])
    assert rows[0]['base_yaw'] == pytest.approx(10.0)
    assert read_pose_set(path, toy) == pytest.approx(q)
    posefiles.write_setup_poses(tmp_path / 'setups.yaml', toy, {'A': q})
    assert yaml.safe_load((tmp_path / 'setups.yaml').read_text())['A'][2]['slide'] == \
        pytest.approx(200.0)
    assert read_setup_poses(tmp_path / 'setups.yaml', toy)['A'] == pytest.approx(q)


def test_a_workspace_is_checked_against_the_limits_in_mm(toy, tmp_path):
    ok = {'base_yaw': 0.0, 'shoulder': 10.0, 'slide': 240.0, 'tilt': 0.0, 'roll': 0.0}
    path = tmp_path / 'ws.yaml'
    path.write_text(yaml.safe_dump([ok, {**ok, 'slide': -40.0}]))
    assert posefiles.read_workspace(path, toy)[:, SLIDE] == pytest.approx([0.24, -0.04])
    path.write_text(yaml.safe_dump([ok, {**ok, 'slide': 300.0}]))
    with pytest.raises(ModelError, match=r'pose 1 slide = 300 mm is outside its limits '
                                         r'\[-50, 250\]'):
        posefiles.read_workspace(path, toy)
    path.write_text(yaml.safe_dump([ok, {**ok, 'slide': 'far'}]))
    with pytest.raises(ModelError, match=r'slide must be a number \(mm\)'):
        posefiles.read_workspace(path, toy)


def _stream(model, seconds=1.0, hz=200.0, move=None):
    t = (np.arange(int(seconds * hz)) / hz * 1e9).astype(np.int64)
    q = np.tile(_poses(model, 1, slide=(0.1, 0.1))[0], (len(t), 1))
    if move is not None:
        col, span = move
        q[:, col] += np.linspace(0.0, span, len(t))
    return t, t.copy(), np.zeros(len(t), dtype=bool), q


def _judge(model, stream, deg=0.1, mm=0.1):
    t, r, zero, q = stream
    return judge_window(t, r, q, zero, 500_000_000, model.joint_tolerance(deg, mm),
                        model.joint_names, '/joint_states', model.joint_units,
                        model.q_to_file)


def test_the_still_window_judges_a_prismatic_joint_in_mm(toy):
    w = _judge(toy, _stream(toy))
    assert w.mean[SLIDE] == pytest.approx(0.1)
    # 1 mm over the last second: 0.5 mm in the window; as radians it was 0.029 "deg"
    with pytest.raises(WindowRefusal, match=r'^slide moved 0\.50 mm in the last 0\.5 s '
                                            r'\(tolerance 0\.1 mm\)$'):
        _judge(toy, _stream(toy, move=(SLIDE, 0.001)))
    assert _judge(toy, _stream(toy, move=(SLIDE, 0.001)), mm=1.0).samples > 90
    with pytest.raises(WindowRefusal, match=r'^tilt moved 0\.20 deg .*\(tolerance 0\.1 deg\)'):
        _judge(toy, _stream(toy, move=(3, np.radians(0.4))))


def _vibrating_slide(model, amplitude_m, seconds=6.0, hz=100.0):
    t = np.arange(int(seconds * hz)) / hz
    q = np.tile(_poses(model, 1, slide=(0.1, 0.1))[0], (len(t), 1))
    q[:, SLIDE] += amplitude_m * np.sin(2 * np.pi * 5.0 * t)
    return t, q


def test_extraction_holds_a_prismatic_joint_to_its_mm_tolerance(toy):
    t, q = _vibrating_slide(toy, 0.0005)             # 1 mm peak to peak (0.057 "deg")
    strict = StillParams()                           # 0.1 deg, 0.1 mm
    assert len(extract_poses(t, q, strict, toy.prismatic).q) == 0
    loose = StillParams(tolerance_mm=1.5)
    got = extract_poses(t, q, loose, toy.prismatic)
    assert len(got.q) == 1 and got.q[0, SLIDE] == pytest.approx(0.1, abs=1e-4)
    ex = StillExtractor(strict, toy.n_joints, prismatic=toy.prismatic)
    ex.feed(t, q)
    assert len(ex.finish().q) == 0
    # a revolute joint's tolerance is not the prismatic one's
    assert len(extract_poses(t, q, StillParams(tolerance_deg=5.0), toy.prismatic).q) == 0


def test_the_stillness_hint_speaks_of_mm(toy):
    t, q = _vibrating_slide(toy, 0.0005)
    probe = StillnessProbe(StillParams(), toy.joint_names, toy.prismatic)
    probe.feed(t, q)
    hint = probe.hint()
    assert 'within 0.1 deg (0.1 mm prismatic)' in hint, hint
    moved = float(hint.split('the stillest moved ')[1].split()[0])
    assert 0.9 < moved <= 1.0 and 'mm (slide the most)' in hint, hint
    assert '--still-tolerance-mm' in hint, hint


def test_the_calibrator_status_shows_a_prismatic_joint_in_mm(toy):
    q = _poses(toy, 10, slide=(0.0, 0.2))
    values = status_values(toy, q, [], {}, 30)
    assert values['ranges']['slide'] == pytest.approx((0.0, 200.0))
    assert values['ranges']['base_yaw'] == pytest.approx((10.0, 10.0))
    values['next_target'] = list(toy.q_file(q[5]))
    values['uncovered'] = [[], [], [[150.0, 250.0]], [], []]
    said = status_text(toy, values, [], {})          # ROS-free: the output layer
    assert not said.ready and said.message.startswith('collecting: 10 poses')
    kv = dict(said.values)
    assert kv['range_mm.slide'] == '0.00 .. 200.00' and 'range_deg.slide' not in kv
    assert kv['range_deg.base_yaw'] == '10.00 .. 10.00'
    assert kv['uncovered_mm.slide'] == '150.0 .. 250.0'
    assert 'slide=111.1mm' in kv['next_target'] and 'base_yaw=10.0deg' in kv['next_target']
    key, _ = next_target_entry(urdf_model(joints=[j for j in _revolute_chain()]),
                               [0.0] * 4)
    assert key == 'next_target_deg'


def _revolute_chain():
    from test_urdf_kinematics import CHAIN
    return [j for j in CHAIN if j['type'] != 'prismatic']


def test_the_degenerate_refusal_gives_the_slide_spread_in_mm(toy):
    q = _poses(toy, 60, slide=(0.0, 0.12))             # only the slide moves
    with pytest.raises(CalibrationError, match=r'degenerate pose set.*base_yaw 0\.0 deg, '
                                               r'shoulder 0\.0 deg, slide 120\.0 mm'):
        calibrate(toy, q)
