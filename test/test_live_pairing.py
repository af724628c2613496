"""
The calibrator's pairing of poses and measurements, and a laser tracer end to end.

Real node processes (ros_helpers); the recorder's part played by the test (pairing) or
the real recorder with the simulated tracer (``rvcal_sim_arm``, Range).
"""
import json

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState, Range
from std_msgs.msg import String

from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_RESULT, QOS_STATUS

from instrument_helpers import instrument_model
from ros_helpers import RosClient, node_log, start_node, stop
from test_live_instruments import HOLD_S, RATE, WINDOW, Rig, set_param

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live


# ============================================================================ pairing
def _calibrator(tmp_path, model):
    """Start the calibrator node on ``model``, its results under tmp_path/results."""
    return start_node('rvcal_ros.nodes.calibrator',
                      {'model_file': model, 'log_dir': str(tmp_path / 'results')}, tmp_path,
                      name='cal')


def _instrument_nodes(tmp_path, model, seed):
    """Start the simulated arm with its instrument, the recorder and the calibrator."""
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': model, 'rate_hz': RATE, 'n_poses': 40, 'hold_s': HOLD_S,
                      'seed': seed, 'speed_deg_s': 120.0}, tmp_path)
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': model, 'log_dir': str(tmp_path / 'rec'),
                      'still_window_s': WINDOW, 'stale_s': 0.5}, tmp_path, name='rec')
    return sim, rec, _calibrator(tmp_path, model)


def _status_says(status, key, value) -> bool:
    """Tell whether the latest calibrator status has ``key`` = ``value``."""
    return any(kv.key == key and kv.value == str(value)
               for m in status[-1:] for st in m.status for kv in st.values)


class Feed:
    """Plays a recorder with an instrument: poses, capture events and measurements."""

    def __init__(self, c, session, instrument=True):
        self.c, self.session, self.n, self.t = c, session, 0, 1_700_000_000 * 10**9
        self.poses = c.publisher(JointState, '/rvcal/poses', QOS_LATCHED)
        self.events = c.publisher(String, '/rvcal/events', QOS_LATCHED)
        self.meas = (c.publisher(PointStamped, '/rvcal/measurements', QOS_LATCHED)
                     if instrument else None)
        for p in (self.poses, self.events, self.meas):
            assert p is None or c.wait_for_subscriber(p)
        self.event({'event': 'session_start', 'recorder': '/rvcal/recorder', 'setup': ''})

    def event(self, e):
        self.events.publish(String(data=json.dumps({**e, 'session': self.session})))

    def measurement(self, stamp, v_mm):
        m = PointStamped()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
        m.point.x, m.point.y, m.point.z = (float(x) / 1000.0 for x in v_mm)
        self.meas.publish(m)

    def capture(self, q, v_mm, role='calibrate', measure=True):
        self.t += 10**9
        p = JointState(name=[f'J{i + 1}' for i in range(len(q))],
                       position=[float(x) for x in q])
        p.header.stamp.sec, p.header.stamp.nanosec = divmod(self.t, 10**9)
        self.poses.publish(p)
        if measure:
            self.measurement(self.t, v_mm)
        self.event({'event': 'capture', 'index': self.n, 'stamp_ns': self.t, 'setup': '',
                    'samples': 30, 'role': role})
        self.n += 1
        return self.t


