"""
Recorder node across processes: real services, topics and session logs.

One recorder process serves the first tests; each of them sets up what it needs and
judges against the state it found, so that they pass alone (``-k``) and in any order.
The last of them stops it (SIGTERM) and checks its logs against what it published; the
next kills and restarts others on a second log folder. The tests after them each start
their own recorder in a namespace of their own, fed on a JointState topic of their own.
"""
import errno
import hashlib
import json
import re
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rvcal_ros.bag import iter_messages, read_captured_poses, repair
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_STATUS, QOS_STREAM
from ros_helpers import (MODEL, REPO, JointFeeder, RosClient, delivered, node_command,
                         node_log, ros_env, start_node, stop, wait_stale)

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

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
        r = SimpleNamespace(proc=proc, c=c, tmp=tmp, log=tmp / 'sessions', first_event=0,
                            first_pose=0,
                            poses=c.collect(JointState, '/rvcal/poses', QOS_LATCHED),
                            events=c.collect(String, '/rvcal/events', QOS_LATCHED),
                            status=c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS),
                            feeder=JointFeeder(c, dict(POSE), noise_deg=NOISE))
        assert c.wait_for_subscriber(r.feeder.pub)
        yield r
        r.feeder.close()
    if r.proc.poll() is None:
        stop(r.proc)


LAG = 0.5      # slack for delivery lag on a loaded 2-core machine (seen: up to 0.8 s)


def still(rig, seconds=WINDOW + LAG):
    """Feed the still pose for ``seconds``; restart the rig's recorder if one was stopped."""
    if rig.proc.poll() is not None:         # stopped by a test that ran before
        rig.first_event, rig.first_pose = len(rig.events), len(rig.poses)
        rig.log = rig.tmp / f'sessions_{time.monotonic_ns()}'
        rig.proc = start_node(RECORDER, params(rig.log), rig.tmp)
        assert rig.c.wait_for_service('/rvcal/capture'), node_log(rig.proc)
        assert rig.c.spin_until(lambda: len(rig.events) > rig.first_event)   # its start
    feed_still(rig, seconds)


def feed_still(rig, seconds=WINDOW + LAG):
    """Feed the still pose for ``seconds``, whatever recorder listens."""
    rig.feeder.q_deg, rig.feeder.names, rig.feeder.nan = dict(POSE), None, set()
    rig.feeder.start()
    delivered(rig.c, rig.feeder, seconds)     # a full still window of samples sent


def capture(rig):
    return rig.c.call_trigger('/rvcal/capture')


def recorder_status(rig):
    return [m for m in rig.status if m.status and m.status[0].name == '/rvcal/recorder']


def _receiving(rig, log_dir, not_in=None) -> bool:
    """
    Tell whether a recorder logging into log_dir reports received JointState messages.

    Not one logging into folder not_in.
    """
    for m in recorder_status(rig):
        kv = {v.key: v.value for v in m.status[0].values}
        path = kv.get('log_path', '')
        if path.startswith(str(log_dir)) and (not_in is None or path != str(not_in)) \
                and int(kv.get('messages_received', 0)) > 0:
            return True
    return False


def events(rig):
    """Return the pose-list events: capture, discard, reset (session_start ones left out)."""
    return [e for e in all_events(rig) if e['event'] != 'session_start']


def all_events(rig):
    return [json.loads(m.data) for m in rig.events]


def test_capture_before_any_data_is_refused(tmp_path):
    ns = '/fresh'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('fresh') as c:
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            r = c.call_trigger(f'{ns}/capture')
            assert not r.success and 'no data yet' in r.message, r.message
        assert stop(proc) == 0


def test_still_pose_is_captured_as_the_average(rig):
    # a reliable driver is subscribed reliable: a busy recorder drops none of its samples
    assert [i.qos_profile.reliability for i in
            rig.c.node.get_subscriptions_info_by_topic('/joint_states')] == \
        [ReliabilityPolicy.RELIABLE]
    still(rig)
    before = len(rig.poses)
    r = capture(rig)
    assert r.success, r.message
    m = re.match(r'pose (\d+) captured: (.*) deg \((\d+) samples\)', r.message)
    assert m, r.message
    index, k = int(m.group(1)), int(m.group(3))
    assert k >= 0.6 * 200 * WINDOW
    assert rig.c.spin_until(lambda: len(rig.poses) == before + 1)
    pose = rig.poses[before]
    assert list(pose.name) == list(POSE)
    got = np.degrees(pose.position)
    assert np.allclose(got, list(POSE.values()), atol=5 * NOISE / np.sqrt(k)), got
    shown = dict(kv.split('=') for kv in m.group(2).split())
    assert np.allclose([float(shown[n]) for n in POSE], got, atol=6e-4)
    assert rig.c.spin_until(lambda: sum(e['event'] == 'capture' for e in events(rig))
                            == before + 1)
    ev = [e for e in events(rig) if e['event'] == 'capture'][-1]
    assert ev['index'] == index and ev['samples'] == k
    assert ev['stamp_ns'] == stamp_ns(pose)
    assert ev['positions_deg']['J4'] == pytest.approx(got[3], abs=1e-5)


def test_the_same_hold_captured_twice_is_kept_with_a_warning(rig):
    """
    Two captures whose joints agree within the still tolerance: "same as pose k".

    (The second said nothing.) A warning in the reply and the status; the pose is kept.
    """
    def repeated():
        values = {kv.key: kv.value for kv in recorder_status(rig)[-1].status[0].values}
        return values['repeated_poses'], recorder_status(rig)[-1].status[0].message

    still(rig)
    rig.feeder.q_deg = {**POSE, 'J1': POSE['J1'] + 5.0}         # a pose of its own
    rig.c.spin_for(WINDOW + LAG)
    r = capture(rig)
    assert r.success and 'same as' not in r.message, r.message
    i = int(r.message.split()[1])
    r = capture(rig)                                             # the same hold again
    assert r.success and r.message.startswith(f'pose {i + 1} captured'), r.message
    assert f'; warning: same as pose {i} ' in r.message, r.message
    want = f'pose {i + 1} same as pose {i}'
    assert rig.c.spin_until(lambda: want in repeated()[0], 5.0), repeated()
    assert f'warning: {want}' in repeated()[1] or want in repeated()[1], repeated()
    assert rig.c.call_trigger('/rvcal/discard_last').success
    assert rig.c.spin_until(lambda: want not in repeated()[0], 5.0), repeated()
    still(rig)


def test_capture_while_moving_is_refused_naming_the_joint(rig):
    still(rig)
    before = len(rig.poses)
    rig.feeder.q_deg = lambda t: {**POSE, 'J2': 20.0 + 3.0 * (t % 10)}   # 3 deg/s
    delivered(rig.c, rig.feeder, WINDOW + LAG)
    r = capture(rig)
    assert not r.success
    m = re.match(rf'J2 moved (\d+\.\d+) deg in the last {WINDOW:g} s \(tolerance 0.1 deg\)',
                 r.message)
    assert m, r.message
    assert 0.5 < float(m.group(1)) < 1.3
    still(rig)
    assert len(rig.poses) == before           # nothing published for the refusal


def _malformed_count(rig, kind: str) -> int:
    """Return the most malformed messages of ``kind`` the rig's recorder has reported."""
    return max([int({kv.key: kv.value for kv in m.status[0].values}.get(f'malformed.{kind}', 0))
                for m in recorder_status(rig)] + [0])


def _rig_values(rig) -> list[dict]:
    return [{kv.key: kv.value for kv in m.status[0].values} for m in recorder_status(rig)]


def _malformed(rig, kind: str) -> bool:
    """Tell whether the rig's recorder has counted a malformed message of ``kind``."""
    for msg in recorder_status(rig)[-3:]:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        if int(values[f'malformed.{kind}']) > 0:
            return True
    return False


