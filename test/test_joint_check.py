"""
One JointState validator (rvcal_ros.joint_check) for the readers, recorder and calibrator.

The same message gets the same reason from each: the session reader of /rvcal/poses,
the joint-state stream reader, the recorder's layout test and the calibrator.
"""
import numpy as np
import pytest

from rvcal_ros import bag
from rvcal_ros.bag.cdr import encode_joint_state, encode_string
from rvcal_ros.joint_check import REASONS, check_names, check_values, joint_values

JOINTS = ['J1', 'J2', 'J3']
NAN = float('nan')
# (names, positions, kind, joints named in the reason)
CASES = [
    (['J1', 'J2', 'J3'], [0.1, 0.2, 0.3], None, ()),
    (['x', 'J3', 'J2', 'J1'], [NAN, 0.3, 0.2, 0.1], None, ()),       # a NaN the model ignores
    (['J1', 'J2', 'J3'], [0.1, 0.2], 'length_mismatch', ()),
    (['J1', 'J2', 'J3', 'J2'], [0.1, 0.2, 0.3, 0.4], 'duplicate_joint', ('J2',)),
    (['gripper'], [0.01], 'unknown_names_only', ('J1', 'J2', 'J3')),
    (['J1', 'J3'], [0.1, 0.3], 'missing_joint', ('J2',)),
    (['J1', 'J2', 'J3'], [0.1, float('inf'), NAN], 'nan_or_inf', ('J2', 'J3')),
]


def test_the_reasons_and_their_words():
    assert set(REASONS) == {c[2] for c in CASES if c[2]} | {'undecodable'}
    for names, pos, kind, joints in CASES:
        q, check = joint_values(names, pos, JOINTS)
        assert check.kind == kind and check.joints == joints, (names, check)
        assert (q is None) == (kind is not None)
        if kind is None:
            assert q.tolist() == [0.1, 0.2, 0.3]
        else:
            assert check.reason == ' '.join((kind, *joints)) and check.why
    assert check_names(['J1', 'J2', 'J3'], JOINTS).columns == (0, 1, 2)
    assert check_values(np.array([1.0, NAN, 2.0]), JOINTS).why == 'non-finite position of J2'


def _session(tmp_path):
    path = tmp_path / 's.mcap'
    with bag.SessionWriter(path) as w:
        w.add_topic('/rvcal/poses', bag.JOINT_STATE, 'reliable_transient_local')
        w.add_topic('/rvcal/events', bag.STRING, 'reliable_transient_local')
        w.add_topic('/joint_states', bag.JOINT_STATE)
        for i, (names, pos, _, _) in enumerate(CASES):
            t = 1_000 + i
            data = encode_joint_state(t, names, pos)
            w.write('/rvcal/poses', data, t)
            w.write('/joint_states', data, t)
            w.write('/rvcal/events', encode_string(
                f'{{"event": "capture", "session": "s", "index": {i}, "stamp_ns": {t}}}'), t)
    return path


def test_readers_recorder_and_calibrator_agree(tmp_path):
    pytest.importorskip('rclpy')
    from rvcal_ros.nodes.calibrator import pose_from_message
    from rvcal_ros.bag.joint_states import learn_layout
    from rvcal_ros.poses.capture import MALFORMED_KINDS
    path = _session(tmp_path)
    captured = bag.read_captured_poses(path, joints=JOINTS)
    skipped = dict(captured.skipped)
    stream = bag.read_joint_states(path, topic='/joint_states', joints=JOINTS)
    assert set(MALFORMED_KINDS) == set(REASONS) and set(stream.skipped) == set(REASONS)
    counts = dict.fromkeys(REASONS, 0)
    for i, (names, pos, kind, joints) in enumerate(CASES):
        reason = ' '.join((kind, *joints)) if kind else ''
        assert pose_from_message(names, pos, JOINTS)[1] == reason
        assert skipped.get(i, '') == reason, (i, skipped)
        lay = learn_layout(encode_joint_state(1, names, pos), JOINTS)
        if lay.kind is None and kind is not None:             # names fine: the values
            q = np.asarray(pos)[lay.index]
            assert check_values(q, JOINTS).kind == kind
        else:
            assert lay.kind == kind
        if kind:
            counts[kind] += 1
    assert stream.skipped == counts
    assert len(stream.t) == sum(k is None for *_, k, _ in CASES)
