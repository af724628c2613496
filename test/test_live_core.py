"""
The live calibrator's ROS-free core, without DDS.

The pose book (:class:`rvcal_ros.poses.live_book.LiveBook`), the call queue and its
answer-sharing rule, the split into fit and verify poses, the refusals before a
calibration and the status text (:mod:`rvcal_ros.pipeline`, :mod:`rvcal_ros.output.status`).
"""
import threading

import numpy as np
import pytest

from rvcal_ros.bag.book import NOT_RECEIVED
from rvcal_ros.errors import CalibrationError, ParameterError
from rvcal_ros.model import load_model
from rvcal_ros.output.status import calibrator_status, status_values
from rvcal_ros.pipeline import CallQueue, check_live_poses, live_parts, live_setups_of, \
    setup_of
from rvcal_ros.poses.live_book import LiveBook, snapshot_key
from rvcal_ros.poses.live_params import check_min_poses, check_target_accuracy, \
    check_target_names, check_urdf_inputs, resolve_targets

from ros_helpers import MODEL


@pytest.fixture(scope='module')
def model():
    return load_model(MODEL)


def _capture(live, session, index, stamp, q, role=None, got=None, frame=''):
    event = {'event': 'capture', 'session': session, 'index': index, 'stamp_ns': stamp,
             'time_ns': stamp}
    if role:
        event['role'] = role
    live.add_pose(q, stamp, '', frame, got)
    live.add_event(event)


def test_book_lists_the_session_its_setups_roles_and_counts():
    live = LiveBook(2)
    live.add_event({'event': 'session_start', 'session': 'S', 'time_ns': 1})
    _capture(live, 'S', 0, 10, np.array([0.1, 0.2]), frame='a')
    _capture(live, 'S', 1, 11, np.array([0.3, 0.4]), role='verify', frame='b')
    live.add_pose(None, 12, 'missing_joint J2', 'a')
    poses, q, frames, counts = live.current_counted()
    assert poses.session == 'S' and q.shape == (2, 2) and frames == ['a', 'b']
    assert dict(counts) == {'pose_messages': 3, 'event_messages': 3,
                            'bad_pose_messages': 1}
    stamps, got, roles = live.received(poses)
    assert stamps == [10, 11] and len(got) == 2 and roles == {10: 'calibrate', 11: 'verify'}
    assert snapshot_key(poses, frames, 0.1) == snapshot_key(*live.current()[::2], 0.1)
    assert snapshot_key(poses, frames, 0.1) != snapshot_key(poses, frames, 0.2)


def test_book_awaits_a_capture_without_its_pose_and_a_recent_pose_without_its_event():
    live = LiveBook(1)
    live.add_event({'event': 'session_start', 'session': 'S', 'time_ns': 1})
    live.add_event({'event': 'capture', 'session': 'S', 'index': 0, 'stamp_ns': 5,
                    'time_ns': 5})
    poses = live.current()[0]
    assert poses.skipped == [(0, NOT_RECEIVED)] and live.awaiting(poses, 0.0)
    live.add_pose(np.array([0.5]), 5, '', '', got=100.0)
    assert not live.awaiting(live.current()[0], 0.0)
    live.add_pose(np.array([0.6]), 6, '', '', got=200.0)     # its event not here yet
    poses = live.current()[0]
    assert live.awaiting(poses, 150.0)          # got after since: waited for
    assert not live.awaiting(poses, 250.0)      # that old: a publisher without events


def test_call_queue_shares_the_answer_only_with_calls_that_came_during_it():
    calls = CallQueue()
    calls.put('f1')
    batch, closed = calls.take()
    assert batch == [(1, 'f1')] and not closed

    def calibrate():
        calls.put('f2')                         # came while it ran
        return True, 'done'
    assert calls.run('k', calibrate) == (True, 'done')
    calls.put('f3')                             # came after it: not shared
    batch, _ = calls.take()
    during, answer, rest = calls.shared(batch, 'k')
    assert during == [(2, 'f2')] and rest == [(3, 'f3')]
    assert answer == (True, 'done' + CallQueue.SHARED)
    assert calls.shared(batch, 'other') == ([], None, batch)   # the poses changed


def test_call_queue_close_wakes_the_thread():
    calls, out = CallQueue(), []
    t = threading.Thread(target=lambda: out.append(calls.take()))
    t.start()
    calls.close()
    t.join(10)
    assert out == [([], True)]


def test_live_parts_split_fit_and_verify_and_skip_two_measurements():
    q = np.arange(8.0).reshape(4, 2)
    part = live_parts(q, ['a', 'b', 'a', 'b'], [0, 2, 3, 5], [(1, 'no_setup')],
                      [10, 11, 12, 13], {11: 'verify', 12: 'calibrate'},
                      np.arange(4.0).reshape(4, 1), twice=[3])
    assert part['q'].tolist() == [[0, 1], [4, 5]] and part['positions'] == [0, 3]
    assert part['frames'] == ['a', 'a'] and part['values'].tolist() == [[0], [2]]
    assert part['skipped'] == [(1, 'no_setup'), (5, 'two_measurements (for stamp 13)')]
    v = part['verify']
    assert v.q.tolist() == [[2, 3]] and v.indices == [2] and v.values.tolist() == [[1]]
    none = live_parts(q[:1], ['a'], [0], [], [10], {}, None)
    assert none['verify'] is None and none['values'] is None


