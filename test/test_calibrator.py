"""The calibrator node across processes: poses and events published by the test itself."""
import contextlib
import importlib.util
import json
import subprocess
import time

import numpy as np
import pytest
import yaml

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.nodes.calibrator import parse_target_std
from rvcal_ros.output.status import status_values
from rvcal_ros.errors import ParameterError
from rvcal_ros.simulate import simulate_session

from conftest import ROOT
from ros_helpers import (MODEL, RosClient, assert_offline_agrees, calibrate_offline, node_log,
                         result_of_reply,
                         ros_env, start_node, stop)

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

CAL = 'rvcal_ros.nodes.calibrator'


@pytest.fixture(scope='module')
def model():
    return load_model(MODEL)


@pytest.fixture(scope='module')
def poses(model):
    return simulate_session(model, 24, seed=7, rate_hz=20.0, hold_s=0.5).hold_means()


# ----- in-process pieces ----------------------------------------------------------------
def test_target_std_parsing(model):
    free = model.free
    assert set(parse_target_std(0.05, free).values()) == {0.05}
    t = parse_target_std('{J2.a: 0.02, default: 0.1}', free)
    assert t['J2.a'] == 0.02 and t['tool.z'] == 0.1
    assert parse_target_std('{"pivot.x": 1}', free)['pivot.x'] == 1.0
    for bad in ('{J9.a: 1}', '{J2.a: -1}', '[1, 2]', True, 0.0, ':'):
        with pytest.raises(ParameterError):
            parse_target_std(bad, free)


def test_status_values_ready(model, poses):
    est = [n for n in model.free if n != 'pivot.y']
    model = model.with_values({})
    model.free = est + ['pivot.y']              # the paper's own set: pivot.y held
    big = {n: 1.0 for n in model.free}
    few = status_values(model, poses[:5], est, big, len(est) + 1)
    assert not few['ready'] and all(v is None for v in few['std'].values())
    v = status_values(model, poses, est, big, len(est) + 1)    # its cost: bench/
    assert v['ready'] and v['std']['pivot.y'] is None and v['std']['J2.a'] < 1.0
    lo, hi = v['ranges']['J1']
    assert lo == pytest.approx(np.degrees(poses[:, 0].min()))


@pytest.mark.parametrize('params, text', [
    ({}, 'model_file'),
    ({'model_file': 'no/such.yaml'}, 'not found'),
    ({'model_file': MODEL, 'min_poses': -3}, 'min_poses'),
    ({'model_file': MODEL, 'target_std': '"{J9.a: 1}"'}, 'J9.a'),
    ({'model_file': MODEL, 'target_std.J2.a': -1.0}, 'target_std.J2.a'),
    ({'model_file': MODEL, 'target_std.J9.a': 0.1}, 'target_std.J9.a'),
    ({'model_file': MODEL, 'target_std': 0.0}, 'target_std'),
])
def test_bad_parameters_exit_2(tmp_path, params, text):
    from ros_helpers import node_command
    p = subprocess.run(node_command(CAL, params), env=ros_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert text in p.stderr and 'Traceback' not in p.stderr


# ----- across processes -------------------------------------------------------------------
class Publisher:
    """
    Plays the recorder's part: latched poses and events, and the session's log.

    Without ``session``: the old protocol (capture events without session or stamp).
    With it: a session_start, then captures carrying the session and the stamp of their
    pose message (header.stamp == stamp_ns), as the recorder sends them. Every message
    is published as CDR bytes and kept, so that :meth:`write_log` writes the log a
    recorder would have written of it (what ``rvcal calibrate`` is then run on).
    """

    def __init__(self, client, model, session=None, start_ns=None, model_file=MODEL):
        from std_msgs.msg import String
        from sensor_msgs.msg import JointState
        from rvcal_ros.nodes.common import QOS_LATCHED
        self.model, self.n = model, 0
        self.session, self.model_file = session, model_file
        self.records: list = []                 # (topic, CDR bytes), in publishing order
        self.t = start_ns if start_ns is not None else time.time_ns()
        self.client = client
        self.poses = client.publisher(JointState, '/rvcal/poses', QOS_LATCHED)
        self.events = client.publisher(String, '/rvcal/events', QOS_LATCHED)
        if session is not None:
            self.event({'event': 'session_start', 'recorder': '/rvcal/recorder',
                        'model': model.name, 'setup': ''})

    def subscribed(self) -> bool:
        """Wait until a subscriber (the calibrator) takes both the poses and the events."""
        return (self.client.wait_for_subscriber(self.poses)
                and self.client.wait_for_subscriber(self.events))

    def capture(self, q, names=None, positions=None, setup='', pose_later=False):
        """
        Publish a pose (radians, model order) and its capture event.

        ``names``/``positions`` replace the message's content (to send a malformed one);
        ``setup`` goes into the pose's frame_id and the event. ``pose_later``: publish
        the event only, and return a function that publishes the pose.
        """
        from rvcal_ros.bag.cdr import encode_joint_state
        self.t += 1_000_000
        names = list(names) if names is not None else (
            list(self.model.joint_names) if q is not None else [])
        positions = [float(x) for x in (positions if positions is not None else
                                        (q if q is not None else []))]
        event = {'event': 'capture', 'index': self.n}
        stamp = 0
        if self.session is not None:
            stamp = self.t
            event.update(stamp_ns=self.t, setup=setup, samples=100)
        data = encode_joint_state(stamp, names, positions, frame_id=setup)

        def pose():
            self.poses.publish(data)
            self.records.append(('/rvcal/poses', data))
        if not pose_later:
            pose()
        self.event(event)
        self.n += 1
        return pose if pose_later else None

    def discard(self, index):
        self.event({'event': 'discard', 'index': index})

    def event(self, e):
        from rvcal_ros.bag.cdr import encode_string
        if self.session is not None:
            self.t += 1_000_000
            e = {**e, 'session': self.session, 'time_ns': self.t}
        data = encode_string(json.dumps(e))
        self.events.publish(data)
        self.records.append(('/rvcal/events', data))

    def write_log(self, folder, upto=None):
        """Write what was published so far (the first ``upto`` messages) as a session log."""
        from rvcal_ros.bag import JOINT_STATE, STRING, SessionWriter
        w = SessionWriter(folder, metadata={'rvcal_model': {
            'yaml': open(self.model_file).read()}})
        w.add_topic('/rvcal/poses', JOINT_STATE, 'reliable_transient_local', 10000)
        w.add_topic('/rvcal/events', STRING, 'reliable_transient_local', 10000)
        for k, (topic, data) in enumerate(self.records[:upto]):
            w.write(topic, data, 10**18 + k)
        w.close()
        return folder


@contextlib.contextmanager
def _calibrator(tmp_path, client: str, log_dir, params=None, model_file=MODEL, **start):
    """
    Run the calibrator node (results in ``log_dir``) and a client: yield (process, client).

    The node is stopped at the end, and must exit 0 (its log's tail otherwise).
    """
    proc = start_node(CAL, {'model_file': model_file, 'log_dir': str(log_dir),
                            **(params or {})}, tmp_path, ros_env(tmp_path), **start)
    try:
        with RosClient(client) as c:
            yield proc, c
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


def _calibrate(c, pub, tmp_path, timeout=60, target_accuracy=0.1):
    """
    Call /rvcal/calibrate; check that ``rvcal calibrate`` on the session's log agrees.

    The same poses used/rejected/skipped, parameters, rank (or the same refusal):
    every live session of these tests is replayed offline.
    """
    r = c.call_trigger('/rvcal/calibrate', timeout)
    folder = pub.write_log(tmp_path / f'log_{time.monotonic_ns()}')
    assert_offline_agrees(r, folder, pub.model_file, tmp_path, target_accuracy,
                          session_id=pub.session or 'the live session')
    return r


def _status(client):
    from diagnostic_msgs.msg import DiagnosticArray
    from rvcal_ros.nodes.common import QOS_STATUS
    return client.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)


