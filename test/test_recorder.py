"""Recorder node across processes: real services, topics and session logs.

One recorder process serves the tests in order (they build on each other's state);
the last tests stop it (SIGTERM), then kill and restart others on a second log folder.
"""
import hashlib
import json
import re
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvcal_ros.bag import iter_messages, read_captured_poses, repair
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_STATUS
from ros_helpers import MODEL, JointFeeder, RosClient, node_log, start_node, stop

WINDOW = 0.3
POSE = {'J1': 10.0, 'J2': 20.0, 'J3': 30.0, 'J4': -15.0, 'J5': 5.5}
NOISE = 0.01
RECORDER = 'rvcal_ros.nodes.recorder'


def params(log_dir, **extra):
    return {'model_file': MODEL, 'log_dir': str(log_dir), 'still_window_s': WINDOW,
            'still_tolerance_deg': 0.1, 'stale_s': 0.5, 'still_timeout_s': 0.0, **extra}


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('recorder')
    proc = start_node(RECORDER, params(tmp / 'sessions'), tmp)
    with RosClient() as c:
        assert c.wait_for_service('/rvcal/capture'), node_log(proc)
        r = SimpleNamespace(proc=proc, c=c, tmp=tmp, log=tmp / 'sessions',
                            poses=c.collect(JointState, '/rvcal/poses', QOS_LATCHED),
                            events=c.collect(String, '/rvcal/events', QOS_LATCHED),
                            status=c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS),
                            feeder=JointFeeder(c, dict(POSE), noise_deg=NOISE))
        assert c.wait_for_subscriber(r.feeder.pub)
        yield r
        r.feeder.close()
    if proc.poll() is None:
        stop(proc)


LAG = 0.5      # slack for delivery lag on a loaded 2-core machine (seen: up to 0.8 s)


def still(rig, seconds=WINDOW + LAG):
    rig.feeder.q_deg, rig.feeder.names, rig.feeder.nan = dict(POSE), None, set()
    rig.feeder.start()
    rig.c.spin_for(seconds)          # let a full still window of samples arrive


def capture(rig):
    return rig.c.call_trigger('/rvcal/capture')


def recorder_status(rig):
    return [m for m in rig.status if m.status and m.status[0].name == '/rvcal/recorder']


def _receiving(rig, log_dir, not_in=None) -> bool:
    """A recorder logging into log_dir (not into folder not_in) reports received
    JointState messages."""
    for m in recorder_status(rig):
        kv = {v.key: v.value for v in m.status[0].values}
        path = kv.get('log_path', '')
        if path.startswith(str(log_dir)) and (not_in is None or path != str(not_in)) \
                and int(kv.get('messages_received', 0)) > 0:
            return True
    return False


def events(rig):
    return [json.loads(m.data) for m in rig.events]


def test_capture_before_any_data_is_refused(rig):
    r = capture(rig)
    assert not r.success and 'no data yet' in r.message


def test_still_pose_is_captured_as_the_average(rig):
    still(rig)
    r = capture(rig)
    assert r.success, r.message
    m = re.match(r'pose 0 captured: (.*) deg \((\d+) samples\)', r.message)
    assert m, r.message
    k = int(m.group(2))
    assert k >= 0.6 * 200 * WINDOW
    assert rig.c.spin_until(lambda: len(rig.poses) == 1)
    pose = rig.poses[0]
    assert list(pose.name) == list(POSE)
    got = np.degrees(pose.position)
    assert np.allclose(got, list(POSE.values()), atol=5 * NOISE / np.sqrt(k)), got
    shown = dict(kv.split('=') for kv in m.group(1).split())
    assert np.allclose([float(shown[n]) for n in POSE], got, atol=6e-4)
    assert rig.c.spin_until(lambda: len(rig.events) == 1)
    ev = events(rig)[0]
    assert ev['event'] == 'capture' and ev['index'] == 0 and ev['samples'] == k
    assert ev['positions_deg']['J4'] == pytest.approx(got[3], abs=1e-5)