def test_check_live_poses_refusals():
    live = LiveBook(1)
    live.add_event({'event': 'session_start', 'session': 'S', 'time_ns': 1})
    live.add_event({'event': 'capture', 'session': 'S', 'index': 0, 'stamp_ns': 5,
                    'time_ns': 5})
    with pytest.raises(CalibrationError, match=r'^the message of pose 0 has not arrived '
                                               r'in 3 s'):
        check_live_poses(live.current()[0], 0, 3.0, lambda: '')
    empty = LiveBook(1)
    with pytest.raises(CalibrationError) as e:
        check_live_poses(empty.current()[0], 0, 3.0, lambda: 'no publisher on poses')
    assert str(e.value) == ('no poses to calibrate from (none captured; no publisher on '
                            'poses)')
    check_live_poses(_one_pose(), 1, 3.0, lambda: '')           # a usable pose: no refusal


def _one_pose():
    live = LiveBook(1)
    live.add_pose(np.array([0.0]), 1, '', '')
    return live.current()[0]


def test_setups_of_keeps_the_known_setups_and_says_the_refusal(model):
    assert setup_of('x', ['only']) == (0, '')
    assert setup_of('', ['a', 'b']) == (None, 'no_setup')
    q = np.zeros((2, model.n_joints))
    kept, S, why = live_setups_of(model, 'S', q, ['', ''])
    assert len(kept) == len(S) == 2 and why == ''       # one placement takes any frame_id
    kept, S, why = live_setups_of(model, 'S', q[:0], [])
    assert len(kept) == 0 and S.dtype.kind == 'i' and why == ''


def test_calibrator_status_adds_refusal_counts_verify_and_measurements(model):
    free = model.free
    targets = {n: 0.05 for n in free}
    values = status_values(model, np.zeros((0, model.n_joints)), free, targets, 5)
    counts = [('pose_messages', 3), ('event_messages', 4), ('bad_pose_messages', 0)]
    said = calibrator_status(model, values, [], targets, None, 0.1, None, '', counts)
    keys = [k for k, _ in said.values]
    assert keys[-3:] == ['pose_messages', 'event_messages', 'bad_pose_messages']
    assert 'setup_problem' not in keys and 'measurement_messages' not in keys
    last = {'accuracy_mm': 0.01, 'method': 'first_order', 'met': True, 'line': 'met',
            'verify': {'poses': 2, 'rms_mm': 0.02, 'max_mm': 0.03, 'predicted_rms_mm': 0.02}}
    said = calibrator_status(model, values, [], targets, None, 0.1, last, 'no_setup',
                             counts, measurements=7)
    assert not said.ready and '; calibrate refuses: no_setup' in said.message
    d = dict(said.values)
    assert d['setup_problem'] == 'no_setup' and d['measurement_messages'] == '7'
    assert d['verify.poses'] == '2' and d['pose_messages'] == '3'
    assert '; verify: 2 poses kept out' in said.message


def test_parameter_values_judged_without_a_node():
    free = ['J1.a', 'J2.a']
    assert resolve_targets(0.1, {'J1.a': 0.0, 'J2.a': 0.02}, free) == {'J1.a': 0.1,
                                                                       'J2.a': 0.02}
    with pytest.raises(ParameterError, match='J9.a is not a free parameter'):
        resolve_targets(0.1, {'J9.a': 0.1}, free)
    assert check_min_poses(0) == 0 and check_target_accuracy(2) == 2.0
    for bad in (True, -1, 100001, 1.5):
        with pytest.raises(ParameterError, match=r'^min_poses must be an integer in '
                                                 r'\[0, 100000\], got '):
            check_min_poses(bad)
    for bad in (True, 0, -1.0, 1001.0, 'x'):
        with pytest.raises(ParameterError) as e:
            check_target_accuracy(bad)
        assert str(e.value) == 'target_accuracy must be a distance in (0, 1000] mm'
    check_target_names(['target_std', 'target_std.J1.a', 'min_poses'], free, 'm')
    with pytest.raises(ParameterError) as e:
        check_target_names(['target_std.J7.d'], free, 'm')
    assert str(e.value) == 'parameter target_std.J7.d: J7.d is not a free parameter of model m'
    good = {'ball': [0, 0, 1.0], 'pivot': [1, 2, 3], 'bar_length': 100.0}
    check_urdf_inputs(good)
    with pytest.raises(ParameterError, match='parameter pivot must be three numbers'):
        check_urdf_inputs({**good, 'pivot': [1, 2]})
    with pytest.raises(ParameterError, match='bar_length must be a positive length'):
        check_urdf_inputs({**good, 'bar_length': 0.0})