def _kv(msg):
    st = msg.status[0]
    return {v.key: v.value for v in st.values} | {'_name': st.name, '_hw': st.hardware_id}


def _wait_status(client, got, pred, timeout=15.0):
    ok = client.spin_until(lambda: bool(got) and pred(_kv(got[-1])), timeout)
    assert ok, f'status never matched; last: {_kv(got[-1]) if got else None}'
    return _kv(got[-1])


def _capture_all(client, got, pub, poses, timeout=15.0):
    """Publish a capture of every pose; wait until the status counts them all: its values."""
    for q in poses:
        pub.capture(q)
    return _wait_status(client, got, lambda kv: kv['poses'] == str(len(poses)), timeout)


def _wait_counts(client, got, poses, events, timeout=15.0):
    """Wait for the status once the calibrator has taken this many pose and event messages."""
    return _wait_status(client, got, lambda kv: kv['pose_messages'] == str(poses)
                        and kv['event_messages'] == str(events), timeout)


def _get_params(client, names):
    from rcl_interfaces.srv import GetParameters
    cli = client.node.create_client(GetParameters, '/rvcal/calibrator/get_parameters')
    assert client.spin_until(cli.service_is_ready, 15)
    fut = cli.call_async(GetParameters.Request(names=names))
    assert client.spin_until(fut.done, 10)
    return [v.double_value for v in fut.result().values]


def _check_result(text, model, q):
    data = yaml.safe_load(text)
    ref = calibrate(model, q)
    assert data['poses']['total'] == len(q) + len(data['poses'].get('skipped', []))
    for name, entry in data['parameters'].items():
        assert abs(entry['calibrated'] - ref.calibrated.get(name)) <= 1e-6, name
        if name in ref.std:
            assert abs(entry['std'] - ref.std[name]) <= 1e-6, name
    return data, ref


def test_live_session(tmp_path, model, poses):
    """Too few poses refused; status turns ready; discard honoured; result everywhere."""
    from std_msgs.msg import String
    from rvcal_ros.nodes.common import QOS_RESULT
    log_dir = tmp_path / 'results'
    proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(log_dir),
                            'target_std': 0.5}, tmp_path, ros_env(tmp_path))
    try:
        with RosClient('cal_live') as c:
            status = _status(c)
            results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
            pub = Publisher(c, model)
            assert pub.subscribed()
            for q in poses[:3]:
                pub.capture(q)
            kv = _wait_status(c, status, lambda kv: kv['poses'] == '3')
            assert kv['ready'] == 'false' and kv['std.J2.a'] == 'n/a'
            assert kv['_name'] == 'rvcal calibrator' and kv['_hw'] == model.name
            r = _calibrate(c, pub, tmp_path)
            assert not r.success and 'too few' in r.message, r.message

            for q in poses[3:]:
                pub.capture(q)
            pub.capture(poses[0] + 0.05)           # a bad pose, then undone
            _wait_status(c, status, lambda kv: kv['poses'] == str(len(poses) + 1))
            pub.event({'event': 'discard', 'index': len(poses)})
            kv = _wait_status(c, status, lambda kv: kv['poses'] == str(len(poses)))
            assert kv['ready'] == 'true', kv
            assert float(kv['std.J2.a'].split()[0]) < 0.5
            assert 'std.pivot.y' not in kv              # not free in the shipped model
            assert kv['range_deg.J1'] != 'n/a'
            if importlib.util.find_spec('rvcal_ros.planning.plan'):       # the planner's guidance
                assert len(kv['next_target_deg'].split()) == model.n_joints
                assert 'uncovered_deg.J1' in kv

            r = _calibrate(c, pub, tmp_path)
            assert r.success, r.message
            assert r.message.startswith('rank 10/10')
            assert c.spin_until(lambda: bool(results), 10)
            data, ref = _check_result(results[-1].data, model, poses)
            names = [f'calibrated.{n}' for n in model.free]
            got = _get_params(c, names)
            want = [ref.calibrated.get(n) for n in model.free]
            assert np.allclose(got, want, atol=1e-9, rtol=0)
            r2 = _calibrate(c, pub, tmp_path)
            assert r2.success
        files = sorted(log_dir.glob(f'*_{model.name}_result*.yaml'))
        assert len(files) == 2                      # never overwritten
        assert yaml.safe_load(files[0].read_text())['rvcal_result'] == 1
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


def test_advice_is_one_and_the_same_in_reply_status_result_and_offline(
        tmp_path, model, poses):
    """
    At 12 poses the verdict is not met: the reply, the status and rvcal calibrate agree.

    (The reply used to say "other placements of the pivot ... (rvcal plan --setups N)"
    while the status, a second later, said "10 more poses here: ... mm".)
    """
    with _calibrator(tmp_path, 'cal_advice', tmp_path / 'results',
                     {'target_accuracy': 0.05}) as (proc, c):
        status = _status(c)
        pub = Publisher(c, model, session='s-advice')
        assert pub.subscribed()
        _capture_all(c, status, pub, poses[:12])
        r = c.call_trigger('/rvcal/calibrate', 60)
        assert r.success, r.message
        line = result_of_reply(r.message)['verdict']['line']
        assert line in r.message and 'rvcal plan --setups' not in line, r.message
        assert 'more poses here' in line or 'add a placement' in line, line
        kv = _wait_status(c, status, lambda kv: 'verdict' in kv)
        assert kv['verdict'] == line and 'advice' not in kv, kv
        # the held-out evidence beside the prediction, as the result file has it
        cv = result_of_reply(r.message)['cross_validation']
        assert kv['cross_validated_mm'].startswith(f'{cv["rms_mm"]:.4g} (bar length'), kv
        assert kv['prediction_widened'] == ('no' if not cv['widened'] else
                                            f'yes: {cv["why"]}'), kv
        folder = pub.write_log(tmp_path / 'log')
        assert_offline_agrees(r, folder, MODEL, tmp_path, 0.05, session_id='s-advice')