def test_the_calibrator_pairs_poses_and_measurements_by_stamp(tmp_path):
    from rvcal_ros.simulate import simulate_session
    model_file = instrument_model(tmp_path, 'point', sigma_mm=0.05)
    model = load_model(model_file)
    sim = simulate_session(model, 16, seed=11, rate_hz=20.0, hold_s=0.5)
    q, V = sim.hold_means(), sim.values
    cal = _calibrator(tmp_path, model_file)
    try:
        with RosClient('pairing') as c:
            assert c.wait_for_service('/rvcal/calibrate', timeout=30.0), node_log(cal)
            status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
            feed = Feed(c, '20260101-000000_pairing')
            for i in range(14):
                feed.capture(q[i], V[i])
            # a pose whose measurement is late: waited for, then used
            late = feed.capture(q[14], V[14], measure=False)

            def count(n):
                return _status_says(status, 'measurement_messages', n)
            assert c.spin_until(lambda: count(14) and _status_says(status, 'poses', 15), 20.0)
            future = c.call_async('/rvcal/calibrate')
            c.spin_for(1.0)
            assert not future.done()
            feed.measurement(late, V[14])
            assert c.spin_until(future.done, 30.0)
            r = future.result()
            assert r.success and 'poses 15/15 used' in r.message, r.message
            want = calibrate(model, q[:15], values=V[:15])
            assert 'residual RMS' in r.message
            # a pose whose measurement never comes: refused as a pose that never came
            feed.capture(q[15], V[15], measure=False)
            assert c.spin_until(lambda: count(15) and _status_says(status, 'poses', 16), 20.0)
            r = c.call_trigger('/rvcal/calibrate', 30.0)
            assert not r.success
            assert r.message.startswith('the measurement of pose 15 has not arrived on '
                                        '/rvcal/measurements in 3 s, though its pose has')
            # two for one stamp: that pose is skipped, as the session reader skips it
            feed.measurement(feed.t, V[15])
            feed.measurement(feed.t, V[15] + 1.0)
            assert c.spin_until(lambda: count(17), 20.0)
            r = c.call_trigger('/rvcal/calibrate', 30.0)
            assert r.success and 'poses 15/15 used' in r.message and '1 skipped' in \
                r.message, r.message
            results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
            assert c.spin_until(lambda: results, 10.0)
            data = yaml.safe_load(results[-1].data)
            assert data['poses']['total'] == 16
            for name, p in data['parameters'].items():
                assert p['calibrated'] == pytest.approx(want.calibrated.get(name), abs=1e-6)
    finally:
        assert stop(cal) == 0, node_log(cal)[-3000:]


# ============================================================================ distance
def test_a_laser_tracer_session_through_the_services(tmp_path):
    """A distance instrument (Range) captured, paired and verified live, end to end."""
    model = instrument_model(tmp_path, 'distance', sigma_mm=0.05)
    sim, rec, cal = _instrument_nodes(tmp_path, model, seed=9)
    try:
        with RosClient('tracer') as c:
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            r = Rig(c, tmp_path, model, sim, rec, Range)
            meas = r.meas
            for i in range(15):
                if i == 12:
                    set_param(c, '/rvcal/recorder', 'role', 'verify')
                got = r.capture_in_hold()
                assert got.success, got.message
            assert c.spin_until(lambda: len(meas) == len(r.poses) == 15, 15.0)
            for m, p in zip(meas, r.poses):
                assert m.header.stamp == p.header.stamp and 50.0 < m.range * 1000 < 1500
                assert m.radiation_type == Range.INFRARED       # the input's other fields
            res = c.call_trigger('/rvcal/calibrate', timeout=60.0)
            assert res.success, res.message + node_log(cal)[-3000:]
            assert 'poses 12/12 used' in res.message
            assert '; verify: 3 poses kept out of the fit' in res.message
            assert c.spin_until(lambda: r.results, 15.0)
            ver = yaml.safe_load(r.results[-1].data)['verify']
            assert ver['indices'] == [12, 13, 14] and ver['rms_axis_mm'] is None
            assert ver['rms_mm'] < 2.5 * ver['predicted_rms_mm']
            assert ver['rms_mm'] < 0.2 * ver['nominal_rms_mm']
    finally:
        for p in (sim, rec, cal):
            assert stop(p) == 0, node_log(p)[-3000:]


