"""`rvcal replay` across processes: recorded bytes, timing, latched session topics."""
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rvcal_ros.bag import SessionWriter, iter_messages
from rvcal_ros.bag.cdr import encode_joint_state, encode_string
from rvcal_ros.model import load_model
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_STREAM
from ros_helpers import MODEL, REPO, RosClient, ros_env

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

T0 = 1_760_000_000 * 10**9


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    """2 s of 200 Hz joint states, 3 poses + events in the middle."""
    path = tmp_path_factory.mktemp('replay') / 'session'
    names = load_model(MODEL).joint_names
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        w.add_topic('/rvcal/poses', 'sensor_msgs/msg/JointState', 'reliable_transient_local')
        w.add_topic('/rvcal/events', 'std_msgs/msg/String', 'reliable_transient_local')
        for k in range(400):
            t = T0 + k * 5_000_000
            w.write('/joint_states', encode_joint_state(t, names, np.full(5, k * 1e-3)), t, t)
            if k in (100, 200, 300):
                i = k // 100 - 1
                w.write('/rvcal/poses', encode_joint_state(t, names, np.full(5, i)), t, t)
                w.write('/rvcal/events', encode_string(json.dumps(
                    {'event': 'capture', 'index': i})), t, t)
    return path


def run_replay(tmp, *args, timeout=60):
    return subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'replay', *map(str, args)],
                          cwd=str(REPO), env=ros_env(tmp), capture_output=True, text=True,
                          timeout=timeout)


def test_replay_republishes_recorded_bytes_with_timing(session, tmp_path):
    recorded = [m[4] for m in iter_messages(session, ['/joint_states'])]
    with RosClient() as c:
        stamps = []
        states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
        c.node.create_subscription(JointState, '/joint_states',
                                   lambda m: stamps.append(time.monotonic()), QOS_STREAM)
        poses = c.collect(JointState, '/rvcal/poses', QOS_LATCHED)
        events = c.collect(String, '/rvcal/events', QOS_LATCHED)
        proc = subprocess.Popen(
            [sys.executable, '-m', 'rvcal_ros.cli', 'replay', str(session), '--rate', '2',
             '--start-delay', '15'], cwd=str(REPO), env=ros_env(tmp_path),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert c.spin_until(lambda: len(states) == len(recorded), 30.0), \
            f'{len(states)} of {len(recorded)}'
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert c.spin_until(lambda: len(poses) == 3 and len(events) == 3, 5.0)
    assert states == recorded                      # exact CDR bytes, in order
    span = stamps[-1] - stamps[0]
    assert 0.8 * 1.0 < span < 1.6, span            # 2 s recorded, at 2x
    assert [json.loads(e.data)['index'] for e in events] == [0, 1, 2]
    assert 'republished 406 messages' in out and 'msg/s' in out, out


def test_replay_topic_filter(session, tmp_path):
    with RosClient() as c:
        states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
        poses = c.collect(JointState, '/rvcal/poses', QOS_LATCHED)
        r = run_replay(tmp_path, session, '--rate', '8', '--topics', '/rvcal/poses',
                       '--start-delay', '15')
        assert r.returncode == 0, r.stderr
        assert c.spin_until(lambda: len(poses) == 3, 10.0)
        c.spin_for(0.2)
        assert states == []
    assert 'republished 3 messages' in r.stdout


@pytest.mark.parametrize('args, words', [
    (['/no/such/session'], 'no such'),
    (['SESSION', '--topics', '/nope'], 'no topic /nope'),
    (['SESSION', '--rate', '0'], 'rate'),
])
def test_replay_bad_input_exits_2_with_one_line(session, tmp_path, args, words):
    r = run_replay(tmp_path, *[str(session) if a == 'SESSION' else a for a in args])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr


def test_sigterm_during_a_long_gap_stops_the_replay_at_once(tmp_path):
    """A session with a minute between two messages: SIGTERM does not wait it out."""
    import signal
    path = tmp_path / 'gap'
    names = load_model(MODEL).joint_names
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for t in (T0, T0 + 60 * 10**9):
            w.write('/joint_states', encode_joint_state(t, names, np.zeros(5)), t, t)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'rvcal_ros.cli', 'replay', str(path), '--start-delay', '0'],
        cwd=str(REPO), env=ros_env(tmp_path), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()                # "replaying ... at 1x"
        assert line.startswith('replaying'), line
        time.sleep(2.0)                              # into the gap
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
        assert time.monotonic() - t0 < 10.0
        assert proc.returncode == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


