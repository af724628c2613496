"""
Live sessions through the real recorder and calibrator, replayed offline.

Each test runs the recorder and the calibrator as processes (under /rvcal, fed on a
JointState topic of its own), feeds the recorder JointStates, captures and calibrates
through their services, then runs ``rvcal calibrate`` on the session log the recorder
wrote and checks that it answers as the live calibrator did (the same poses and
parameters, or the same refusal).
"""
import json
import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rvcal_ros.model import load_model
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_STATUS, QOS_STREAM
from rvcal_ros.simulate import simulate_session

from ros_helpers import (MODEL, REPO, JointFeeder, RosClient, assert_offline_agrees, delivered,
                         node_log, start_node, stop)

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

WINDOW = 0.3
LAG = 0.5
CELLS = str(REPO / 'config' / 'rv3aj_paper_cells.yaml')


NS = '/rvcal'           # where rvcal calibrate looks for the poses and events


def _start(tmp, joints, module, params, name):
    return start_node(f'rvcal_ros.nodes.{module}', params, tmp, name=name,
                      ros_args=['-r', f'/joint_states:={joints}'])


def recorder(tmp, joints, model=MODEL, **extra):
    return _start(tmp, joints, 'recorder', {
        'model_file': model, 'log_dir': str(tmp / 'rec'), 'still_window_s': WINDOW,
        'still_tolerance_deg': 0.1, 'stale_s': 0.5, **extra}, 'rec')


def calibrator(tmp, joints, model=MODEL, **extra):
    return _start(tmp, joints, 'calibrator',
                  {'model_file': model, 'log_dir': str(tmp / 'results'), **extra}, 'cal')


def statuses(got, name):
    out = []
    for m in list(got):
        for st in m.status:
            if st.name == name:
                out.append({**{kv.key: kv.value for kv in st.values}, 'message': st.message})
    return out


def cal_status(c, got, pred, timeout=30.0):
    ok = c.spin_until(lambda: any(pred(v) for v in statuses(got, 'rvcal calibrator')[-1:]),
                      timeout)
    assert ok, statuses(got, 'rvcal calibrator')[-1:]
    return statuses(got, 'rvcal calibrator')[-1]


def capture(c, timeout=10.0):
    """Capture until the recorder says yes (the feeder's new pose fills the window)."""
    deadline = time.monotonic() + timeout
    while True:
        r = c.call_trigger(f'{NS}/capture')
        if r.success or time.monotonic() > deadline:
            return r
        c.spin_for(0.2)


def session_of(tmp):
    (folder,) = (tmp / 'rec').iterdir()
    return folder