def test_capture_while_moving_is_refused_naming_the_joint(rig):
    rig.feeder.q_deg = lambda t: {**POSE, 'J2': 20.0 + 3.0 * (t % 10)}   # 3 deg/s
    rig.c.spin_for(WINDOW + LAG)
    r = capture(rig)
    assert not r.success
    m = re.match(rf'J2 moved (\d+\.\d+) deg in the last {WINDOW:g} s \(tolerance 0.1\)',
                 r.message)
    assert m, r.message
    assert 0.5 < float(m.group(1)) < 1.3
    still(rig)
    assert len(rig.poses) == 1


def test_joint_state_lacking_a_model_joint_is_refused(rig):
    rig.feeder.names = ['J1', 'J2', 'J3', 'J4', 'gripper']
    rig.c.spin_for(LAG)
    r = capture(rig)
    assert not r.success and 'J5' in r.message and 'lacks' in r.message, r.message
    still(rig)


def test_nan_messages_are_counted_not_fatal(rig):
    rig.feeder.nan = {'J3'}
    rig.c.spin_for(LAG)
    r = capture(rig)
    assert not r.success and 'non-finite' in r.message and 'J3' in r.message, r.message
    still(rig)
    assert capture(rig).success
    assert rig.proc.poll() is None

    def counted():
        for msg in recorder_status(rig)[-3:]:
            values = {kv.key: kv.value for kv in msg.status[0].values}
            if (int(values['malformed.nan']) > 0 and values['poses'] == '2'
                    and int(values['malformed.missing_joint']) > 0):
                return True
        return False
    assert rig.c.spin_until(counted, 5.0)
    values = {kv.key: kv.value for kv in recorder_status(rig)[-1].status[0].values}
    assert float(values['sample_rate_hz']) > 100
    assert values['log_path'].startswith(str(rig.log))


def test_stale_data_is_refused(rig):
    rig.feeder.stop()
    rig.c.spin_for(0.5 + LAG)
    r = capture(rig)
    assert not r.success and 'stale' in r.message, r.message
    still(rig)


def test_fifty_concurrent_captures_are_serialised_and_answered(rig):
    before = len(rig.poses)
    replies = rig.c.call_many('/rvcal/capture', 50)
    assert all(r.success for r in replies), [r.message for r in replies if not r.success]
    indices = sorted(int(r.message.split()[1]) for r in replies)
    assert indices == list(range(before, before + 50))
    assert rig.c.spin_until(lambda: len(rig.poses) == before + 50)
    q = np.degrees([p.position for p in rig.poses])
    assert np.allclose(q, list(POSE.values()), atol=0.01)


def test_discard_last_and_reset(rig):
    n = len(rig.poses)
    r = rig.c.call_trigger('/rvcal/discard_last')
    assert r.success and r.message.startswith(f'pose {n - 1} discarded'), r.message
    assert rig.c.spin_until(lambda: events(rig)[-1]['event'] == 'discard')
    assert events(rig)[-1]['index'] == n - 1
    r = rig.c.call_trigger('/rvcal/reset')
    assert r.success and 'reset' in r.message, r.message
    assert rig.c.spin_until(lambda: events(rig)[-1]['event'] == 'reset')
    assert len(list(rig.log.iterdir())) == 2
    r = capture(rig)
    assert r.success and r.message.startswith('pose 0 captured'), r.message
    assert rig.c.call_trigger('/rvcal/discard_last').success
    assert not rig.c.call_trigger('/rvcal/discard_last').success
    assert capture(rig).success