def test_a_poses_publisher_of_an_incompatible_qos_is_named_in_the_refusal(tmp_path):
    """
    A volatile publisher on /rvcal/poses never matches the latched subscription: said.

    (The refusal said only "no poses to calibrate from (none captured)"; the QoS
    mismatch was in the log alone.)
    """
    from sensor_msgs.msg import JointState
    from rvcal_ros.nodes.common import QOS_STREAM
    with _calibrator(tmp_path, 'cal_qos', tmp_path / 'results') as (proc, c):
        assert c.wait_for_service('/rvcal/calibrate', timeout=30.0), node_log(proc)
        r = c.call_trigger('/rvcal/calibrate', 60)
        assert not r.success and 'no publisher on /rvcal/poses' in r.message, r.message
        c.publisher(JointState, '/rvcal/poses', QOS_STREAM)       # volatile
        deadline = time.monotonic() + 15.0
        while 'cannot match' not in r.message and time.monotonic() < deadline:
            c.spin_for(0.2)
            r = c.call_trigger('/rvcal/calibrate', 60)
        assert not r.success, r.message
        assert ('1 publisher on /rvcal/poses, none usable: /cal_qos_' in r.message
                and 'publishes with a QoS this subscription cannot match (reliable, '
                'volatile offered, reliable, transient_local asked: Volatile publisher and '
                'transient local subscription)' in r.message), r.message


def test_late_start_gets_latched_poses(tmp_path, model, poses):
    """Poses, a reset and a discard published before the calibrator starts."""
    from std_msgs.msg import String
    from rvcal_ros.nodes.common import QOS_RESULT
    with RosClient('cal_late') as c:
        pub = Publisher(c, model)
        for q in poses[:2]:
            pub.capture(q + 0.1)
        pub.event({'event': 'reset'})
        pub.n = 0
        for q in poses[:5]:
            pub.capture(q)
        pub.capture(poses[6] + 0.1)
        pub.event({'event': 'discard', 'index': 5})
        for q in poses[5:]:
            pub.capture(q)
        # latched (transient_local): the calibrator started now reads them all
        proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(tmp_path)}, tmp_path,
                          ros_env(tmp_path))
        try:
            status = _status(c)
            results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
            kv = _wait_status(c, status, lambda kv: kv['event_messages'] == str(pub.n + 4)
                              and kv['pose_messages'] == str(len(poses) + 3), 20)
            assert kv['poses'] == str(len(poses))
            r = _calibrate(c, pub, tmp_path)
            assert r.success, r.message
            assert c.spin_until(lambda: bool(results), 10)
            _check_result(results[-1].data, model, poses)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]


# ----- sessions ---------------------------------------------------------------------------
def _results(client):
    from std_msgs.msg import String
    from rvcal_ros.nodes.common import QOS_RESULT
    return client.collect(String, '/rvcal/calibration', QOS_RESULT)


def test_restarted_recorder_new_session_followed(tmp_path, model, poses):
    """
    A recorder killed and started again: the calibrator follows the new session.

    The new session's discard_last removes its own pose (not one of the old session's).
    """
    with _calibrator(tmp_path, 'cal_restart', tmp_path) as (proc, c):
        status = _status(c)
        results = _results(c)
        with RosClient('old_recorder') as old:
            pub = Publisher(old, model, session='20260101-100000_old')
            assert pub.subscribed()
            for q in poses[:6]:
                pub.capture(q + 0.1)              # poses of another placement
            kv = _wait_counts(c, status, poses=6, events=7)
            assert kv['poses'] == '6', kv
        # killed: its latched messages are gone with it; a new recorder starts
        with RosClient('new_recorder') as new:
            pub = Publisher(new, model, session='20260101-100500_new')
            assert pub.subscribed()
            for q in poses:
                pub.capture(q)
            pub.capture(poses[0] + 0.05)          # thrown away by discard_last
            pub.discard(len(poses))
            kv = _wait_counts(c, status, poses=6 + len(poses) + 1,
                              events=7 + 1 + len(poses) + 2)
            assert kv['poses'] == str(len(poses)), kv      # not 6 + 25 - 1
            assert kv['session'] == '20260101-100500_new', kv
            assert kv['dropped_poses'] == '6' and kv['older_sessions'] == '1', kv
            assert 'of session 20260101-100500_new' in status[-1].status[0].message
            assert '6 poses of 1 older session not used' in status[-1].status[0].message
            r = _calibrate(c, pub, tmp_path)
            assert r.success, r.message
            assert 'session 20260101-100500_new' in r.message
            assert c.spin_until(lambda: bool(results), 10)
            data, _ = _check_result(results[-1].data, model, poses)
            assert data['session'] == '20260101-100500_new'
            assert data['poses']['skipped'] == []


def test_late_start_newest_session_and_bad_pose_messages(tmp_path, model, poses):
    """
    Joining late: a reset session and the new one latched.

    Malformed pose messages of the new session are skipped with their index and reason,
    in status and result.
    """
    nan = poses[1].copy()
    nan[2] = float('nan')
    names = list(model.joint_names)
    bad = {  # position in the session's list -> (names, positions, reason fragment)
        3: (names, nan, 'nan_or_inf J3'),
        7: (names, [0.1, 0.2, float('inf'), 0.3, 0.4], 'nan_or_inf J3'),
        10: (names, poses[2][:4], 'length_mismatch'),
        14: (names[:4] + ['gripper'], poses[3], 'missing_joint J5'),
        20: (names + ['J1'], list(poses[4]) + [0.3], 'duplicate_joint J1'),
    }
    with RosClient('cal_late_sessions') as c:
        pub = Publisher(c, model, session='20260101-090000_first', start_ns=10 ** 18)
        for q in poses[:4]:
            pub.capture(q + 0.2)
        pub.event({'event': 'reset'})
        pub = Publisher(c, model, session='20260101-091000_second', start_ns=2 * 10 ** 18)
        good = iter(poses)
        for i in range(len(poses) + len(bad)):
            if i in bad:
                pub.capture(None, names=bad[i][0], positions=bad[i][1])
            else:
                pub.capture(next(good))
        # latched (transient_local): the calibrator started now reads them all
        proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(tmp_path)}, tmp_path,
                          ros_env(tmp_path))
        try:
            status = _status(c)
            results = _results(c)
            n = len(poses) + len(bad)
            kv = _wait_counts(c, status, poses=4 + n, events=1 + 4 + 1 + 1 + n, timeout=20)
            assert kv['poses'] == str(len(poses)), kv
            assert kv['session_size'] == str(n), kv
            assert kv['session'] == '20260101-091000_second'
            assert kv['older_sessions'] == '1' and kv['dropped_poses'] == '0'
            assert kv['skipped_poses'] == str(len(bad)) and kv['bad_pose_messages'] == '5'
            for i, (_, _, why) in bad.items():
                assert f'{i}: ' in kv['skipped'] and why in kv['skipped'], kv['skipped']
            r = _calibrate(c, pub, tmp_path)
            assert r.success, r.message
            assert f'{len(bad)} skipped' in r.message
            assert c.spin_until(lambda: bool(results), 10)
            data, ref = _check_result(results[-1].data, model, poses)
            p = data['poses']
            assert p['used'] == len(poses) and p['total'] == len(poses) + len(bad)
            assert [s['index'] for s in p['skipped']] == sorted(bad)
            for s in p['skipped']:
                assert bad[s['index']][2] in s['reason'], s
            after = data['residuals_mm']['after_per_pose']
            assert len(after) == p['total']
            assert [i for i, v in enumerate(after) if v is None] == sorted(bad)
            kept = [v for v in after if v is not None]
            assert np.allclose(kept, ref.residual_after, atol=1e-5)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]