def test_verify_captures_of_a_fixed_ball_bar_are_kept_out_and_reported(tmp_path):
    from rvcal_ros.estimation.calibrate import instrument_baseline
    from rvcal_ros.estimation.verify import held_out
    from rvcal_ros.simulate import simulate_session
    from ros_helpers import MODEL
    model = load_model(MODEL)
    sim = simulate_session(model, 16, seed=4, rate_hz=20.0, hold_s=0.5)
    q = sim.hold_means()
    cal = _calibrator(tmp_path, MODEL)
    try:
        with RosClient('ballbar_verify') as c:
            assert c.wait_for_service('/rvcal/calibrate', timeout=30.0), node_log(cal)
            results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
            status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
            feed = Feed(c, '20260101-000000_ballbar', instrument=False)
            for i in range(16):
                feed.capture(q[i], None, role='verify' if i in (3, 9, 15) else 'calibrate',
                             measure=False)
            assert c.spin_until(lambda: _status_says(status, 'poses', 16), 20.0)
            r = c.call_trigger('/rvcal/calibrate', 60.0)
            assert r.success, r.message
            assert 'poses 13/13 used' in r.message and '; verify: 3 poses' in r.message
            assert c.spin_until(lambda: results, 10.0)
            data = yaml.safe_load(results[-1].data)
            fit = [i for i in range(16) if i not in (3, 9, 15)]
            res = calibrate(model, q[fit])
            want = held_out(res, q[[3, 9, 15]],
                            baseline=instrument_baseline(model, q[fit])[0])
            ver = data['verify']
            assert ver['indices'] == [3, 9, 15] and data['poses']['total'] == 16
            for k in ('rms_mm', 'max_mm', 'nominal_rms_mm', 'predicted_rms_mm'):
                assert ver[k] == pytest.approx(want[k], abs=1e-4), k
            for name, p in data['parameters'].items():
                assert p['calibrated'] == pytest.approx(res.calibrated.get(name), abs=1e-6)
            # every capture a verify one: nothing to fit, said so
            feed2 = Feed(c, '20260101-000001_ballbar', instrument=False)
            for i in range(3):
                feed2.capture(q[i], None, role='verify', measure=False)
            assert c.spin_until(lambda: _status_says(status, 'session', feed2.session)
                                and _status_says(status, 'poses', 3), 20.0)
            r = c.call_trigger('/rvcal/calibrate', 60.0)
            assert not r.success
            assert r.message == ('no poses to calibrate from: all 3 usable captures are '
                                 'verify captures (role verify)')
    finally:
        assert stop(cal) == 0, node_log(cal)[-3000:]


class LateFeed(Feed):
    """A Feed whose events are held back until sent by hand."""

    def __init__(self, *args, **kw):
        self.held = []
        super().__init__(*args, **kw)

    def event(self, e):
        self.held.append(e)


def test_capture_events_that_come_after_their_poses_are_waited_for(tmp_path):
    """
    The poses are here, their capture events not yet: the calibration waits for them.

    Without the wait, the poses have no session and no role; taken in arrival order,
    the verify captures were fitted ("poses 16/16 used").
    """
    from rvcal_ros.simulate import simulate_session
    from ros_helpers import MODEL
    model = load_model(MODEL)
    q = simulate_session(model, 16, seed=4, rate_hz=20.0, hold_s=0.5).hold_means()
    verify = (3, 9, 15)
    cal = _calibrator(tmp_path, MODEL)
    try:
        with RosClient('events_late') as c:
            assert c.wait_for_service('/rvcal/calibrate', timeout=30.0), node_log(cal)
            status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
            feed = LateFeed(c, '20260101-000000_late', instrument=False)
            for i in range(16):
                feed.capture(q[i], None, role='verify' if i in verify else 'calibrate',
                             measure=False)
            # the poses, in arrival order
            assert c.spin_until(lambda: _status_says(status, 'poses', 16), 20.0)
            future = c.call_async('/rvcal/calibrate')
            for e in feed.held:         # session_start and the captures, only now
                Feed.event(feed, e)
            assert c.spin_until(future.done, 60.0)
            r = future.result()
            assert r.success, r.message
            assert 'poses 13/13 used' in r.message and '; verify: 3 poses' in r.message
            assert f'session {feed.session}' in r.message
    finally:
        assert stop(cal) == 0, node_log(cal)[-3000:]