def test_joint_state_lacking_a_model_joint_is_refused(rig):
    still(rig)
    n0 = _malformed_count(rig, 'missing_joint')
    rig.feeder.names = ['J1', 'J2', 'J3', 'J4', 'gripper']
    assert rig.c.spin_until(lambda: _malformed_count(rig, 'missing_joint') > n0, 10.0)
    r = capture(rig)
    assert not r.success and 'J5' in r.message and 'lacks' in r.message, r.message
    assert rig.c.spin_until(lambda: _malformed(rig, 'missing_joint'), 5.0)
    still(rig)


def test_nan_messages_are_counted_not_fatal(rig):
    still(rig)
    n0 = _malformed_count(rig, 'nan_or_inf')
    rig.feeder.nan = {'J3'}
    assert rig.c.spin_until(lambda: _malformed_count(rig, 'nan_or_inf') > n0, 10.0)
    r = capture(rig)
    assert not r.success and 'non-finite' in r.message and 'J3' in r.message, r.message
    still(rig)
    r = capture(rig)
    assert r.success, r.message
    listed = str(int(r.message.split()[1]) + 1)      # the list now holds pose 0..index
    assert rig.proc.poll() is None

    def counted():
        for msg in recorder_status(rig)[-3:]:
            values = {kv.key: kv.value for kv in msg.status[0].values}
            if int(values['malformed.nan_or_inf']) > 0 and values['poses'] == listed:
                return True
        return False
    assert rig.c.spin_until(counted, 5.0)
    values = {kv.key: kv.value for kv in recorder_status(rig)[-1].status[0].values}
    assert float(values['sample_rate_hz']) > 0        # the figure itself: bench/
    assert values['log_path'].startswith(str(rig.log))


def test_stale_data_is_refused(rig):
    still(rig)
    rig.feeder.stop()
    assert wait_stale(rig.c, lambda: _rig_values(rig))
    r = capture(rig)
    assert not r.success and 'stale' in r.message, r.message
    still(rig)


def test_fifty_concurrent_captures_are_serialised_and_answered(rig):
    still(rig)
    r = capture(rig)
    assert r.success, r.message
    first = int(r.message.split()[1]) + 1            # the list index of the next capture
    assert rig.c.spin_until(lambda: _published_captures(rig) == len(rig.poses))
    before = len(rig.poses)
    replies = rig.c.call_many('/rvcal/capture', 50)
    assert all(r.success for r in replies), [r.message for r in replies if not r.success]
    indices = sorted(int(r.message.split()[1]) for r in replies)
    assert indices == list(range(first, first + 50))
    assert rig.c.spin_until(lambda: len(rig.poses) == before + 50)
    q = np.degrees([p.position for p in rig.poses[before:]])
    assert np.allclose(q, list(POSE.values()), atol=0.01)


def test_discard_last_and_reset(rig):
    still(rig)
    r = capture(rig)
    assert r.success, r.message
    last = int(r.message.split()[1])
    assert rig.c.spin_until(lambda: events(rig)[-1]['event'] == 'capture')
    r = rig.c.call_trigger('/rvcal/discard_last')
    assert r.success and r.message.startswith(f'pose {last} discarded'), r.message
    assert rig.c.spin_until(lambda: events(rig)[-1]['event'] == 'discard')
    assert events(rig)[-1]['index'] == last
    sessions = len(list(rig.log.iterdir()))
    old = events(rig)[-1]['session']
    kept = [e['event'] for e in events(rig) if e['session'] == old]
    n = kept.count('capture') - kept.count('discard')
    r = rig.c.call_trigger('/rvcal/reset')
    # the reply names what the finished session kept
    assert r.success and r.message.startswith(
        f'session {old} finished with {n} pose{"" if n == 1 else "s"}; new session '), r.message
    assert rig.c.spin_until(lambda: events(rig)[-1]['event'] == 'reset')
    assert len(list(rig.log.iterdir())) == sessions + 1
    r = capture(rig)
    assert r.success and r.message.startswith('pose 0 captured'), r.message
    assert rig.c.call_trigger('/rvcal/discard_last').success
    assert not rig.c.call_trigger('/rvcal/discard_last').success
    assert capture(rig).success


def test_late_subscriber_gets_every_pose_and_event(rig):
    still(rig)
    assert capture(rig).success
    # one capture event per pose message
    assert rig.c.spin_until(lambda: _published_captures(rig) == len(rig.poses) > 0)
    with RosClient('late') as late:
        poses = late.collect(JointState, '/rvcal/poses', QOS_LATCHED)
        evs = late.collect(String, '/rvcal/events', QOS_LATCHED)
        mine = rig.events[rig.first_event:]           # of the recorder running now
        assert late.spin_until(lambda: len(poses) == len(rig.poses) - rig.first_pose
                               and len(evs) == len(mine), 15.0)
        assert [e.data for e in evs] == [e.data for e in mine]
        assert [list(p.position) for p in poses] == \
            [list(p.position) for p in rig.poses[rig.first_pose:]]


def _published_captures(rig) -> int:
    return sum(e['event'] == 'capture' for e in all_events(rig))


def test_sigterm_finishes_a_log_that_rosbags_opens(rig):
    """Each session folder holds what the recorder published in that session, and more."""
    from rosbags.highlevel import AnyReader
    still(rig)
    r = capture(rig)
    assert r.success, r.message
    listed = int(r.message.split()[1]) + 1
    assert rig.c.spin_until(lambda: _published_captures(rig) == len(rig.poses))
    published = {}                               # session -> [events] of this recorder
    for e in all_events(rig)[rig.first_event:]:
        published.setdefault(e['session'], []).append(e)
    assert stop(rig.proc) == 0, node_log(rig.proc)
    folders = sorted(rig.log.iterdir())
    assert [f.name for f in folders] == sorted(published)
    counts = {}
    for folder in folders:
        assert (folder / 'metadata.yaml').exists()
        with AnyReader([folder]) as reader:
            n = {c.topic: c.msgcount for c in reader.connections}
            counts[folder] = n
            conns = [c for c in reader.connections if c.topic == '/rvcal/poses']
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                assert list(msg.name) == list(POSE)
    for folder in folders:
        evs = published[folder.name]
        assert counts[folder]['/rvcal/events'] == len(evs)
        assert counts[folder]['/rvcal/poses'] == sum(e['event'] == 'capture' for e in evs)
        assert counts[folder]['/joint_states'] > 0
    assert sum(c['/rvcal/poses'] for c in counts.values()) == len(rig.poses) - rig.first_pose
    # the last session's list: what the last capture's reply said it was
    assert read_captured_poses(folders[-1]).positions.shape == (listed, 5)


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
    proc = start_node(RECORDER, params(log, still_timeout_s=3.0, stale_s=2.0), tmp_path,
                      name='rec2')
    c = rig.c
    with killed_at_end(proc):
        assert c.wait_for_service('/rvcal/capture'), node_log(proc)
        # this recorder receives the feeder's stream before the test asks anything
        feed_still(rig)
        assert c.spin_until(lambda: _receiving(rig, log), 15.0), node_log(proc)
        # moving when asked: the capture waits until the arm settles
        rig.feeder.q_deg = lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 10)}
        delivered(c, rig.feeder, 0.5)
        future = c.call_async('/rvcal/capture')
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
        proc = start_node(RECORDER, params(log, still_timeout_s=3.0, stale_s=2.0), tmp_path,
                          name='rec3')
        assert c.spin_until(lambda: _receiving(rig, log, not_in=folder), 15.0), \
            node_log(proc)
        assert len(list(log.iterdir())) == 2
        r = capture_until(c, '/rvcal/capture', lambda r: r.success)
        assert r.success and r.message.startswith('pose 0'), r.message
        assert stop(proc) == 0, node_log(proc)
        assert _digest(folder) == digest
        newest = max(log.iterdir(), key=lambda p: p.name)
        assert newest != folder and read_captured_poses(newest).positions.shape == (1, 5)


