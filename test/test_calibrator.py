"""The calibrator node across processes: poses and events published by the test itself."""
import importlib.util
import json
import subprocess

import numpy as np
import pytest
import yaml

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.nodes.calibrator import parse_target_std, status_values
from rvcal_ros.nodes.common import ParameterError
from rvcal_ros.simulate import simulate_session

from ros_helpers import MODEL, RosClient, node_log, ros_env, start_node, stop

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


def test_status_values_cheap_and_ready(model, poses):
    import time
    est = [n for n in model.free if n != 'pivot.y']
    big = {n: 1.0 for n in model.free}
    few = status_values(model, poses[:5], est, big, len(est) + 1)
    assert not few['ready'] and all(v is None for v in few['std'].values())
    t0 = time.perf_counter()
    v = status_values(model, poses, est, big, len(est) + 1)
    assert time.perf_counter() - t0 < 0.05
    assert v['ready'] and v['std']['pivot.y'] is None and v['std']['J2.a'] < 1.0
    lo, hi = v['ranges']['J1']
    assert lo == pytest.approx(np.degrees(poses[:, 0].min()))


@pytest.mark.parametrize('params, text', [
    ({}, 'model_file'),
    ({'model_file': 'no/such.yaml'}, 'not found'),
    ({'model_file': MODEL, 'min_poses': -3}, 'min_poses'),
    ({'model_file': MODEL, 'target_std': '"{J9.a: 1}"'}, 'J9.a'),
])
def test_bad_parameters_exit_2(tmp_path, params, text):
    from ros_helpers import node_command
    p = subprocess.run(node_command(CAL, params), env=ros_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert text in p.stderr and 'Traceback' not in p.stderr


# ----- across processes -------------------------------------------------------------------
def _pose_msg(model, q):
    from sensor_msgs.msg import JointState
    return JointState(name=list(model.joint_names), position=[float(x) for x in q])


class Publisher:
    """Plays the recorder's part: latched poses and events."""

    def __init__(self, client, model):
        from std_msgs.msg import String
        from sensor_msgs.msg import JointState
        from rvcal_ros.nodes.common import QOS_LATCHED
        self.String, self.model, self.n = String, model, 0
        self.poses = client.publisher(JointState, '/rvcal/poses', QOS_LATCHED)
        self.events = client.publisher(String, '/rvcal/events', QOS_LATCHED)

    def capture(self, q):
        self.poses.publish(_pose_msg(self.model, q))
        self.event({'event': 'capture', 'index': self.n})
        self.n += 1

    def event(self, e):
        self.events.publish(self.String(data=json.dumps(e)))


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
    assert data['poses']['total'] == len(q)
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
            assert c.wait_for_subscriber(pub.poses) and c.wait_for_subscriber(pub.events)
            for q in poses[:3]:
                pub.capture(q)
            kv = _wait_status(c, status, lambda kv: kv['poses'] == '3')
            assert kv['ready'] == 'false' and kv['std.J2.a'] == 'n/a'
            assert kv['_name'] == 'rvcal calibrator' and kv['_hw'] == model.name
            r = c.call_trigger('/rvcal/calibrate', 30)
            assert not r.success and 'too few' in r.message, r.message

            for q in poses[3:]:
                pub.capture(q)
            pub.capture(poses[0] + 0.05)           # a bad pose, then undone
            _wait_status(c, status, lambda kv: kv['poses'] == str(len(poses) + 1))
            pub.event({'event': 'discard', 'index': len(poses)})
            kv = _wait_status(c, status, lambda kv: kv['poses'] == str(len(poses)))
            assert kv['ready'] == 'true', kv
            assert float(kv['std.J2.a'].split()[0]) < 0.5
            assert kv['std.pivot.y'] == 'held'
            assert kv['range_deg.J1'] != 'n/a'
            if importlib.util.find_spec('rvcal_ros.planning.plan'):       # the planner's guidance
                assert len(kv['next_target_deg'].split()) == model.n_joints
                assert 'uncovered_deg.J1' in kv

            r = c.call_trigger('/rvcal/calibrate', 30)
            assert r.success, r.message
            assert r.message.startswith('rank 10/11')
            assert c.spin_until(lambda: bool(results), 10)
            data, ref = _check_result(results[-1].data, model, poses)
            names = [f'calibrated.{n}' for n in model.free]
            got = _get_params(c, names)
            want = [ref.calibrated.get(n) for n in model.free]
            assert np.allclose(got, want, atol=1e-9, rtol=0)
            r2 = c.call_trigger('/rvcal/calibrate', 30)
            assert r2.success
        files = sorted(log_dir.glob(f'*_{model.name}_result*.yaml'))
        assert len(files) == 2                      # never overwritten
        assert yaml.safe_load(files[0].read_text())['rvcal_result'] == 1
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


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
        c.spin_for(0.2)
        proc = start_node(CAL, {'model_file': MODEL, 'log_dir': str(tmp_path)}, tmp_path,
                          ros_env(tmp_path))
        try:
            status = _status(c)
            results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
            kv = _wait_status(c, status, lambda kv: kv['event_messages'] == str(pub.n + 4)
                              and kv['pose_messages'] == str(len(poses) + 3), 20)
            assert kv['poses'] == str(len(poses))
            r = c.call_trigger('/rvcal/calibrate', 30)
            assert r.success, r.message
            assert c.spin_until(lambda: bool(results), 10)
            _check_result(results[-1].data, model, poses)
        finally:
            assert stop(proc) == 0, node_log(proc)[-2000:]