def stop_all(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            assert stop(p) == 0, node_log(p)[-3000:]


def kill_left(*procs):
    """Kill the node processes still running (a test that failed before stop_all)."""
    for p in procs:
        if p.poll() is None:
            p.kill()


def offline_agrees(reply, tmp):
    """Check that rvcal calibrate of the recorder's session answers as ``reply``: its folder."""
    session = session_of(tmp)
    assert_offline_agrees(reply, session, MODEL, tmp, session_id=session.name)
    return session


@pytest.fixture(scope='module')
def holds():
    model = load_model(MODEL)
    return np.degrees(simulate_session(model, 16, seed=4, rate_hz=20.0,
                                       hold_s=0.5).hold_means())


def _feeding(c, joints, q_deg, rec, cal):
    """
    Collect the status, and feed ``joints`` at q_deg once both nodes serve: (status, feeder).

    The feeder's JointStates carry 0.003 deg of noise.
    """
    status = c.collect(DiagnosticArray, f'{NS}/status', QOS_STATUS)
    feeder = JointFeeder(c, q_deg, noise_deg=0.003, topic=joints)
    assert c.wait_for_service(f'{NS}/capture'), node_log(rec)
    assert c.wait_for_service(f'{NS}/calibrate'), node_log(cal)
    feeder.start()
    return status, feeder


def _feed_and_capture(c, feeder, q_deg, names):
    feeder.q_deg = dict(zip(names, q_deg))
    delivered(c, feeder, WINDOW + LAG)         # a window of the new pose sent
    r = capture(c)
    assert r.success, r.message
    return r


# ============================================================================ item 12
def test_setup_b_on_the_one_placement_model_is_refused_and_live_equals_offline(
        tmp_path, holds):
    """
    The shipped one-placement model and ``ros2 param set /rvcal/recorder setup B``.

    (The recorder took it, stored captures 8-15 with setup B, and the calibrator fitted
    two placements to one pivot: "rank 10/11, poses 16/16 used", where the offline
    calibration of the same session refused.) The set is refused; every capture keeps
    setup ''; the live calibration and ``rvcal calibrate`` on the session log agree.
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    joints = '/p12/joint_states'
    names = load_model(MODEL).joint_names
    rec = recorder(tmp_path, joints)
    cal = calibrator(tmp_path, joints)
    try:
        with RosClient('p12') as c:
            status, feeder = _feeding(c, joints, dict(zip(names, holds[0])), rec, cal)
            for k, q in enumerate(holds):
                if k == 8:
                    cli = c.node.create_client(SetParameters, f'{NS}/recorder/set_parameters')
                    assert c.spin_until(cli.service_is_ready, 15)
                    fut = cli.call_async(SetParameters.Request(parameters=[
                        Parameter('setup', value='B').to_parameter_msg()]))
                    assert c.spin_until(fut.done, 10)
                    res = fut.result().results[0]
                    assert not res.successful
                    assert ("setup 'B' is not in model 'rv3aj_paper' (it has one unnamed "
                            "placement)") in res.reason, res.reason
                r = _feed_and_capture(c, feeder, q, names)
                assert r.message.startswith(f'pose {k} captured') and 'setup' not in r.message
            cal_status(c, status, lambda v: v.get('poses') == '16')
            r = c.call_trigger(f'{NS}/calibrate', 60)
            assert r.success and 'poses 16/16 used' in r.message, r.message
            feeder.close()
        stop_all(rec, cal)
        session = offline_agrees(r, tmp_path)
        poses = [json.loads(e) for e in _events(session) if '"capture"' in e]
        assert len(poses) == 16 and {p['setup'] for p in poses} == {''}
    finally:
        kill_left(rec, cal)


def test_a_capture_of_a_setup_the_calibrators_model_lacks_is_refused_as_offline(
        tmp_path, holds):
    """
    A recorder with another model (three placements, setup B) and the one-placement one.

    The calibrator refuses the captures of setup 'B' with the offline reader's words
    (it used to take any setup for a one-placement model and calibrate); ``rvcal
    calibrate`` of the log with the one-placement model refuses the same way.
    """
    joints = '/p12b/joint_states'
    names = load_model(MODEL).joint_names
    rec = recorder(tmp_path, joints, model=CELLS, setup='B')
    cal = calibrator(tmp_path, joints)
    try:
        with RosClient('p12b') as c:
            status, feeder = _feeding(c, joints, dict(zip(names, holds[0])), rec, cal)
            for q in holds[:12]:
                r = _feed_and_capture(c, feeder, q, names)
                assert r.message.endswith('setup B'), r.message
            v = cal_status(c, status, lambda v: 'setup_problem' in v
                           and v.get('session_size') == '12')
            why = "setup 'B' used by a capture in session"
            assert v['setup_problem'].startswith(why), v
            r = c.call_trigger(f'{NS}/calibrate', 60)
            assert not r.success and r.message.startswith(why), r.message
            assert "is not in model 'rv3aj_paper'" in r.message, r.message
            feeder.close()
        stop_all(rec, cal)
        assert not list((tmp_path / 'results').glob('*.yaml'))
        offline_agrees(r, tmp_path)
    finally:
        kill_left(rec, cal)


# ============================================================================ reset
def test_a_session_finished_by_reset_calibrates_offline_as_it_did_live(tmp_path, holds):
    """
    Capture, calibrate live, reset: ``rvcal calibrate OLD`` gives the live result.

    (The recorder writes its reset event into the session it finishes, and the reader
    applied it as "empty the list": 0 poses offline.) The reset reply names what the
    finished session kept and the new one.
    """
    joints = '/rst/joint_states'
    names = load_model(MODEL).joint_names
    rec = recorder(tmp_path, joints)
    cal = calibrator(tmp_path, joints)
    try:
        with RosClient('rst') as c:
            status, feeder = _feeding(c, joints, dict(zip(names, holds[0])), rec, cal)
            for q in holds[:13]:
                _feed_and_capture(c, feeder, q, names)
            assert c.call_trigger(f'{NS}/discard_last').success     # pose 12 discarded
            cal_status(c, status, lambda v: v.get('poses') == '12')
            r = c.call_trigger(f'{NS}/calibrate', 60)
            assert r.success and 'poses 12/12 used' in r.message, r.message
            (old,) = (tmp_path / 'rec').iterdir()
            reset = c.call_trigger(f'{NS}/reset')
            assert reset.success, reset.message
            new = [f for f in (tmp_path / 'rec').iterdir() if f != old]
            assert len(new) == 1
            assert reset.message.startswith(f'session {old.name} finished with 12 poses; '
                                            f'new session {new[0].name}'), reset.message
            # live, nothing is left to calibrate in the new session
            cal_status(c, status, lambda v: v.get('session') == new[0].name
                       and v.get('poses') == '0')
            feeder.close()
        stop_all(rec, cal)
        assert_offline_agrees(r, old, MODEL, tmp_path, session_id=old.name)
        # table and info --model read the same 12 poses (they read 0)
        run = [sys.executable, '-m', 'rvcal_ros.cli']
        p = subprocess.run(run + ['info', str(old), '--model', MODEL], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 0 and '12 poses captured from /rvcal/poses' in p.stdout, p
        assert f'recorder session: {old.name}; finished by a reset with 12 poses' in p.stdout
        table = tmp_path / 'old.csv'
        p = subprocess.run(run + ['table', str(old), '--model', MODEL, '--out', str(table)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0 and len(table.read_text().splitlines()) == 1 + 12, p.stderr
    finally:
        kill_left(rec, cal)


# ============================================================================ clock
def test_a_clock_that_goes_back_keeps_every_pose_and_the_newest_session(tmp_path):
    """
    The joint states' clock restarts (the same stamps again); /clock goes back, then a reset.

    Two captures whose newest samples carry the same stamp: the calibrator used to take
    the first pose for both (the session reader, by position, takes each its own). After
    /clock went back from 1000 s to 10 s a reset's new session started "earlier" by the
    node clock: the calibrator kept following the old session. The events' wall clock
    orders the sessions.
    """
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    joints = '/jump/joint_states'
    model = load_model(MODEL)
    names = model.joint_names
    rec = recorder(tmp_path, joints, use_sim_time=True, stale_s=30.0)
    cal = calibrator(tmp_path, joints, use_sim_time=True)
    try:
        with RosClient('jump') as c:
            status = c.collect(DiagnosticArray, f'{NS}/status', QOS_STATUS)
            events = c.collect(String, f'{NS}/events', QOS_LATCHED)
            clock = c.publisher(Clock, '/clock', QOS_STATUS)
            sim = {'t': 1000 * 10**9}
            stopped = threading.Event()

            def tick():
                while not stopped.is_set():
                    s, n = divmod(sim['t'], 10**9)
                    try:
                        clock.publish(Clock(clock=Time(sec=s, nanosec=n)))
                    except Exception:  # noqa: BLE001 - the client closed
                        return
                    sim['t'] += 10_000_000
                    stopped.wait(0.01)
            threading.Thread(target=tick, daemon=True).start()
            pub = c.publisher(JointState, joints, QOS_STREAM)
            assert c.wait_for_service(f'{NS}/capture'), node_log(rec)
            assert c.wait_for_subscriber(pub)

            def burst(q_deg):
                """Publish the same 150 stamps (5 ms apart) each time, then nothing."""
                from rvcal_ros.bag.cdr import encode_joint_state
                for k in range(150):
                    pub.publish(encode_joint_state(500 * 10**9 + k * 5_000_000, names,
                                                   np.radians(q_deg)))
                    time.sleep(0.002)
                c.spin_for(0.5)
            P = [np.array([10.0, 20.0, 30.0, -15.0, 5.5]) + 7.0 * k for k in range(3)]
            burst(P[0])
            r1 = capture(c)
            assert r1.success, r1.message
            burst(P[1])
            r2 = capture(c)
            assert r2.success and r2.message.startswith('pose 1'), r2.message
            caps = lambda: [json.loads(e.data) for e in events     # noqa: E731
                            if json.loads(e.data)['event'] == 'capture']
            assert c.spin_until(lambda: len(caps()) == 2)
            assert caps()[0]['stamp_ns'] == caps()[1]['stamp_ns']     # the same stamp
            v = cal_status(c, status, lambda v: v.get('poses') == '2')
            assert v['range_deg.J1'] == f'{P[0][0]:.2f} .. {P[1][0]:.2f}', v
            first = caps()[0]['session']
            # the log as it stands (unfinished, as after a SIGKILL): what rvcal reads
            snapshot = tmp_path / 'first_session'
            shutil.copytree(tmp_path / 'rec' / first, snapshot)
            sim['t'] = 10 * 10**9                                   # /clock goes back
            c.spin_for(0.5)
            assert c.call_trigger(f'{NS}/reset').success
            burst(P[2])
            r3 = capture(c)
            assert r3.success and r3.message.startswith('pose 0'), r3.message
            assert c.spin_until(lambda: len(caps()) == 3)
            second = caps()[2]['session']
            assert second != first
            v = cal_status(c, status, lambda v: v.get('session') == second
                           and v.get('session_size') == '1', 15.0)
            assert v['poses'] == '1' and v['range_deg.J1'] == f'{P[2][0]:.2f} .. ' \
                f'{P[2][0]:.2f}', v
            stopped.set()
        stop_all(rec, cal)
        from rvcal_ros.bag import read_captured_poses
        got = read_captured_poses(snapshot)
        assert np.allclose(np.degrees(got.positions[:, 0]), [P[0][0], P[1][0]], atol=1e-6)
    finally:
        kill_left(rec, cal)


# ============================================================================ helpers
def _events(session):
    from rvcal_ros.bag import iter_messages
    from rvcal_ros.bag.cdr import decode_string
    return [decode_string(d) for t, *_, d in iter_messages(session) if t == f'{NS}/events']


def test_a_pose_naming_a_joint_twice_is_skipped_offline_as_live(tmp_path):
    """The session reader skips it (it took the first value) as the live calibrator does."""
    from rvcal_ros.bag import JOINT_STATE, STRING, SessionWriter, read_captured_poses
    from rvcal_ros.bag.cdr import encode_joint_state, encode_string
    from rvcal_ros.nodes.calibrator import pose_from_message
    names = ['J1', 'J2', 'J3', 'J4', 'J5', 'J1']
    values = [0.1, 0.2, 0.3, 0.4, 0.5, 0.9]
    w = SessionWriter(tmp_path / 's', metadata={})
    w.add_topic('/rvcal/poses', JOINT_STATE, 'reliable_transient_local', 10)
    w.add_topic('/rvcal/events', STRING, 'reliable_transient_local', 10)
    for k in range(2):
        w.write('/rvcal/poses', encode_joint_state(k + 1, names if k else names[:5],
                                                   values if k else values[:5]), 10 + 2 * k)
        w.write('/rvcal/events', encode_string(json.dumps(
            {'event': 'capture', 'index': k})), 11 + 2 * k)
    w.close()
    got = read_captured_poses(tmp_path / 's', joints=names[:5])
    _, why = pose_from_message(names, values, names[:5])
    assert got.list_indices == [0] and got.skipped == [(1, why)] == [(1, 'duplicate_joint J1')]