# ----- refusals ---------------------------------------------------------------------------
def test_pose_from_message_pure():
    from rvcal_ros.nodes.calibrator import pose_from_message
    joints = ['J1', 'J2']
    q, why = pose_from_message(['x', 'J2', 'J1'], [9.0, 2.0, 1.0], joints)
    assert list(q) == [1.0, 2.0] and why == ''
    cases = [(['J1', 'J2'], [1.0], 'length_mismatch'),
             (['J1', 'J2', 'J1'], [1, 2, 3], 'duplicate_joint J1'),
             (['J1'], [1.0], 'missing_joint J2'),
             (['J1', 'J2'], [1.0, float('nan')], 'nan_or_inf J2'),
             (['J1', 'J2'], [float('-inf'), 1.0], 'nan_or_inf J1')]
    for names, pos, text in cases:
        q, why = pose_from_message(names, pos, joints)
        assert q is None and text in why, (names, why)
    q, why = pose_from_message(['J1', 'J2', 'x'], [1.0, 2.0, float('nan')], joints)
    assert q is not None                 # a NaN in a joint the model does not use


def _refused_and_nothing_changed(c, results, before, log_dir, files, r):
    assert not r.success
    c.spin_for(0.5)                        # a result published now would arrive here
    assert len(results) == 1, 'a refused calibration published a result'
    assert _get_params(c, list(before)) == list(before.values())
    assert sorted(log_dir.glob('*_result*.yaml')) == files


def test_degenerate_pose_sets_refused(tmp_path, model, poses):
    """
    Zero poses, and twelve captures of one still pose: refused with the reason.

    Nothing published, no calibrated.* changed, no result file.
    """
    log_dir = tmp_path / 'results'
    with _calibrator(tmp_path, 'cal_degenerate', log_dir) as (proc, c):
        status, results = _status(c), _results(c)
        pub = Publisher(c, model, session='20260101-080000_good')
        assert pub.subscribed()
        _capture_all(c, status, pub, poses)
        assert _calibrate(c, pub, tmp_path).success
        assert c.spin_until(lambda: bool(results), 10)
        names = [f'calibrated.{n}' for n in model.free]
        before = dict(zip(names, _get_params(c, names)))
        files = sorted(log_dir.glob('*_result*.yaml'))
        assert len(files) == 1

        pub = Publisher(c, model, session='20260101-081000_empty')
        kv = _wait_counts(c, status, poses=len(poses), events=len(poses) + 2)
        assert kv['poses'] == '0', kv
        r = _calibrate(c, pub, tmp_path)
        assert r.message == ('no poses to calibrate from (none captured in session '
                             '20260101-081000_empty)'), r
        _refused_and_nothing_changed(c, results, before, log_dir, files, r)

        # one still pose captured twelve times: each the mean of ~100 noisy samples
        rng = np.random.default_rng(5)
        sigma = np.radians(model.noise_deg) / 10
        for _ in range(12):
            pub.capture(poses[0] + rng.normal(0, sigma, model.n_joints))
        _wait_status(c, status, lambda kv: kv['poses'] == '12')
        r = _calibrate(c, pub, tmp_path)
        # the engine's refusal: its rank check ('determine 4 of the 10') or its std
        # guard ('do not determine'): either names the cause
        assert 'determine' in r.message, r.message
        assert 'Traceback' not in node_log(proc)
        _refused_and_nothing_changed(c, results, before, log_dir, files, r)


def test_twelve_identical_poses_refused(tmp_path, model, poses):
    """Twelve exact copies of one pose: today rank 1 of 11 'succeeds'; must be refused."""
    log_dir = tmp_path / 'results'
    with _calibrator(tmp_path, 'cal_identical', log_dir) as (proc, c):
        status, results = _status(c), _results(c)
        pub = Publisher(c, model, session='20260101-070000_still')
        assert pub.subscribed()
        for _ in range(12):
            pub.capture(poses[0])
        _wait_status(c, status, lambda kv: kv['poses'] == '12')
        r = _calibrate(c, pub, tmp_path)
        assert not r.success, r.message
        c.spin_for(0.5)
        assert results == []
        assert _list_params(c, 'calibrated') == []
        assert list(log_dir.glob('*_result*.yaml')) == []


def _list_params(client, prefix):
    from rcl_interfaces.srv import ListParameters
    cli = client.node.create_client(ListParameters, '/rvcal/calibrator/list_parameters')
    assert client.spin_until(cli.service_is_ready, 15)
    fut = cli.call_async(ListParameters.Request(prefixes=[prefix]))
    assert client.spin_until(fut.done, 10)
    return list(fut.result().result.names)


FAULTY = '''
import rvcal_ros.nodes.calibrator as node
import rvcal_ros.pipeline as core         # the one calibration the node calls
real, calls = core.calibrate, []
def calibrate(model, q, options=None, **kw):   # a bug on the first call only
    calls.append(1)
    if len(calls) == 1:
        raise ZeroDivisionError('injected fault')
    return real(model, q, options, **kw)
core.calibrate = calibrate
raise SystemExit(node.main())
'''