# ============================================================================ bad start
@pytest.mark.parametrize('params, text', [
    ({'measurement_still_mm': 0.0}, 'measurement_still_mm'),
    ({'role': 'test'}, "'calibrate' or 'verify'"),
    ({'no_topic': True}, 'needs measurement.topic'),
])
def test_bad_instrument_parameters_exit_2_in_one_line(tmp_path, params, text):
    import subprocess

    from rvcal_ros.model.robot import model_from_dict
    from ros_helpers import node_command, ros_env
    model = instrument_model(tmp_path, 'point')
    if params.pop('no_topic', False):
        d = load_model(model).to_dict()
        del d['measurement']['topic']
        (tmp_path / 'no_topic.yaml').write_text(model_from_dict(d).to_yaml())
        model = str(tmp_path / 'no_topic.yaml')
    p = subprocess.run(node_command('rvcal_ros.nodes.recorder', {
        'model_file': model, 'log_dir': str(tmp_path / 'rec'), **params}),
        env=ros_env(tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and text in lines[0], p.stderr


# ============================================================================ demo
def test_demo_with_a_laser_tracker_ends_with_its_verify_captures(tmp_path):
    import subprocess
    import sys

    from ros_helpers import DOMAIN_ID, REPO, ros_env
    p = subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'demo', '--measure', 'point',
                        '--poses', '12', '--out', str(tmp_path / 'demo'), '--domain-id',
                        str(DOMAIN_ID)], cwd=REPO, env=ros_env(tmp_path), capture_output=True,
                       text=True, timeout=400)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    out = p.stdout
    assert 'pose 17/17 captured: ' in out and out.count(', role verify') == 5
    assert 'poses 12/12 used' in out
    # rvcal calibrate on its log (the measurements read back, verify captures kept out)
    assert 'offline calibration of the session log: max difference' in out
    line = next(x for x in out.splitlines() if x.startswith('verify captures: 5 poses'))
    realised = float(line.split('realised ')[1].split()[0])
    nominal = float(line.split('nominal robot ')[1].split()[0])
    assert realised < 0.2 * nominal
    assert (tmp_path / 'demo' / 'model_point.yaml').is_file()


# ============================================================================ parity
def test_a_tracker_session_calibrates_live_as_offline(tmp_path):
    """The calibration through the service equals ``rvcal calibrate`` on the session log."""
    from ros_helpers import calibrate_offline, result_of_reply
    model = instrument_model(tmp_path, 'point', sigma_mm=0.05)
    sim, rec, cal = _instrument_nodes(tmp_path, model, seed=13)
    procs = [sim, rec, cal]
    try:
        with RosClient('parity') as c:
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            r = Rig(c, tmp_path, model, sim, rec)
            for _ in range(8):
                got = r.capture_in_hold()
                assert got.success, got.message
            # and two verify captures: kept out of the fit live and offline alike
            set_param(c, '/rvcal/recorder', 'role', 'verify')
            for _ in range(2):
                got = r.capture_in_hold()
                assert got.success and got.message.endswith(', role verify'), got.message
            assert c.spin_until(lambda: len(r.meas) == len(r.poses) == 10, 15.0)
            reply = c.call_trigger('/rvcal/calibrate', timeout=60.0)
            assert reply.success, reply.message
        assert stop(rec) == 0, node_log(rec)[-3000:]
        (session,) = (tmp_path / 'rec').iterdir()
        rc, err, off = calibrate_offline(session, model, tmp_path)
        assert rc == 0, err
        live = result_of_reply(reply.message)
        assert live['poses'] == off['poses'] and live['poses']['used'] == 8
        assert live['parameters'] == off['parameters']
        assert live['residuals_mm'] == off['residuals_mm']
        assert live['accuracy']['position_rms_mm'] == off['accuracy']['position_rms_mm']
        assert live['verify'] == off['verify'] and off['verify']['poses'] == 2
    finally:
        for p in procs:
            if p.poll() is None:
                assert stop(p) == 0, node_log(p)[-3000:]