# ============================================================================ helpers
@contextmanager
def killed_at_end(proc: subprocess.Popen):
    """Kill ``proc`` when the block leaves it running (a failed test): no node outlives it."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def start_recorder(tmp: Path, ns: str, name: str = 'rec', joints: str | None = None,
                   **extra):
    """
    Start a recorder in namespace ns, fed on ``joints``, logging into tmp/<name>.

    ``joints`` default: ns/joint_states.
    """
    p = params(extra.pop('log_dir', tmp / name), **extra)
    ros_args = [] if ns == '/rvcal' else ['-r', f'__ns:={ns}']
    ros_args += ['-r', f'/joint_states:={joints or ns + "/joint_states"}']
    return start_node(RECORDER, p, tmp, name=name, ros_args=ros_args)


class BytesFeeder:
    """
    Publishes ``make(t)`` at rate_hz from a thread, while started.

    ``make(t)``: raw JointState CDR bytes, t = seconds since start.
    """

    def __init__(self, c: RosClient, topic: str, make, rate_hz: float = 200.0,
                 qos=QOS_STREAM):
        self.pub = c.publisher(JointState, topic, qos)
        self.make, self.rate = make, rate_hz
        self.published = 0
        self._run, self._quit = threading.Event(), threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def start(self):
        self._run.set()

    def stop(self):
        self._run.clear()

    def close(self):
        self._quit.set()
        self._run.set()
        self._thread.join(2.0)

    def _loop(self):
        while True:
            self._run.wait()
            if self._quit.is_set():
                return
            try:
                self.pub.publish(self.make(time.monotonic() - self._t0))
            except Exception:  # noqa: BLE001 - the client context closed under us
                return
            self.published += 1
            self._quit.wait(1.0 / self.rate)


def pose_bytes(q_deg: dict, names=None, stamp_ns=None) -> bytes:
    from rvcal_ros.bag.cdr import encode_joint_state
    names = list(q_deg) if names is None else names
    return encode_joint_state(time.time_ns() if stamp_ns is None else stamp_ns, names,
                              np.radians([q_deg[n] for n in names]))


def statuses(got: list, name: str) -> list[dict]:
    """Key/values of every status named ``name`` received (plus 'level' and 'message')."""
    out = []
    for m in list(got):
        for st in m.status:
            if st.name == name:
                out.append({**{kv.key: kv.value for kv in st.values},
                            'level': st.level, 'message': st.message})
    return out


def wait_receiving(c: RosClient, status: list, name: str, timeout: float = 15.0) -> bool:
    """Wait until the recorder ``name`` reports JointStates received."""
    return c.spin_until(lambda: any(int(v.get('messages_received', 0)) > 0
                                    for v in statuses(status, name)), timeout)


def parameters(c: RosClient, node: str):
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(c.node, node)
    assert c.spin_until(client.services_are_ready, 15.0), f'no parameter services on {node}'
    return client


def done(c: RosClient, future, timeout: float = 10.0):
    assert c.spin_until(future.done, timeout), 'no reply'
    return future.result()


def set_param(c: RosClient, client, name: str, value):
    from rclpy.parameter import Parameter
    return done(c, client.set_parameters([Parameter(name, value=value)])).results[0]


def capture_until(c: RosClient, srv: str, pred, timeout: float = 15.0):
    """Capture every 0.3 s until pred(reply) (a poll with a deadline); the last reply."""
    deadline = time.monotonic() + timeout
    while True:
        r = c.call_trigger(srv)
        if pred(r) or time.monotonic() > deadline:
            return r
        c.spin_for(0.3)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


# ============================================================================ stale data
@pytest.mark.parametrize('timeout_s', [0.0, 1.5])
def test_arm_silent_while_other_joint_states_go_on_is_stale(tmp_path, timeout_s):
    """
    The arm's publisher stops while others keep /joint_states busy: stale.

    A gripper (then an empty JointState) keeps /joint_states busy: the reply says the arm
    data is stale, how old, on which topic; it neither captures the old pose nor says a
    joint moved.
    """
    ns = f'/stale{int(timeout_s * 10)}'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns, still_timeout_s=timeout_s, stale_s=0.5)
    with killed_at_end(proc):
        with RosClient('stale') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            arm = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=topic)
            other = BytesFeeder(c, topic, lambda t: pose_bytes({'gripper': 1.0}))
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            arm.start()
            other.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            r = capture_until(c, f'{ns}/capture', lambda r: r.success)
            assert r.success, r.message
            for what, moving in (('gripper', False), ('empty', True)):
                if what == 'empty':
                    other.make = lambda t: pose_bytes({}, names=[])
                arm.q_deg = (lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 10)}) if moving \
                    else dict(POSE)
                arm.start()
                delivered(c, arm, WINDOW + LAG)
                arm.stop()
                assert wait_stale(c, lambda: statuses(status, f'{ns}/recorder'))
                t0 = time.monotonic()
                r = c.call_trigger(f'{ns}/capture', timeout=timeout_s + 10.0)
                assert not r.success, f'{what}: {r.message}'
                assert 'stale' in r.message and topic in r.message, f'{what}: {r.message}'
                assert 'moved' not in r.message, r.message
                m = re.search(r'arrived (\d+\.\d+) s ago', r.message)
                assert m and float(m.group(1)) > 0.5, r.message
                # refused as soon as asked: waiting cannot freshen data that stopped
                assert time.monotonic() - t0 < 5.0
            # the arm back: captures again
            arm.q_deg = dict(POSE)
            arm.start()
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and r.message.startswith('pose 1'), r.message
            arm.close()
            other.close()
        assert stop(proc) == 0, node_log(proc)


# ============================================================================ disk full
@pytest.fixture
def small_disk(tmp_path):
    """
    Mount a 16 MiB tmpfs (needs root to mount; skipped otherwise).

    ENOSPC from the kernel on every write path of the recorder (chunk writes, flushes,
    fsync, the summary at close, metadata.yaml, a new session folder), which
    RLIMIT_FSIZE (EFBIG, and on Fast DDS's shared-memory files too) or an injected fault
    would not give.
    """
    mnt = tmp_path / 'disk'
    mnt.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=16m', 'tmpfs', str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f'cannot mount a small tmpfs here: {r.stderr.strip()}')
    yield mnt
    if subprocess.run(['umount', str(mnt)], capture_output=True).returncode != 0:
        subprocess.run(['umount', '-l', str(mnt)], capture_output=True)


def fill(disk: Path) -> Path:
    """Fill the disk to the last byte; returns the filler file."""
    filler = disk / 'filler'
    block = b'\xff' * 65536
    with open(filler, 'wb', buffering=0) as f:
        for size in (65536, 4096, 1):
            try:
                while True:
                    f.write(block[:size])
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
    return filler


def _disk_rig(c, ns, proc, joints):
    status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
    feeder = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=joints)
    assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
    feeder.start()
    assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
    acked = []
    for _ in range(2):
        r = capture_until(c, f'{ns}/capture', lambda r: r.success)
        assert r.success, r.message
        acked.append(r.message)
    return status, feeder, acked


def _acked_angles(acked: list[str]) -> np.ndarray:
    rows = []
    for msg in acked:
        shown = dict(kv.split('=') for kv in re.match(r'pose \d+ captured: (.*) deg',
                                                      msg).group(1).split())
        rows.append([float(shown[n]) for n in POSE])
    return np.array(rows)


@contextmanager
def _full_disk_recorder(rig, tmp_path, small_disk, name: str):
    """
    Run a recorder logging on ``small_disk``: two captures, the disk filled, one refused.

    Yields what the test needs (the client, the node, the first refusal and how long it
    took, the captures acknowledged...) inside the client; the node is stopped (SIGTERM,
    exit 0) after it. In /rvcal, where the session readers look for poses: one recorder
    there at a time.
    """
    if rig.proc.poll() is None:
        stop(rig.proc)
    ns, joints = '/rvcal', f'/{name}/joint_states'
    log = small_disk / 'sessions'
    proc = start_recorder(tmp_path, ns, joints=joints, log_dir=log)
    with killed_at_end(proc):
        with RosClient(name) as c:
            status, feeder, acked = _disk_rig(c, ns, proc, joints)
            filler = fill(small_disk)
            t0 = time.monotonic()
            r = capture_until(c, f'{ns}/capture',
                              lambda r: not r.success or acked.append(r.message), 10.0)
            yield SimpleNamespace(c=c, proc=proc, ns=ns, joints=joints, log=log,
                                  status=status, feeder=feeder, acked=acked, filler=filler,
                                  refusal=r, took=time.monotonic() - t0)
            feeder.close()
        assert stop(proc) == 0, node_log(proc)


def test_disk_full_refuses_captures_keeps_serving_and_keeps_what_was_acknowledged(
        rig, tmp_path, small_disk):
    """Disk full: captures refused, the node serving, what was acknowledged kept."""
    from rosbags.highlevel import AnyReader
    with _full_disk_recorder(rig, tmp_path, small_disk, 'diskfull') as d:
        c, ns, proc, r = d.c, d.ns, d.proc, d.refusal
        # refused promptly and truthfully (the status flush or the capture itself
        # meets the full disk first; the last page of the file may take one more)
        assert not r.success and r.message.startswith('log disk full'), r.message
        # promptly: _full_disk_recorder's capture_until gives it 10 s (took: d.took)
        assert proc.poll() is None, node_log(proc)
        for _ in range(3):                           # and again: no hang, same reason
            r = c.call_trigger(f'{ns}/capture', timeout=10.0)
            assert not r.success and r.message.startswith('log disk full'), r.message
        r = c.call_trigger(f'{ns}/discard_last')
        assert not r.success and 'log disk full' in r.message, r.message
        assert c.spin_until(lambda: any(
            v['log'].startswith('log disk full') and v['level'] == bytes([2])
            for v in statuses(d.status, f'{ns}/recorder')), 10.0)
        assert proc.poll() is None, node_log(proc)
    # a clean exit with a clear line, the disk still full
    text = node_log(d.proc)
    assert 'terminate called' not in text and 'Traceback' not in text, text[-3000:]
    assert 'log disk full' in text and 'rvcal repair' in text, text[-3000:]
    (folder,) = d.log.iterdir()
    d.filler.unlink()
    # what was acknowledged: read as a killed session is, then repaired
    got = read_captured_poses(folder)
    assert got.positions.shape == (len(d.acked), 5)
    assert np.allclose(np.degrees(got.positions), _acked_angles(d.acked), atol=1e-3)
    r = subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', 'repair', str(folder)],
                       cwd=str(REPO), env=ros_env(tmp_path), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    with AnyReader([folder]) as reader:
        n = {c_.topic: c_.msgcount for c_ in reader.connections}
    assert n['/rvcal/poses'] == len(d.acked) and n[d.joints] > 50


def test_after_disk_full_a_reset_starts_a_new_session_once_there_is_space(
        rig, tmp_path, small_disk):
    with _full_disk_recorder(rig, tmp_path, small_disk, 'diskreset') as d:
        c, ns = d.c, d.ns
        assert d.refusal.message.startswith('log disk full'), d.refusal.message
        r = c.call_trigger(f'{ns}/reset')             # still full: says so
        assert not r.success and 'log disk full' in r.message, r.message
        r = c.call_trigger(f'{ns}/capture')
        assert not r.success and 'log disk full' in r.message, r.message
        d.filler.unlink()
        r = c.call_trigger(f'{ns}/reset')
        assert r.success, r.message
        r = capture_until(c, f'{ns}/capture', lambda r: r.success)
        assert r.success and r.message.startswith('pose 0'), r.message
    first, second = sorted(d.log.iterdir())
    assert read_captured_poses(first).positions.shape == (len(d.acked), 5)
    assert (second / 'metadata.yaml').exists()
    assert read_captured_poses(second).positions.shape == (1, 5)


def test_a_session_folder_removed_under_the_recorder_refuses_captures_until_a_reset(tmp_path):
    import shutil
    ns, joints = '/gone', '/gone/joint_states'
    log = tmp_path / 'rec'
    proc = start_recorder(tmp_path, ns, joints=joints, log_dir=log)
    with killed_at_end(proc):
        with RosClient('gone') as c:
            status, feeder, acked = _disk_rig(c, ns, proc, joints)
            (folder,) = log.iterdir()
            shutil.rmtree(folder)         # its file stays open: writes to it still "work"
            # the status flush or the capture itself finds it gone: refused, never
            # acknowledged into a file no longer on the disk
            r = c.call_trigger(f'{ns}/capture')
            assert not r.success and r.message.startswith('log write failed: [Errno 2] '
                                                          'the session file'), r.message
            assert 'was removed' in r.message and '\n' not in r.message, r.message
            assert c.spin_until(lambda: any(
                'was removed' in v['log'] and v['level'] == bytes([2])
                for v in statuses(status, f'{ns}/recorder')), 10.0)
            r = c.call_trigger(f'{ns}/reset')
            assert r.success and 'left unfinished' in r.message, r.message
            r = capture_until(c, f'{ns}/capture', lambda r: r.success)
            assert r.success and r.message.startswith('pose 0'), r.message
            feeder.close()
        assert stop(proc) == 0, node_log(proc)
    (second,) = log.iterdir()
    assert second.name != folder.name
    from rvcal_ros.bag import session_topics
    assert session_topics(second)[f'{ns}/poses'][1] == 1


# ============================================================================ duplicates
def test_duplicate_joint_names_are_malformed(tmp_path):
    ns = '/dup'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('dup') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            arm = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=topic)
            names = list(POSE) + ['J1']
            dup = BytesFeeder(c, topic, lambda t: _dup_bytes(names))
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            arm.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            assert capture_until(c, f'{ns}/capture', lambda r: r.success).success
            arm.stop()
            dup.start()
            assert c.spin_until(lambda: any(int(v['malformed.duplicate_joint']) > 0
                                            for v in statuses(status, f'{ns}/recorder')))
            r = c.call_trigger(f'{ns}/capture')
            assert not r.success, r.message
            assert 'J1' in r.message and 'more than once' in r.message, r.message
            assert c.spin_until(lambda: any(int(v['malformed.duplicate_joint']) > 0
                                            for v in statuses(status, f'{ns}/recorder')))
            dup.stop()
            arm.start()
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and r.message.startswith('pose 1'), r.message
            arm.close()
            dup.close()
        assert stop(proc) == 0
        assert node_log(proc).count('(duplicate_joint)') == 1      # logged once


def _dup_bytes(names):
    from rvcal_ros.bag.cdr import encode_joint_state
    values = [POSE[n] for n in names[:-1]] + [POSE['J1'] + 2.0]   # J1 twice, 2 deg apart
    return encode_joint_state(time.time_ns(), names, np.radians(values))


def test_a_second_recorder_is_noticed_by_both_and_captures_are_refused(tmp_path):
    ns = '/two'
    a = start_recorder(tmp_path, ns, name='rec_a')
    b = None
    try:
        with RosClient('two') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(a)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(a)
            assert capture_until(c, f'{ns}/capture', lambda r: r.success).success
            b = start_recorder(tmp_path, ns, name='rec_b')
            # (until b sees a, the first reply may be b's own 'no data yet')
            r = capture_until(c, f'{ns}/capture', lambda r: 'another' in r.message, 20.0)
            assert not r.success and 'another recorder' in r.message, r.message
            assert f'{ns}/capture' in r.message
            # both say so: in their logs and in their status
            assert c.spin_until(lambda: all('another recorder answers' in node_log(p)
                                            for p in (a, b)), 20.0), \
                node_log(a)[-2000:] + node_log(b)[-2000:]

            def both_report():
                seen = {v['log_path'][:len(str(tmp_path / 'rec_a'))]
                        for v in statuses(status[-10:], f'{ns}/recorder')
                        if 'another recorder' in v['other_recorders']
                        and v['level'] == bytes([2])}
                return len(seen) == 2
            assert c.spin_until(both_report, 20.0)
            assert stop(b) == 0, node_log(b)
            # (the captures made before the graph showed b are in both logs)
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 20.0)
            assert r.success, r.message
            feeder.close()
        assert stop(a) == 0, node_log(a)
    finally:
        for p in (a, b):
            if p is not None and p.poll() is None:
                p.kill()


# ============================================================================ sessions
def test_events_carry_the_session_and_captures_their_pose_stamp_and_setup(tmp_path):
    ns = '/sess'
    log = tmp_path / 'rec'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('sess') as c:
            evs = c.collect(String, f'{ns}/events', QOS_LATCHED)
            poses = c.collect(JointState, f'{ns}/poses', QOS_LATCHED)
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            assert c.spin_until(lambda: len(evs) == 1)
            (first,) = log.iterdir()
            start = json.loads(evs[0].data)
            assert start['event'] == 'session_start' and start['session'] == first.name
            assert start['recorder'] == f'{ns}/recorder' and start['model'] == 'rv3aj_paper'
            assert start['setup'] == '' and isinstance(start['time_ns'], int)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            t_before = time.time_ns()
            assert capture_until(c, f'{ns}/capture', lambda r: r.success).success
            assert c.call_trigger(f'{ns}/capture').success
            assert c.call_trigger(f'{ns}/discard_last').success
            assert c.spin_until(lambda: len(evs) == 4 and len(poses) == 2)
            got = [json.loads(e.data) for e in evs]
            assert [e['event'] for e in got] == ['session_start', 'capture', 'capture',
                                                 'discard']
            assert all(e['session'] == first.name for e in got)
            for e, p in zip(got[1:3], poses):
                assert e['stamp_ns'] == stamp_ns(p)          # the pose message's stamp
                assert e['setup'] == p.header.frame_id == ''
                # the newest sample of the window: the feeder's own stamps
                assert t_before - 5 * 10**9 < e['stamp_ns'] < time.time_ns()
            assert got[3]['index'] == 1
            assert c.call_trigger(f'{ns}/reset').success
            assert c.spin_until(lambda: len(evs) == 6)
            reset, start2 = (json.loads(e.data) for e in evs[4:6])
            second = max(log.iterdir())
            assert reset == {**reset, 'event': 'reset', 'session': first.name}
            assert start2['event'] == 'session_start' and start2['session'] == second.name
            assert second.name != first.name
            assert capture_until(c, f'{ns}/capture', lambda r: r.success).success
            assert c.spin_until(lambda: len(evs) == 7)
            ev = json.loads(evs[6].data)
            assert ev['session'] == second.name and ev['index'] == 0
            feeder.close()
        assert stop(proc) == 0
        # the session logs hold the same events, session_start first
        for folder, kinds in ((first, ['session_start', 'capture', 'capture', 'discard',
                                       'reset']),
                              (second, ['session_start', 'capture'])):
            logged = [json.loads(decode_string(d)) for t, *_, d in iter_messages(folder)
                      if t == f'{ns}/events']
            assert [e['event'] for e in logged] == kinds
            assert {e['session'] for e in logged} == {folder.name}


def decode_string(data):
    from rvcal_ros.bag.cdr import decode_string as dec
    return dec(data)


def _cells_model(tmp_path) -> str:
    """Write the three-placement model with setup B renamed B_2 (an underscore)."""
    text = (REPO / 'config' / 'rv3aj_paper_cells.yaml').read_text()
    path = tmp_path / 'cells.yaml'
    path.write_text(text.replace('name: B,', 'name: B_2,').replace('B.pivot', 'B_2.pivot'))
    return str(path)


def test_setup_parameter_is_recorded_and_validated_at_run_time(tmp_path):
    ns = '/setup'
    proc = start_recorder(tmp_path, ns, setup='A', model_file=_cells_model(tmp_path))
    with killed_at_end(proc):
        with RosClient('setup') as c:
            evs = c.collect(String, f'{ns}/events', QOS_LATCHED)
            poses = c.collect(JointState, f'{ns}/poses', QOS_LATCHED)
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            r = capture_until(c, f'{ns}/capture', lambda r: r.success)
            assert r.success and r.message.endswith('setup A'), r.message
            client = parameters(c, f'{ns}/recorder')
            res = set_param(c, client, 'setup', 'B_2')
            assert res.successful, res.reason
            r = c.call_trigger(f'{ns}/capture')
            assert r.success and r.message.endswith('setup B_2'), r.message
            for bad in ('B.2', 'has space', 'a/b'):
                res = set_param(c, client, 'setup', bad)
                assert not res.successful and 'setup' in res.reason, bad
                assert 'no dots, spaces' in res.reason, res.reason
            for bad in ('B', ''):                    # not one of the model's setups
                res = set_param(c, client, 'setup', bad)
                assert not res.successful, bad
                assert (f"setup {bad!r} is not in model 'rv3aj_paper_cells' (setups: A, B_2, "
                        "C)") in res.reason, res.reason
            d = _describe(c, client, ['setup'])['setup']
            assert d.additional_constraints == ("one of the model's setups: A, B_2, C, or a "
                                                "new pivot with role verify")
            (value,) = done(c, client.get_parameters(['setup'])).values
            assert value.string_value == 'B_2'
            assert c.spin_until(lambda: len(poses) == 2 and len(evs) == 3)
            assert [p.header.frame_id for p in poses] == ['A', 'B_2']
            got = [json.loads(e.data) for e in evs]
            assert got[0]['setup'] == 'A'                   # session_start
            assert [e['setup'] for e in got[1:]] == ['A', 'B_2']
            assert c.spin_until(lambda: statuses(status, f'{ns}/recorder')[-1]['setup']
                                == 'B_2')
            feeder.close()
        assert stop(proc) == 0


def test_a_setup_the_one_placement_model_lacks_is_refused(tmp_path):
    """
    The README's own ``ros2 param set /rvcal/recorder setup B`` on the shipped model.

    (It said "setup set to 'B'" and recorded captures 8-15 with it, which the offline
    calibration then refused.) The set is refused with the reason, the captures keep
    setup '', and a start with setup:=B gives one line and exit 2.
    """
    ns = '/onesetup'
    proc = start_recorder(tmp_path, ns, model_file=str(REPO / 'config' / 'rv3aj_paper.yaml'))
    with killed_at_end(proc):
        with RosClient('onesetup') as c:
            poses = c.collect(JointState, f'{ns}/poses', QOS_LATCHED)
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, dict(POSE), noise_deg=NOISE, topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            client = parameters(c, f'{ns}/recorder')
            res = set_param(c, client, 'setup', 'B')
            assert not res.successful
            assert ("setup 'B' is not in model 'rv3aj_paper' (it has one unnamed placement)"
                    in res.reason), res.reason
            d = _describe(c, client, ['setup'])['setup']
            assert d.additional_constraints == ("'' only: the model has one unnamed "
                                                "placement, or a new pivot with role verify")
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and not r.message.endswith('setup B'), r.message
            assert c.spin_until(lambda: len(poses) == 1)
            assert poses[0].header.frame_id == ''
            feeder.close()
        assert stop(proc) == 0, node_log(proc)
    cmd = node_command(RECORDER, params(tmp_path / 'log2', setup='B'))
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(tmp_path), capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2 and 'Traceback' not in p.stderr, p.stderr
    assert "setup 'B' is not in model 'rv3aj_paper' (it has one unnamed placement)" in \
        p.stderr, p.stderr


def test_setup_must_be_one_the_model_has():
    from rvcal_ros.poses.setups import setup_problem
    single = SimpleNamespace(name='m')                          # no setups at all
    unnamed = SimpleNamespace(name='m', setups=[SimpleNamespace(name='')])
    cells = SimpleNamespace(name='c', setups=[SimpleNamespace(name='A'), {'name': 'B'}])
    for model in (single, unnamed):
        assert setup_problem(model, '') == ''
        assert setup_problem(model, 'C-3') == ("setup 'C-3' is not in model 'm' (it has one "
                                               "unnamed placement)")
        assert 'no dots, spaces' in setup_problem(model, 'C.3')
    assert setup_problem(cells, 'A') == setup_problem(cells, 'B') == ''
    assert setup_problem(cells, 'C') == "setup 'C' is not in model 'c' (setups: A, B)"
    assert 'A, B' in setup_problem(cells, '')


def test_a_parameter_set_is_validated_whole_before_any_of_it_applies():
    from rvcal_ros.nodes.common import Spec, validate_parameters
    specs = {s.name: s for s in (Spec('window', 0.5, 'w', low=0.0), Spec('on', True, 'o'))}
    ok = [SimpleNamespace(name='window', value=2), SimpleNamespace(name='other', value='x')]
    assert validate_parameters(specs, ok) == ({'window': 2.0}, '')
    bad = [SimpleNamespace(name='window', value=1.0), SimpleNamespace(name='on', value=3)]
    values, why = validate_parameters(specs, bad)
    assert values == {} and why.startswith('parameter on=3 is invalid'), why


# ============================================================================ burst
def test_a_burst_of_waiting_captures_does_not_starve_the_other_services(tmp_path):
    ns = '/burst'
    timeout_s = 3.0
    proc = start_recorder(tmp_path, ns, still_timeout_s=timeout_s, stale_s=2.0)
    with killed_at_end(proc):
        with RosClient('burst') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            # the arm never settles: every capture waits its still_timeout_s
            feeder = JointFeeder(c, lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 100)},
                                 noise_deg=NOISE, topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            assert c.wait_for_service(f'{ns}/discard_last'), node_log(proc)
            client = parameters(c, f'{ns}/recorder')
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            futures = c.call_async(f'{ns}/capture', 200)    # each waits its still_timeout_s
            c.spin_for(0.3)
            dis = c.call_async(f'{ns}/discard_last')
            r = done(c, dis, 10.0)
            assert r.message == 'no pose to discard', r.message
            pending = sum(not f.done() for f in futures)
            (value,) = done(c, client.get_parameters(['still_tolerance_deg'])).values
            assert value.double_value == pytest.approx(0.1)
            res = set_param(c, client, 'stale_s', 2.5)
            assert res.successful, res.reason
            # answered while the burst waits: most captures are still waiting (each for its
            # still_timeout_s), not answered before the other services were
            assert pending > 150, pending
            assert any(not f.done() for f in futures), 'the parameters waited for the burst'
            assert c.spin_until(lambda: all(f.done() for f in futures), timeout_s + 30.0), \
                f'{sum(not f.done() for f in futures)} captures unanswered'
            replies = [f.result() for f in futures]
            assert not any(r.success for r in replies)
            assert all(re.match(r'J1 moved \d+\.\d+ deg', r.message) for r in replies), \
                {r.message for r in replies}
            # each waited for the arm its own still_timeout_s, not one after another: the
            # spin_until above gives them timeout_s + 30 s in all (200 in turn: 600 s)
            feeder.close()
        assert stop(proc) == 0, node_log(proc)


# ============================================================================ manners
def _describe(c, client, names):
    return dict(zip(names, done(c, client.describe_parameters(names)).descriptors))


def test_parameters_have_descriptors_and_are_validated_at_run_time(tmp_path):
    ns = '/params'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('params') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, lambda t: {**POSE, 'J2': 20.0 + 0.2 * (t % 100)},
                                 noise_deg=0.0, topic=f'{ns}/joint_states')
            client = parameters(c, f'{ns}/recorder')
            names = ['model_file', 'log_dir', 'ring_s', 'still_window_s',
                     'still_tolerance_deg', 'still_tolerance_mm', 'still_timeout_s', 'stale_s']
            d = _describe(c, client, names)
            assert all(d[n].description for n in names)
            assert [n for n in names if d[n].read_only] == ['model_file', 'log_dir', 'ring_s']
            assert _describe(c, client, ['setup'])['setup'].description
            for n in ('ring_s', 'still_window_s', 'still_tolerance_deg', 'still_tolerance_mm',
                      'still_timeout_s', 'stale_s'):
                (rng,) = d[n].floating_point_range
                assert rng.from_value < rng.to_value
            assert d['still_timeout_s'].floating_point_range[0].from_value == 0.0
            res = set_param(c, client, 'model_file', MODEL)
            assert not res.successful and 'read-only' in res.reason, res.reason
            for name, value in (('stale_s', -1.0), ('still_window_s', 'abc'),
                                ('still_window_s', 20.0), ('still_tolerance_deg', 0.0),
                                ('still_tolerance_mm', -1.0)):
                res = set_param(c, client, name, value)
                assert not res.successful and res.reason, (name, value)
            res = set_param(c, client, 'still_tolerance_deg', 0.05)
            assert res.successful, res.reason
            res = set_param(c, client, 'still_window_s', 1)          # an integer is fine
            assert res.successful, res.reason
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            delivered(c, feeder, 1.0 + LAG)
            r = c.call_trigger(f'{ns}/capture')        # 0.2 deg/s: 0.2 deg over 1 s
            assert not r.success, r.message
            assert re.match(r'J2 moved \d\.\d+ deg in the last 1 s \(tolerance 0.05 deg\)',
                            r.message), r.message
            feeder.close()
        assert stop(proc) == 0


@pytest.mark.parametrize('module', [RECORDER, 'rvcal_ros.nodes.sim_arm'])
@pytest.mark.parametrize('bad', [['-p', 'foo'], ['-r', 'bad'],
                                 ['--params-file', '/nonexistent/params.yaml']])
def test_unparsable_ros_args_give_one_line_and_exit_2(tmp_path, module, bad):
    cmd = node_command(module, {'model_file': MODEL}, bad)
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(tmp_path), capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert 'Traceback' not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ': error: ' in ln]
    assert len(lines) == 1 and lines[0].startswith('rvcal_'), p.stderr


def test_bad_setup_at_start_gives_one_line_and_exit_2(tmp_path):
    cmd = node_command(RECORDER, params(tmp_path / 'log', setup='a.b'))
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(tmp_path), capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2, p.stderr
    assert 'Traceback' not in p.stderr and 'setup' in p.stderr, p.stderr


def test_diagnostics_and_sim_time(tmp_path):
    """
    Status on /diagnostics too; with use_sim_time the times follow /clock.

    The status and event times follow /clock, and a pose's stamp follows the joint
    states' own time base.
    """
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    ns = '/simtime'
    sim_t0 = 1000 * 10**9                    # the simulation's clock starts at 1000 s
    proc = start_node(RECORDER, {**params(tmp_path / 'rec'), 'use_sim_time': True},
                      tmp_path, name='rec',
                      ros_args=['-r', f'__ns:={ns}', '-r', f'/joint_states:={ns}/joint_states'])
    with killed_at_end(proc):
        with RosClient('simtime') as c:
            diag = c.collect(DiagnosticArray, '/diagnostics', QOS_STATUS)
            evs = c.collect(String, f'{ns}/events', QOS_LATCHED)
            poses = c.collect(JointState, f'{ns}/poses', QOS_LATCHED)
            clock = c.publisher(Clock, '/clock', QOS_STATUS)
            t_start = time.monotonic()

            def sim_now():
                return sim_t0 + int((time.monotonic() - t_start) * 1e9)

            def tick():
                while not stopped.is_set():
                    s, ns_ = divmod(sim_now(), 10**9)
                    try:
                        clock.publish(Clock(clock=Time(sec=s, nanosec=ns_)))
                    except Exception:  # noqa: BLE001 - the client closed
                        return
                    stopped.wait(0.01)
            stopped = threading.Event()
            threading.Thread(target=tick, daemon=True).start()
            feeder = BytesFeeder(c, f'{ns}/joint_states',
                                 lambda t: pose_bytes(POSE, stamp_ns=sim_now()))
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert c.spin_until(lambda: any(int(v.get('messages_received', 0)) > 0 for v in
                                            statuses(diag, f'{ns}/recorder')), 15.0)
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success, r.message
            assert c.spin_until(lambda: len(poses) == 1 and len(evs) >= 2)
            ev = json.loads(evs[-1].data)
            assert ev['event'] == 'capture'
            assert sim_t0 < ev['stamp_ns'] == stamp_ns(poses[0]) < sim_now()
            assert sim_t0 < ev['time_ns'] < sim_now() + 10**9          # node clock
            mine = [m for m in diag if any(s.name == f'{ns}/recorder' for s in m.status)]
            assert mine and sim_t0 < stamp_ns(mine[-1]) < sim_now() + 10**9
            stopped.set()
            feeder.close()
        assert stop(proc) == 0


def test_sigterm_while_captures_wait_exits_cleanly(tmp_path):
    """
    Captures parked (coroutines waiting for the arm) do not hold the exit up.

    The executors are shut down and joined, the session finished.
    """
    ns = '/term'
    proc = start_recorder(tmp_path, ns, still_timeout_s=30.0, stale_s=5.0)
    with killed_at_end(proc):
        with RosClient('term') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = JointFeeder(c, lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 100)},
                                 topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            futures = c.call_async(f'{ns}/capture', 20)
            c.spin_for(1.0)
            assert not any(f.done() for f in futures)
            assert stop(proc, timeout=10.0) == 0, node_log(proc)    # in 10 s, or it raises
            feeder.close()
        text = node_log(proc)
        assert 'terminate called' not in text and 'Traceback' not in text, text[-3000:]
        assert 'session log finished' in text
        (folder,) = (tmp_path / 'rec').iterdir()
        assert (folder / 'metadata.yaml').exists()


def test_calibrator_outputs_are_logged_for_playback(tmp_path):
    """
    The calibrator's latched result, markers and calibrated URDF go into the session log.

    Under their topics and types, so a Foxglove or RViz playback shows them; the rosbags
    library reads the markers back.
    """
    from rosbags.highlevel import AnyReader
    from visualization_msgs.msg import Marker, MarkerArray

    from rvcal_ros.bag import session_topics
    from rvcal_ros.nodes.common import QOS_RESULT
    ns = '/logged'
    proc = start_node(RECORDER, params(tmp_path / 'rec'), tmp_path, name='rec',
                      ros_args=['-r', f'__ns:={ns}'])
    with RosClient('logged') as c:
        assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
        pubs = {k: c.publisher(t, f'{ns}/{k}', QOS_RESULT) for k, t in
                (('markers', MarkerArray), ('calibration', String),
                 ('robot_description', String))}
        for pub in pubs.values():
            assert c.wait_for_subscriber(pub)
        m = Marker(ns='pivots', id=3, type=Marker.SPHERE)
        m.header.frame_id = 'base_link'
        m.pose.position.x = 0.417
        pubs['markers'].publish(MarkerArray(markers=[m]))
        pubs['calibration'].publish(String(data='rvcal_result: 1'))
        pubs['robot_description'].publish(String(data='<robot name="r"/>'))
        c.spin_for(1.0)
    assert stop(proc) == 0, node_log(proc)
    (session,) = (tmp_path / 'rec').iterdir()
    topics = session_topics(session)
    assert topics[f'{ns}/markers'] == ('visualization_msgs/msg/MarkerArray', 1)
    assert topics[f'{ns}/calibration'][1] == topics[f'{ns}/robot_description'][1] == 1
    with AnyReader([session]) as reader:
        conns = [x for x in reader.connections if x.topic == f'{ns}/markers']
        (_, _, raw), = list(reader.messages(connections=conns))
        back = reader.deserialize(raw, conns[0].msgtype)
    assert back.markers[0].ns == 'pivots' and back.markers[0].pose.position.x == 0.417


# ============================================================================ stamps
HOUR = 3600 * 10**9


def _stamps_two_bases(kind: str):
    """Stamp of each next message: two time bases taking turns (``kind``)."""
    k = [0]
    t0 = time.time_ns()

    def stamp() -> int:
        k[0] += 1
        now = time.time_ns()
        if kind == 'hour':                      # t, t + 1 h, t, t + 1 h ...
            return now + (HOUR if k[0] % 2 else 0)
        return 5 * 10**9 + (now - t0) if k[0] % 2 else 0     # a small sim time, and 0
    return stamp


def _moving_j1(t):
    return {**POSE, 'J1': 10.0 + 20.0 * t}                    # 20 deg/s


def _stamp_feeders(c, topic, kind, q_of_t):
    """Feeders publishing the arm at 200 Hz in all, with stamps of two time bases."""
    if kind == 'two_publishers':                # two drivers, their clocks 1 s apart
        return [BytesFeeder(c, topic, lambda t, off=off: pose_bytes(
            q_of_t(t), stamp_ns=time.time_ns() - off), rate_hz=100.0)
            for off in (0, 10**9)]
    stamp = _stamps_two_bases(kind)
    return [BytesFeeder(c, topic, lambda t: pose_bytes(q_of_t(t), stamp_ns=stamp()))]


@pytest.mark.parametrize('kind', ['hour', 'sim_and_zero', 'two_publishers'])
def test_stamps_of_two_time_bases_never_capture_a_moving_arm(tmp_path, kind):
    """
    Stamps from two time bases, J1 moving at 20 deg/s: never captured.

    (It was captured from one sample in 3-5 of 6 tries.) The replies say the stamps jump
    back and forth; the arm still, they still refuse (the window is timed by the stamps,
    never by receive time), and one time base again captures.
    """
    ns = f'/bases_{kind}'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('bases') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeders = _stamp_feeders(c, topic, kind, _moving_j1)
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            for f in feeders:
                f.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            delivered(c, feeders[0], WINDOW + LAG)
            replies = []
            for _ in range(6):
                replies.append(c.call_trigger(f'{ns}/capture'))
                c.spin_for(0.3)
            assert not any(r.success for r in replies), [r.message for r in replies]
            for r in replies:
                assert 'jump back and forth' in r.message or 'stamp (zero)' in r.message, \
                    r.message
                assert 'timed by the stamps' in r.message, r.message
            assert c.spin_until(lambda: any(                         # and the status too
                v['stamps'] != 'ok' and v['level'] == bytes([1])
                for v in statuses(status, f'{ns}/recorder')[-2:]), 5.0)
            for f in feeders:                        # the arm still: refused all the same
                f.make = (lambda t, f=f, old=f.make: old(0.0))
            delivered(c, feeders[0], WINDOW + LAG)
            r = c.call_trigger(f'{ns}/capture')
            assert not r.success and 'timed by the stamps' in r.message, r.message
            for f in feeders[1:]:                    # one time base again: captured
                f.close()
            feeders[0].make = lambda t: pose_bytes(POSE)
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and r.message.startswith('pose 0 captured'), r.message
            k = int(re.search(r'\((\d+) samples\)', r.message).group(1))
            rate = 100.0 if kind == 'two_publishers' else 200.0
            assert k >= 0.5 * rate * WINDOW, r.message
            for f in feeders:
                f.close()
        assert stop(proc) == 0, node_log(proc)


def test_stamps_running_backwards_are_named(tmp_path):
    """
    The arm still, 200 Hz, every stamp 5 ms before the last: the reply says so.

    Not "only 0.00 s of data". Unstamped messages (zero) are timed by their receive
    time and capture.
    """
    ns = '/backwards'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('backwards') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            t0 = time.time_ns()
            feeder = BytesFeeder(c, topic, lambda t: pose_bytes(
                POSE, stamp_ns=t0 - int(t * 1e9)))
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            delivered(c, feeder, WINDOW + LAG)
            for _ in range(3):
                r = c.call_trigger(f'{ns}/capture')
                assert not r.success, r.message
                assert f'the JointState stamps on {topic} run backwards' in r.message, \
                    r.message
                assert 'only 0.00 s' not in r.message
                c.spin_for(0.2)
            feeder.make = lambda t: pose_bytes(POSE, stamp_ns=0)     # unstamped
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and r.message.startswith('pose 0 captured'), r.message
            feeder.close()
        assert stop(proc) == 0, node_log(proc)


def test_a_negative_stamp_is_logged_and_damages_nothing(tmp_path):
    """
    A JointState stamped before 1970 (sec < 0) among good ones.

    It is logged like any other (receive time as its publish time) and the session
    log stays whole: every capture and every JointState read back, no damage. (It used to
    leave half a record in the log: the session read back empty.)
    """
    ns = '/negative'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('negative') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = BytesFeeder(c, topic, lambda t: pose_bytes(POSE))
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            assert capture_until(c, f'{ns}/capture', lambda r: r.success).success
            bad = c.publisher(JointState, topic, QOS_STREAM)
            bad.publish(pose_bytes(POSE, stamp_ns=-5 * 10**9))
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 10.0)
            assert r.success and r.message.startswith('pose 1'), r.message
            feeder.close()
            published = feeder.published + 1
            # every message received before the stop (a message in flight is not logged)
            assert c.spin_until(lambda: any(int(v.get('messages_received', 0)) >= published
                                            for v in statuses(status, f'{ns}/recorder')),
                                15.0), node_log(proc)
        assert stop(proc) == 0, node_log(proc)
        assert 'a bug' not in node_log(proc), node_log(proc)[-3000:]
        (session,) = (tmp_path / 'rec').iterdir()
        from rvcal_ros.bag import open_session
        assert open_session(session).damaged() == []
        from rvcal_ros.bag.cdr import decode_joint_state
        stamps = [decode_joint_state(d).stamp_ns for top, *_, d in iter_messages(session)
                  if top == topic]
        assert len(stamps) == published and -5 * 10**9 in stamps
        assert [top for top, *_ in iter_messages(session)].count(f'{ns}/poses') == 2


def test_a_reset_while_a_capture_waits_refuses_that_capture(tmp_path):
    """
    A capture waiting for the arm when a reset starts a new session: refused.

    (It used to land, when the arm settled, as pose 0 of the session begun after it was
    asked for.) A capture asked after the reset is taken.
    """
    ns = '/resetwait'
    proc = start_recorder(tmp_path, ns, still_timeout_s=10.0, stale_s=2.0)
    with killed_at_end(proc):
        with RosClient('resetwait') as c:
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            poses = c.collect(JointState, f'{ns}/poses', QOS_LATCHED)
            feeder = JointFeeder(c, lambda t: {**POSE, 'J1': 10.0 + 5.0 * (t % 100)},
                                 topic=f'{ns}/joint_states')
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            assert c.wait_for_service(f'{ns}/reset'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            waiting = c.call_async(f'{ns}/capture')
            c.spin_for(0.5)
            assert not waiting.done()
            r = c.call_trigger(f'{ns}/reset')
            assert r.success, r.message
            feeder.q_deg = dict(POSE)                  # the arm settles
            assert c.spin_until(waiting.done, 10.0)
            r = waiting.result()
            assert not r.success and 'was reset while this capture waited' in r.message, \
                r.message
            r = c.call_trigger(f'{ns}/capture', timeout=15.0)
            assert r.success and r.message.startswith('pose 0 captured'), r.message
            c.spin_for(0.3)
            assert len(poses) == 1
            feeder.close()
        assert stop(proc) == 0, node_log(proc)


def test_ring_samples_are_the_tail_by_receive_time_across_the_wrap():
    """Ring.samples: the samples received since a time, oldest first, wherever the ring wrapped."""
    from rvcal_ros.poses.capture import Ring
    rng = np.random.default_rng(1)
    for n in (0, 3, 7, 8, 9, 20, 31):
        ring = Ring(8, 2)
        r = np.cumsum(rng.integers(0, 3, n))          # receive times, repeats allowed
        for k in range(n):
            ring.push(1000 + k, int(r[k]), k % 3 == 0, np.array([k, -k], dtype=float))
        held = np.arange(max(0, n - 8), n)
        for since in (-1, *(r[held] if n else ()), (r[-1] + 1) if n else 0):
            t, rr, z, q = ring.samples(int(since))
            want = held[r[held] >= since]
            assert list(t) == list(1000 + want) and list(rr) == list(r[want])
            assert list(z) == [k % 3 == 0 for k in want] and list(q[:, 0]) == list(want)


def test_a_prismatic_joint_is_judged_and_logged_in_mm(tmp_path):
    """
    The stillness test holds a prismatic joint to still_tolerance_mm, and says mm.

    The slide creeps 2 mm/s (0.6 mm over the window): as radians that was 0.034 "deg",
    within the 0.1 deg tolerance, and the creeping arm was captured.
    """
    from test_urdf_kinematics import urdf_model
    model = urdf_model()
    model_file = tmp_path / 'toy.yaml'
    model.save(model_file)
    ns = '/slide'
    still_q = np.radians([10.0, -20.0, 0.0, 30.0, 5.0])
    still_q[2] = 0.1234                          # metres
    creep = {'on': True}

    def make(t):
        from rvcal_ros.bag.cdr import encode_joint_state
        q = still_q.copy()
        if creep['on']:
            q[2] += 0.002 * t
        return encode_joint_state(time.time_ns(), model.joint_names, q)

    proc = start_recorder(tmp_path, ns, model_file=str(model_file), still_tolerance_mm=0.1)
    with killed_at_end(proc):
        with RosClient('slide') as c:
            evs = c.collect(String, f'{ns}/events', QOS_LATCHED)
            status = c.collect(DiagnosticArray, f'{ns}/status', QOS_STATUS)
            feeder = BytesFeeder(c, f'{ns}/joint_states', make)
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            feeder.start()
            assert wait_receiving(c, status, f'{ns}/recorder'), node_log(proc)
            delivered(c, feeder, WINDOW + LAG)
            r = c.call_trigger(f'{ns}/capture')
            assert not r.success, r.message
            m = re.match(rf'slide moved (\d+\.\d+) mm in the last {WINDOW:g} s '
                         r'\(tolerance 0\.1 mm\)$', r.message)
            assert m and 0.4 < float(m.group(1)) < 0.8, r.message
            creep['on'] = False
            r = capture_until(c, f'{ns}/capture', lambda r: r.success)
            assert r.success, r.message
            assert re.search(r'slide=123\.4\d\dmm .*tilt=30\.000deg', r.message), r.message
            assert c.spin_until(lambda: any(json.loads(e.data)['event'] == 'capture'
                                            for e in evs))
            ev = next(json.loads(e.data) for e in evs if json.loads(e.data)['event'] ==
                      'capture')
            assert set(ev['positions_mm']) == {'slide'} and 'slide' not in ev['positions_deg']
            assert ev['positions_mm']['slide'] > 123.0
            assert ev['positions_deg']['tilt'] == pytest.approx(30.0, abs=1e-6)
            feeder.close()


def test_a_best_effort_driver_is_recorded_and_an_unusable_publisher_named(tmp_path):
    """
    A driver publishing sensor-data QoS (best effort) is captured from, as a reliable one.

    (The recorder subscribed reliable: a best-effort publisher never matched, and the
    capture said only "no data yet: no JointState received".) Before it, a publisher the
    recorder cannot take (another type on the topic) is named in the refusal.
    """
    from rclpy.qos import qos_profile_sensor_data
    ns = '/besteffort'
    topic = f'{ns}/joint_states'
    proc = start_recorder(tmp_path, ns)
    with killed_at_end(proc):
        with RosClient('besteffort') as c:
            assert c.wait_for_service(f'{ns}/capture'), node_log(proc)
            wrong = c.publisher(String, topic, QOS_STREAM)
            deadline = time.monotonic() + 15.0
            while True:
                r = c.call_trigger(f'{ns}/capture')
                # the publishing node's name reaches the graph a little after the topic
                if 'none usable: /besteffort_' in r.message or time.monotonic() > deadline:
                    break
                c.spin_for(0.2)
            assert not r.success and r.message.startswith(
                f'no data yet: no JointState received on {topic} (1 publisher on {topic}, '
                'none usable: /besteffort_'), r.message
            assert 'publishes std_msgs/msg/String, not sensor_msgs/msg/JointState' in r.message
            c.node.destroy_publisher(wrong)
            feeder = BytesFeeder(c, topic, lambda t: pose_bytes(POSE),
                                 qos=qos_profile_sensor_data)
            assert feeder.pub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
            feeder.start()
            r = capture_until(c, f'{ns}/capture', lambda r: r.success, 20.0)
            assert r.success and r.message.startswith('pose 0'), r.message
            # subscribed best effort now; reliable before, while every publisher was
            assert 'subscribed best effort (a publisher offers only best effort)' in \
                node_log(proc), node_log(proc)
            assert [i.qos_profile.reliability for i in
                    c.node.get_subscriptions_info_by_topic(topic)] == \
                [ReliabilityPolicy.BEST_EFFORT]
            feeder.close()
        assert stop(proc) == 0, node_log(proc)