def test_bug_in_calibrate_answered_logged_and_serving(tmp_path, model, poses):
    """
    An exception that is not bad input: 'internal error', traceback in the log, no result.

    The node keeps serving (the next call succeeds).
    """
    (tmp_path / 'faulty_calibrator.py').write_text(FAULTY)
    env = ros_env(tmp_path)
    env['PYTHONPATH'] = env['PYTHONPATH'] + ':' + str(tmp_path)
    proc = start_node('faulty_calibrator', {'model_file': MODEL, 'log_dir': str(tmp_path)},
                      tmp_path, env)
    try:
        with RosClient('cal_bug') as c:
            status, results = _status(c), _results(c)
            pub = Publisher(c, model, session='20260101-060000_bug')
            assert pub.subscribed()
            _capture_all(c, status, pub, poses)
            r = c.call_trigger('/rvcal/calibrate', 30)
            assert not r.success
            assert r.message == ('internal error: ZeroDivisionError: injected fault '
                                 '(see the log)'), r.message
            log = node_log(proc)
            assert 'Traceback' in log and "raise ZeroDivisionError('injected fault')" in log
            c.spin_for(0.3)
            assert results == []
            r = c.call_trigger('/rvcal/calibrate', 30)
            assert r.success, r.message
            assert c.spin_until(lambda: bool(results), 10)
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