def test_late_subscriber_gets_every_pose_and_event(rig):
    assert rig.c.spin_until(lambda: len(rig.events) == len(rig.poses) + 3)
    with RosClient('late') as late:
        poses = late.collect(JointState, '/rvcal/poses', QOS_LATCHED)
        evs = late.collect(String, '/rvcal/events', QOS_LATCHED)
        assert late.spin_until(lambda: len(poses) == len(rig.poses)
                               and len(evs) == len(rig.events), 15.0)
        assert [e.data for e in evs] == [e.data for e in rig.events]


def test_sigterm_finishes_a_log_that_rosbags_opens(rig):
    from rosbags.highlevel import AnyReader
    assert stop(rig.proc) == 0, node_log(rig.proc)
    first, second = sorted(rig.log.iterdir())
    counts = {}
    for folder in (first, second):
        assert (folder / 'metadata.yaml').exists()
        with AnyReader([folder]) as reader:
            n = {c.topic: c.msgcount for c in reader.connections}
            counts[folder] = n
            conns = [c for c in reader.connections if c.topic == '/rvcal/poses']
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                assert list(msg.name) == list(POSE)
    # session 1: 2 + 50 captures, a discard, then the reset; session 2: 2 captures
    assert counts[first]['/rvcal/poses'] == 52 and counts[first]['/rvcal/events'] == 54
    assert counts[second]['/rvcal/poses'] == 2 and counts[second]['/rvcal/events'] == 3
    assert counts[first]['/joint_states'] > 500
    assert len(rig.poses) == 54
    assert read_captured_poses(second).positions.shape == (1, 5)


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.iterdir()):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


def test_settle_wait_sigkill_repair_and_restart(rig, tmp_path):
    from rosbags.highlevel import AnyReader
    log = tmp_path / 'sessions'
    if rig.proc.poll() is None:          # run alone: one /rvcal/capture server at a time
        stop(rig.proc)
    proc = start_node(RECORDER, params(log, still_timeout_s=3.0, stale_s=2.0), tmp_path, name='rec2')
    c = rig.c
    try:
        assert c.wait_for_service('/rvcal/capture'), node_log(proc)
        # this recorder receives the feeder's stream before the test asks anything
        still(rig)
        assert c.spin_until(lambda: _receiving(rig, log), 15.0), node_log(proc)
        # moving when asked: the capture waits until the arm settles
        rig.feeder.q_deg = lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 10)}
        c.spin_for(0.5)
        future = c._clients['/rvcal/capture'].call_async(Trigger.Request())
        c.spin_for(0.5)
        assert not future.done(), future.result().message
        rig.feeder.q_deg = dict(POSE)
        assert c.spin_until(future.done, 5.0)
        assert future.result().success, future.result().message
        assert c.call_trigger('/rvcal/capture').success
        assert c.call_trigger('/rvcal/capture').success
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        (folder,) = log.iterdir()
        assert not (folder / 'metadata.yaml').exists()
        topics = [m[0] for m in iter_messages(folder)]
        assert topics.count('/rvcal/poses') == 3 and topics.count('/joint_states') > 100
        assert read_captured_poses(folder).positions.shape == (3, 5)
        repair(folder)
        with AnyReader([folder]) as reader:
            n = {c_.topic: c_.msgcount for c_ in reader.connections}
        assert n['/rvcal/poses'] == 3
        digest = _digest(folder)
        # restarted mid-session: a new session folder, the old one untouched
        proc = start_node(RECORDER, params(log, still_timeout_s=3.0, stale_s=2.0), tmp_path, name='rec3')
        assert c.spin_until(lambda: _receiving(rig, log, not_in=folder), 15.0), \
            node_log(proc)
        assert len(list(log.iterdir())) == 2
        c.spin_for(WINDOW + LAG)
        r = c.call_trigger('/rvcal/capture', timeout=15.0)
        assert r.success and r.message.startswith('pose 0'), r.message
        assert stop(proc) == 0, node_log(proc)
        assert _digest(folder) == digest
        newest = max(log.iterdir(), key=lambda p: p.name)
        assert newest != folder and read_captured_poses(newest).positions.shape == (1, 5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