# ----- QoS from the bag ---------------------------------------------------------------------
V9_LATCHED = """- history: keep_last
  depth: 1
  reliability: reliable
  durability: transient_local
  deadline: {sec: 9223372036, nsec: 854775807}
  lifespan: {sec: 9223372036, nsec: 854775807}
  liveliness: automatic
  liveliness_lease_duration: {sec: 9223372036, nsec: 854775807}
  avoid_ros_namespace_conventions: false"""
V8_TWO_PUBLISHERS = """- history: 1
  depth: 10
  reliability: 2
  durability: 2
- history: 1
  depth: 5
  reliability: 2
  durability: 1"""


def test_offered_profiles_read_both_enum_spellings_and_merge_as_replay_needs():
    from rvcal_ros.bag.qos import offered_profiles, replay_profile
    v9 = offered_profiles(V9_LATCHED)
    assert v9 == [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                   'durability': 'transient_local'}]
    v8 = offered_profiles(V8_TWO_PUBLISHERS)
    assert [p['durability'] for p in v8] == ['volatile', 'transient_local']
    assert {p['reliability'] for p in v8} == {'best_effort'}
    # one latched publisher makes the topic latched; all best effort stays best effort
    assert replay_profile(v8) == {'history': 'keep_last', 'depth': 10,
                                  'reliability': 'best_effort',
                                  'durability': 'transient_local'}
    assert replay_profile(v9) == {'history': 'keep_last', 'depth': 1,
                                  'reliability': 'reliable', 'durability': 'transient_local'}
    volatile = offered_profiles(V8_TWO_PUBLISHERS.split('\n- ')[0])     # the first one
    assert replay_profile(volatile, min_volatile_depth=1000)['depth'] == 1000
    assert offered_profiles('') == [] and offered_profiles('{not: a list}') == []
    assert replay_profile([]) is None


def test_every_topic_recorded_transient_local_reaches_a_late_subscriber(tmp_path):
    """
    Replay a session whose latched topics are not the recorder's three fixed names.

    A subscriber that joins after they were republished still gets the markers, the
    calibrated URDF and a latched topic of another node; a volatile one does not come back.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    path = tmp_path / 'latched'
    names = load_model(MODEL).joint_names
    markers = MarkerArray(markers=[Marker(ns='pivot', id=3)])
    latched = {'/rvcal/robot_description': encode_string('<robot name="calibrated"/>'),
               '/cell/latched': encode_string('set by another node')}
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        w.add_topic('/rvcal/markers', 'visualization_msgs/msg/MarkerArray',
                    'reliable_transient_local', 1)
        for t in latched:
            w.add_topic(t, 'std_msgs/msg/String', 'reliable_transient_local', 1)
        w.add_topic('/cell/volatile', 'std_msgs/msg/String', 'reliable_volatile', 10)
        w.write('/rvcal/markers', serialize_message(markers), T0, T0)
        for t, data in latched.items():
            w.write(t, data, T0, T0)
        w.write('/cell/volatile', encode_string('gone'), T0, T0)
        for k in range(120):                       # 6 s of joint states after them
            t = T0 + (k + 1) * 50_000_000
            w.write('/joint_states', encode_joint_state(t, names, np.zeros(5)), t, t)
    late = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'rvcal_ros.cli', 'replay', str(path), '--start-delay', '0'],
        cwd=str(REPO), env=ros_env(tmp_path), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        with RosClient() as c:
            states = c.collect(JointState, '/joint_states', QOS_STREAM)
            # the latched messages went out before the first joint state
            assert c.spin_until(lambda: len(states) >= 5, 30.0), 'no joint states'
            got_markers = c.collect(MarkerArray, '/rvcal/markers', late)
            got = {t: c.collect(String, t, late) for t in latched}
            gone = c.collect(String, '/cell/volatile', QOS_STREAM)
            assert c.spin_until(lambda: got_markers and all(got.values()), 15.0), \
                f'late subscriber got markers {len(got_markers)}, ' \
                + ', '.join(f'{t} {len(v)}' for t, v in got.items())
            assert proc.poll() is None, 'the replay ended before the late check'
            c.spin_for(0.5)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, err
    assert [(m.ns, m.id) for m in got_markers[0].markers] == [('pivot', 3)]
    assert got['/rvcal/robot_description'][0].data == '<robot name="calibrated"/>'
    assert got['/cell/latched'][0].data == 'set by another node'
    assert gone == []