# ----- ROS conventions: parameters, diagnostics, arguments --------------------------------
def test_bad_ros_args_exit_2(tmp_path):
    from ros_helpers import node_command
    p = subprocess.run(node_command(CAL, {}, ros_args=['-p']), env=ros_env(tmp_path),
                       cwd=tmp_path, capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert 'Traceback' not in p.stderr
    ours = [line for line in p.stderr.splitlines() if line.startswith('rvcal_calibrator')]
    assert len(ours) == 1 and 'error: ' in ours[0] and '-p' in ours[0], p.stderr


def _param_call(client, srv, request, service):
    cli = client.node.create_client(srv, f'/rvcal/calibrator/{service}')
    assert client.spin_until(cli.service_is_ready, 15)
    fut = cli.call_async(request)
    assert client.spin_until(fut.done, 10)
    return fut.result()


def _set(client, name, value):
    """Set one parameter from outside; (successful, reason)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    r = _param_call(client, SetParameters, SetParameters.Request(
        parameters=[Parameter(name, value=value).to_parameter_msg()]), 'set_parameters')
    return r.results[0].successful, r.results[0].reason


def _describe(client, names):
    from rcl_interfaces.srv import DescribeParameters
    r = _param_call(client, DescribeParameters, DescribeParameters.Request(names=names),
                    'describe_parameters')
    return dict(zip(names, r.descriptors))


def test_parameters_declared_validated_and_outputs_read_only(tmp_path, model, poses):
    from diagnostic_msgs.msg import DiagnosticArray
    from rvcal_ros.nodes.common import QOS_STATUS
    params_file = tmp_path / 'calibrator.yaml'
    params_file.write_text('/rvcal/calibrator:\n  ros__parameters:\n'
                           '    target_std: 0.5\n    target_std.J2.a: 0.02\n')
    with _calibrator(tmp_path, 'cal_params', tmp_path, {'target_std.J3.a': 0.03},
                     ros_args=['--params-file', str(params_file)]) as (proc, c):
        status = _status(c)
        diagnostics = c.collect(DiagnosticArray, '/diagnostics', QOS_STATUS)
        pub = Publisher(c, model, session='20260101-050000_params')
        assert pub.subscribed()
        kv = _capture_all(c, status, pub, poses)
        assert kv['std.J2.a'].endswith('(target 0.02)'), kv        # params file
        assert kv['std.J3.a'].endswith('(target 0.03)'), kv        # -p target_std.J3.a
        assert kv['std.J4.a'].endswith('(target 0.5)'), kv         # target_std
        assert c.spin_until(lambda: any(s.name == 'rvcal calibrator'
                                        and s.hardware_id == model.name
                                        for m in diagnostics for s in m.status), 10)

        d = _describe(c, ['model_file', 'log_dir', 'target_std', 'target_std.J2.a',
                          'min_poses'])
        assert d['model_file'].read_only and d['log_dir'].read_only
        assert d['model_file'].description and d['target_std.J2.a'].description
        assert d['target_std'].floating_point_range[0].to_value > 0
        assert d['min_poses'].integer_range[0].from_value == 0
        ok, why = _set(c, 'model_file', '/other.yaml')
        assert not ok and 'read-only' in why
        assert not _set(c, 'log_dir', '/tmp')[0]
        for name, value in [('target_std', -1.0), ('target_std', 0.0),
                            ('target_std.J2.a', -0.1), ('min_poses', -1),
                            ('target_std', '{J9.a: 1}'), ('target_std', True)]:
            assert not _set(c, name, value)[0], (name, value)

        assert _set(c, 'target_std.J3.a', 0.04) == (True, '')
        assert _set(c, 'min_poses', 30) == (True, '')
        kv = _wait_status(c, status, lambda kv: kv['min_poses'] == '30')
        assert 'at least 30 needed' in status[-1].status[0].message
        assert _set(c, 'min_poses', 0) == (True, '')
        kv = _wait_status(c, status, lambda kv: kv['min_poses'] == '11'
                          and kv['std.J3.a'].endswith('(target 0.04)'))
        # the map in a string: still accepted, with a deprecation warning
        assert _set(c, 'target_std', '{default: 0.7, J4.a: 0.06}') == (True, '')
        kv = _wait_status(c, status, lambda kv: kv['std.J4.a'].endswith('(target 0.06)'))
        assert kv['std.J3.a'].endswith('(target 0.04)')
        assert kv['std.tool.z'].endswith('(target 0.7)')
        assert 'deprecated' in node_log(proc)

        # calibrated.*: outputs. Not there before a calibration, read-only after it
        assert not _set(c, 'calibrated.J2.a', 1.0)[0]
        assert _calibrate(c, pub, tmp_path).success
        value = _get_params(c, ['calibrated.J2.a'])[0]
        ok, why = _set(c, 'calibrated.J2.a', value + 1.0)
        assert not ok and 'read-only' in why
        assert _get_params(c, ['calibrated.J2.a']) == [value]
        assert 'read-only' in _describe(c, ['calibrated.J2.a'])[
            'calibrated.J2.a'].description
        assert _calibrate(c, pub, tmp_path).success   # the node still can


def _book_calls(n: int, model) -> tuple[int, int]:
    """
    Count the calls the pose book makes taking n poses and their events, then its list.

    Every function of rvcal_ros.bag.book is counted (sys.setprofile), in process: the
    work per message the calibrator does before any status is computed, and the work of
    one snapshot (what one status computation starts from).
    """
    import sys

    from rvcal_ros.bag.book import PoseBook
    book_file = sys.modules[PoseBook.__module__].__file__
    count = [0]

    def profile(frame, event, arg):
        if event == 'call' and frame.f_code.co_filename == book_file:
            count[0] += 1
    book = PoseBook()
    rows = np.random.default_rng(5).normal(size=(n, model.n_joints))
    sys.setprofile(profile)
    try:
        book.add_event({'event': 'session_start', 'session': 's', 'time_ns': 1})
        for i, q in enumerate(rows):
            stamp = 1_000 + i
            book.add_event({'event': 'capture', 'session': 's', 'index': i,
                            'stamp_ns': stamp, 'time_ns': stamp})
            book.add_pose(q, stamp)
            if i % 10 == 9:
                book.add_event({'event': 'discard', 'session': 's'})   # the last one
        ingest = count[0]
        poses = book.snapshot()
        snapshot = count[0] - ingest
    finally:
        sys.setprofile(None)
    assert poses.size == n - n // 10 and len(poses.ordinals) == poses.size
    return ingest, snapshot


def test_a_long_session_costs_linear_work_per_message(model):
    """
    Twice the poses and events cost twice the calls, not four times, in the pose book.

    When every message replayed the event list, the calls grew with the square of n.
    """
    n = 500
    ingest, snap = _book_calls(n, model)
    ingest2, snap2 = _book_calls(2 * n, model)
    assert ingest >= 3 * n                   # it counts: add_event, add_pose, ... per pose
    assert ingest2 <= 2.05 * ingest, (ingest, ingest2)
    assert snap2 <= 2.05 * snap, (snap, snap2)


def test_late_join_of_a_long_session_reports_every_pose(tmp_path, model):
    """
    2,000 latched poses and their events reach a calibrator started after them.

    The status reports them all (the cost per message: the in-process count above).
    """
    from rvcal_ros.planning.reachable import sample_reachable
    n = 2000
    q = sample_reachable(model, n, np.random.default_rng(11))
    with RosClient('cal_many') as c:
        pub = Publisher(c, model, session='20260101-040000_long')
        for row in q:
            pub.capture(row)
        status = _status(c)
        proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(tmp_path)}, tmp_path,
                          ros_env(tmp_path))
        try:
            assert c.spin_until(lambda: pub.poses.get_subscription_count() > 0
                                and pub.events.get_subscription_count() > 0, 30)
            kv = _wait_status(c, status, lambda kv: kv['poses'] == str(n), 60)
            assert kv['pose_messages'] == str(n) and kv['event_messages'] == str(n + 1)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]


def test_model_from_robot_description_and_calibrated_urdf_latched(tmp_path):
    """
    A cell that runs robot_state_publisher: model from it, calibrated URDF latched.

    The calibrator builds its model from the latched /robot_description, and after
    calibrating latches the calibrated URDF on /rvcal/robot_description; an independent
    subscriber parses it with the URDF library and its forward kinematics
    (pytransform3d) equal the calibrated model's.
    """
    from std_msgs.msg import String

    from rvcal_ros.model.kinematics import forward
    from rvcal_ros.model.urdf import model_from_urdf
    from rvcal_ros.nodes.common import QOS_RESULT
    from urdf_helpers import library_fk_many
    from urdf_parser_py.urdf import URDF
    text = (ROOT / 'config' / 'ur5e.urdf').read_text()
    ball, pivot, bar = [0.0, 0.0, 120.0], [500.0, -200.0, 80.0], 400.0
    nominal = model_from_urdf(text, 'base_link', 'tool0', ball, pivot, bar)
    sim = simulate_session(nominal, 60, seed=3, rate_hz=20.0, hold_s=0.5)
    q = sim.hold_means()
    with RosClient('cal_urdf') as c:
        desc = c.publisher(String, '/robot_description', QOS_RESULT)
        desc.publish(String(data=text))
        urdfs = c.collect(String, '/rvcal/robot_description', QOS_RESULT)
        proc = start_node(CAL, {'urdf_base': 'base_link', 'urdf_tip': 'tool0',
                                'ball': ball, 'pivot': pivot, 'bar_length': bar,
                                'log_dir': str(tmp_path / 'results')}, tmp_path,
                          ros_env(tmp_path))
        try:
            from rvcal_ros.yamlfile import dump_yaml
            model_file = tmp_path / 'ur5e_nominal.yaml'     # the same model, for rvcal
            model_file.write_text(dump_yaml(nominal.to_dict()))
            pub = Publisher(c, nominal, session='s1', model_file=model_file)
            assert pub.subscribed()
            _capture_all(c, _status(c), pub, q, 30)
            r = _calibrate(c, pub, tmp_path, 60)
            assert r.success, r.message
            assert c.spin_until(lambda: bool(urdfs), 10)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]
    published = urdfs[-1].data
    robot = URDF.from_xml_string(published.encode())
    assert 'rvcal_ball' in robot.link_map and robot.name == URDF.from_xml_string(
        text.encode()).name
    ref = calibrate(nominal, q)
    E_model = forward(ref.calibrated, q, jacobians=False).E / 1000.0
    # the calibrated URDF takes the raw joint readings: offsets are in its origins
    E_urdf = library_fk_many(published, 'base_link', 'rvcal_ball', nominal.joint_names, q,
                             np.zeros(3))
    assert np.abs(E_urdf - E_model).max() < 1e-8


def test_a_model_that_bends_latches_its_geometry_only_urdf(tmp_path):
    """
    A model with compliance: the latched URDF is the geometry fitted without it.

    The result carries ``geometry_only``, and the calibrated URDF's forward kinematics
    (the URDF library's) equal that fit's, not the full model's geometry.
    """
    from std_msgs.msg import String

    from rvcal_ros.model import model_from_dict
    from rvcal_ros.model.kinematics import forward
    from rvcal_ros.model.urdf import model_dict_from_urdf, parse_urdf
    from rvcal_ros.nodes.common import QOS_RESULT
    from rvcal_ros.simulate import Unmodelled
    from rvcal_ros.yamlfile import dump_yaml
    from urdf_helpers import library_fk_many
    src = ROOT / 'config' / 'ur5e.urdf'
    d = model_dict_from_urdf(parse_urdf(src.read_bytes(), str(src)), 'base_link', 'tool0',
                             '0,0,120', '500,-200,80', 400.0, source=str(src),
                             compliance=True)
    nominal = model_from_dict(d, 'ur5e_compliance')
    model_file = tmp_path / 'ur5e_compliance.yaml'
    model_file.write_text(dump_yaml(nominal.to_dict()))
    sim = simulate_session(nominal, 60, seed=3, rate_hz=20.0, hold_s=0.5,
                           unmodelled=Unmodelled(compliance=0.005))
    q = sim.hold_means()
    with RosClient('cal_bend') as c:
        urdfs = c.collect(String, '/rvcal/robot_description', QOS_RESULT)
        results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
        proc = start_node(CAL, {'model_file': str(model_file),
                                'log_dir': str(tmp_path / 'results')}, tmp_path,
                          ros_env(tmp_path))
        try:
            pub = Publisher(c, nominal, session='s1', model_file=model_file)
            assert pub.subscribed()
            _capture_all(c, _status(c), pub, q, 30)
            r = _calibrate(c, pub, tmp_path, 90)
            assert r.success, r.message
            assert c.spin_until(lambda: bool(urdfs) and bool(results), 10)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]
    data = yaml.safe_load(results[-1].data)
    assert 'compliance' not in data['geometry_only']['model']
    geo = calibrate(nominal.geometry_only(), q)
    E_geo = forward(geo.calibrated, q, jacobians=False).E / 1000.0
    E_urdf = library_fk_many(urdfs[-1].data, 'base_link', 'rvcal_ball', nominal.joint_names,
                             q, np.zeros(3))
    assert np.abs(E_urdf - E_geo).max() < 1e-6


def test_model_from_robot_description_missing_is_one_line(tmp_path):
    from ros_helpers import node_command
    params = {'urdf_base': 'base_link', 'urdf_tip': 'tool0', 'ball': [0.0, 0.0, 120.0],
              'pivot': [500.0, -200.0, 80.0], 'bar_length': 400.0,
              'robot_description_timeout_s': 1.0}
    p = subprocess.run(node_command(CAL, params), env=ros_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and 'no URDF on /robot_description' in p.stderr, p.stderr
    assert 'Traceback' not in p.stderr


def test_several_setups_accuracy_verdict_and_markers(tmp_path):
    """
    Three placements in one live session: setups, accuracy, verdict and markers.

    Poses grouped by their setup (frame_id), a setup not yet captured is left out rather
    than making the set degenerate, the result carries the predicted distance accuracy
    and its verdict, the status is not ready while the verdict misses target_accuracy,
    and /rvcal/markers shows every pivot, its sphere and the captured ball centres.
    """
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray
    from rvcal_ros.nodes.common import QOS_RESULT
    cells = load_model(ROOT / 'config' / 'rv3aj_paper_cells.yaml')
    sim = simulate_session(cells, 25, seed=2, rate_hz=20.0, hold_s=0.5)
    q, S = sim.hold_means(), sim.hold_setup
    with _calibrator(tmp_path, 'cal_cells', tmp_path / 'results',
                     {'target_std': 10.0, 'target_accuracy': 1e-4},
                     model_file=str(ROOT / 'config' / 'rv3aj_paper_cells.yaml')) as (proc, c):
        status = _status(c)
        results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
        marks = c.collect(MarkerArray, '/rvcal/markers', QOS_RESULT)
        pub = Publisher(c, cells, session='cells1',
                        model_file=ROOT / 'config' / 'rv3aj_paper_cells.yaml')
        assert pub.subscribed()
        two = np.flatnonzero(S < 2)
        for i in two:                                  # setups A and B only
            pub.capture(q[i], setup=cells.setup_names[S[i]])
        pub.capture(q[0], setup='Z')                   # a setup the model lacks
        # the events may come before their poses: wait for both
        kv = _wait_status(c, status, lambda kv: 'setup_problem' in kv
                          and kv['poses'] == str(len(two)), 30)
        assert kv['setup_poses.A'] == '25' and kv['setup_poses.C'] == '0'
        why = (f"setup 'Z' used by a capture in session cells1 (pose {len(two)}) is not "
               "in model 'rv3aj_paper_cells'")
        assert kv['setup_problem'].startswith(why), kv
        assert 'calibrate refuses' in status[-1].status[0].message
        r = _calibrate(c, pub, tmp_path, target_accuracy=1e-4)     # as rvcal calibrate does
        assert not r.success and r.message.startswith(why), r.message
        pub.discard(len(two))
        _wait_status(c, status, lambda kv: 'setup_problem' not in kv
                     and kv['session_size'] == str(len(two)), 30)
        r = _calibrate(c, pub, tmp_path, target_accuracy=1e-4)
        assert r.success and 'setups without poses left out: C' in r.message, r.message
        for i in np.flatnonzero(S == 2):
            pub.capture(q[i], setup='C')
        _wait_status(c, status, lambda kv: kv['poses'] == str(len(q)), 30)
        r = _calibrate(c, pub, tmp_path, target_accuracy=1e-4)
        assert r.success and 'predicted distance error' in r.message, r.message
        assert c.spin_until(lambda: len(results) >= 2, 10)
        data = yaml.safe_load(results[-1].data)
        assert data['accuracy']['distance_rms_mm'] > 0
        assert data['verdict']['met'] is False and data['verdict']['target_mm'] == 1e-4
        kv = _wait_status(c, status, lambda kv: 'verdict' in kv, 20)
        assert kv['ready'] == 'false' and 'worse than the target' in kv['verdict']
        ok = c.spin_until(lambda: bool(marks) and any(
            m.ns == 'balls' for m in marks[-1].markers), 10)
        assert ok
        last = marks[-1].markers
        assert {m.ns for m in last} >= {'pivots', 'bar_sphere', 'balls'}
        assert sum(len(m.points) for m in last if m.ns == 'balls') == len(q)
        assert all(m.header.frame_id == 'base_link' for m in last)


# ----- concurrency -------------------------------------------------------------------------
def _calls(client, n):
    """Send n calibrate calls at once (all before any reply); their futures."""
    assert client.wait_for_service('/rvcal/calibrate')
    return client.call_async('/rvcal/calibrate', n)


def test_a_burst_of_calibrate_calls_is_answered_and_the_node_stays_up(tmp_path, model):
    """
    Ten calibrate calls at once, then five after every fourth capture: all answered.

    (The status timer read a status the calibration had set to None: TypeError, the node
    died, calls unanswered.) A call that comes while a calibration runs waits for it
    (queued): when the poses did not change meanwhile it gets that calibration's answer,
    and says so; otherwise one new calibration answers every call that waited.
    """
    q = simulate_session(model, 44, seed=8, rate_hz=20.0, hold_s=0.5).hold_means()
    log_dir = tmp_path / 'results'
    proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(log_dir)}, tmp_path,
                      ros_env(tmp_path))
    try:
        with RosClient('cal_burst') as c:
            status = _status(c)
            pub = Publisher(c, model, session='20260101-030000_burst')
            assert pub.subscribed()
            for row in q[:24]:
                pub.capture(row)
            _wait_status(c, status, lambda kv: kv['poses'] == '24')
            futures = _calls(c, 10)
            assert c.spin_until(lambda: all(f.done() for f in futures), 120), \
                f'{sum(not f.done() for f in futures)} of 10 unanswered\n{node_log(proc)[-3000:]}'
            replies = [f.result() for f in futures]
            assert all(r.success and r.message.startswith('rank 10/10') for r in replies), \
                [r.message for r in replies]
            # not ten fits: the calls that came while one ran share its answer (and say
            # so), the ones that waited in the queue share the next one; which of the two
            # depends on how fast the calls arrive, the count of fits does not
            assert c.spin_until(lambda: ']: calibrated: ' in node_log(proc), 10)
            fits = node_log(proc).count(']: calibrated: ')
            assert fits <= 3, (fits, [r.message for r in replies])
            assert_offline_agrees(replies[-1], pub.write_log(tmp_path / 'log24'), MODEL,
                                  tmp_path, session_id=pub.session)
            futures = []
            for k in range(24, 44, 4):
                for row in q[k:k + 4]:
                    pub.capture(row)
                futures += _calls(c, 5)
                c.spin_for(0.2)
            assert c.spin_until(lambda: all(f.done() for f in futures), 240), \
                f'{sum(not f.done() for f in futures)} of 25 unanswered\n{node_log(proc)[-3000:]}'
            assert all(f.result().success for f in futures), \
                [f.result().message for f in futures if not f.result().success]
            _wait_status(c, status, lambda kv: kv['poses'] == '44')
            r = _calibrate(c, pub, tmp_path)                   # the last word: 44 poses
            assert r.success and 'poses 44/44' in r.message, r.message
            assert proc.poll() is None
            n = len(status)
            assert c.spin_until(lambda: len(status) > n + 1, 10)    # still publishing
        log = node_log(proc)
        assert 'Traceback' not in log and 'a bug' not in log, log[-3000:]
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


def test_result_file_is_named_by_the_wall_clock_under_sim_time(tmp_path, model, poses):
    """With use_sim_time and /clock at 10 s the result file was named 19700101-...; now by date."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from rvcal_ros.nodes.common import QOS_STATUS
    log_dir = tmp_path / 'results'
    with _calibrator(tmp_path, 'cal_simtime', log_dir, {'use_sim_time': True}) as (proc, c):
        clock = c.publisher(Clock, '/clock', QOS_STATUS)
        status = _status(c)
        pub = Publisher(c, model, session='20260101-020000_sim')
        assert pub.subscribed()
        assert c.wait_for_subscriber(clock)
        for q in poses:
            pub.capture(q)
        for _ in range(5):
            clock.publish(Clock(clock=Time(sec=10, nanosec=0)))
            c.spin_for(0.1)
        _wait_status(c, status, lambda kv: kv['poses'] == str(len(poses)))
        day = time.strftime('%Y%m%d')
        r = _calibrate(c, pub, tmp_path)
        assert r.success, r.message
        (path,) = log_dir.glob('*_result*.yaml')
        assert path.name.startswith(day) or path.name.startswith(time.strftime('%Y%m%d')), \
            path.name


def test_a_capture_whose_pose_has_not_arrived_is_waited_for_then_refused(tmp_path, model,
                                                                         poses):
    """
    A capture event ahead of its pose message (two topics, in no order between them).

    The calibration waits for the message and then uses it (it used to calibrate at once
    without that pose, listed as skipped 'not_received', where rvcal calibrate on the log
    uses it); a pose message that never comes refuses the calibration.
    """
    with _calibrator(tmp_path, 'cal_late_pose', tmp_path / 'results') as (proc, c):
        status = _status(c)
        pub = Publisher(c, model, session='20260101-010000_late')
        assert pub.subscribed()
        for q in poses[1:]:
            pub.capture(q)
        late = pub.capture(poses[0], pose_later=True)
        _wait_status(c, status, lambda kv: kv['session_size'] == str(len(poses)))
        assert c.wait_for_service('/rvcal/calibrate')
        future = c.call_async('/rvcal/calibrate')
        c.spin_for(1.0)
        assert not future.done()
        late()                                           # the pose, 1 s late
        assert c.spin_until(future.done, 30)
        r = future.result()
        assert r.success and f'poses {len(poses)}/{len(poses)} used' in r.message, \
            r.message
        assert_offline_agrees(r, pub.write_log(tmp_path / 'log1'), MODEL, tmp_path,
                              session_id=pub.session)
        pub.capture(poses[1] + 0.01, pose_later=True)    # its pose never comes
        _wait_status(c, status, lambda kv: kv['session_size'] == str(len(poses) + 1))
        t0 = time.monotonic()
        r = c.call_trigger('/rvcal/calibrate', 30)
        assert not r.success, r.message
        assert r.message.startswith(f'the message of pose {len(poses)} has not arrived')
        assert time.monotonic() - t0 > 2.0


def test_two_calibrate_calls_and_a_reset_interleaved(tmp_path, model, poses):
    """
    Two calls, then a reset and a new session before the second is answered, then a third.

    Each answer is about the pose list it calibrated: the first (and the second, when it
    shared the first's answer) the old session's, with its result file; a calibration of
    the new, empty session refuses; none of them mixes the two.
    """
    with _calibrator(tmp_path, 'cal_interleave', tmp_path / 'results') as (proc, c):
        status = _status(c)
        old = Publisher(c, model, session='20260101-000100_old')
        assert old.subscribed()
        _capture_all(c, status, old, poses)
        futures = _calls(c, 2)
        before_reset = len(old.records)
        old.event({'event': 'reset'})
        new = Publisher(c, model, session='20260101-000200_new')
        _wait_status(c, status, lambda kv: kv['session'] == new.session)
        futures += _calls(c, 1)
        assert c.spin_until(lambda: all(f.done() for f in futures), 60)
        first, second, third = (f.result() for f in futures)
        # whether the reset reached the calibrator before a calibration took its
        # snapshot is DDS's affair; what each answer says must hold for what it used
        refusals = [f'no poses to calibrate from: session {old.session} was finished by a '
                    f'reset with {len(poses)} poses',
                    f'no poses to calibrate from (none captured in session {new.session})']
        for r in (first, second):
            if r.success:
                assert f'session {old.session}' in r.message, r.message
                assert f'poses {len(poses)}/{len(poses)} used' in r.message, r.message
                assert_offline_agrees(r, old.write_log(tmp_path / f'old{time.monotonic_ns()}',
                                                       before_reset), MODEL, tmp_path,
                                      session_id=old.session)
            elif r.message.startswith(refusals[0]):
                # the old session's log, reset and all, still calibrates its poses
                rc, err, off = calibrate_offline(old.write_log(
                    tmp_path / f'r{time.monotonic_ns()}'), MODEL, tmp_path)
                assert rc == 0 and off['poses']['used'] == len(poses), err
            else:
                assert r.message.startswith(tuple(refusals)), r.message
                which = old if r.message.startswith(refusals[0]) else new
                assert_offline_agrees(r, which.write_log(tmp_path / f'r{time.monotonic_ns()}'),
                                      MODEL, tmp_path, session_id=which.session)
        assert not third.success and third.message.startswith(refusals[1]), third.message
        assert_offline_agrees(third, new.write_log(tmp_path / 'new'), MODEL, tmp_path,
                              session_id=new.session)
        assert proc.poll() is None
