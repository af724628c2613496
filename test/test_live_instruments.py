"""
Live capture of an instrument: the simulated tracker, the recorder and the calibrator.

The real nodes run as processes (ros_helpers): ``rvcal_sim_arm`` playing a paper robot
measured by a simulated laser tracker (``point``: PointStamped in the sensor frame of
its truth) or laser tracer (``distance``: Range), the recorder capturing its holds
through ``/rvcal/capture``, the calibrator pairing ``/rvcal/measurements`` with
``/rvcal/poses``.
"""
import json

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState, Range
from std_msgs.msg import Int32, String

from rvcal_ros.estimation.calibrate import calibrate, instrument_baseline
from rvcal_ros.estimation.verify import held_out
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model import load_model
from rvcal_ros.nodes.common import QOS_LATCHED, QOS_RESULT, QOS_STATUS, QOS_STREAM

from instrument_helpers import DISTANCE_TOPIC, POINT_TOPIC, instrument_model
from ros_helpers import RosClient, node_log, start_node, stop

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

RATE = 100.0
HOLD_S = 2.0


def set_param(c, node: str, name: str, value) -> None:
    """Set one parameter of a node through its service (and wait for the answer)."""
    if isinstance(value, bool):
        pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, float):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    srv = f'{node}/set_parameters'
    client = c.node.create_client(SetParameters, srv)
    assert c.spin_until(client.service_is_ready, 15.0), srv
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name=name,
                                                                           value=pv)]))
    assert c.spin_until(future.done, 15.0), f'{srv}: no answer'
    assert future.result().results[0].successful, future.result().results[0].reason


def sim_arm(tmp, model, **extra):
    return start_node('rvcal_ros.nodes.sim_arm',
                      {'model_file': model, 'rate_hz': RATE, 'n_poses': 12, 'hold_s': HOLD_S,
                       'seed': 5, 'truth_out': str(tmp / 'truth.yaml'),
                       'speed_deg_s': 90.0, **extra}, tmp)


def values_of(msgs, kind):
    if kind == 'point':
        return np.array([[m.point.x, m.point.y, m.point.z] for m in msgs]) * 1000.0
    return np.array([[m.range] for m in msgs]) * 1000.0


@pytest.mark.parametrize('kind', ['point', 'distance'])
def test_sim_arm_publishes_its_instrument_and_stops_or_jitters_on_request(tmp_path, kind):
    model = instrument_model(tmp_path, kind)
    sim = sim_arm(tmp_path, model)
    msg_type, topic = ((PointStamped, POINT_TOPIC) if kind == 'point' else
                       (Range, DISTANCE_TOPIC))
    try:
        with RosClient() as c:
            states = c.collect(JointState, '/joint_states', QOS_STREAM)
            meas = c.collect(msg_type, topic, QOS_STREAM)
            hold = c.collect(Int32, '/rvcal/hold_index', QOS_RESULT)
            # a whole hold: from its start to the next move
            assert c.spin_until(lambda: hold and hold[-1].data == -1, 30.0), node_log(sim)
            assert c.spin_until(lambda: hold[-1].data >= 0, 30.0)
            h = hold[-1].data
            n_s, n_m = len(states), len(meas)
            assert c.spin_until(lambda: hold[-1].data != h, 30.0)
            q = np.array([m.position for m in states[n_s:]])
            got = meas[n_m:]
            assert len(got) > 0.5 * HOLD_S * RATE * 0.5
            assert {m.header.frame_id for m in got} == {'tracker' if kind == 'point' else
                                                        'station'}
            stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
            assert np.all(np.diff(stamps) > 0)
            # what the truth's instrument reads at the (encoder-noisy) joints of the hold:
            # the middle of the hold, away from the moves
            truth = load_model(tmp_path / 'truth.yaml')
            mid_q = q[len(q) // 3: 2 * len(q) // 3].mean(axis=0)
            v = values_of(got, kind)
            mid_v = v[len(v) // 3: 2 * len(v) // 3]
            inst = measurement_of(truth)
            want = inst.predict(truth, mid_q[None])[0]
            # a hold's encoder reading errs by noise_deg (0.01 deg) per joint: its 1-sigma
            # at the point, through the instrument's Jacobian (finite differences)
            h = 1e-6
            G = np.array([(inst.predict(truth, (mid_q + h * e)[None])[0] - want) / h
                          for e in np.eye(len(mid_q))])
            sigma = np.sqrt(np.sum(G ** 2)) * np.radians(truth.noise_deg)
            assert np.linalg.norm(mid_v.mean(axis=0) - want) < 4 * sigma + 0.05
            assert 0.02 < np.std(mid_v[:, 0]) < 0.1          # its noise, 0.05 mm
            # jitter: each sample off by up to 3 mm per component
            set_param(c, '/rvcal/sim_arm', 'measurement_jitter_mm', 3.0)
            c.spin_for(0.3)
            n = len(meas)
            assert c.spin_until(lambda: len(meas) > n + 50, 10.0)
            assert np.std(np.diff(values_of(meas[n:], kind)[:, 0])) > 1.0
            # stopped
            set_param(c, '/rvcal/sim_arm', 'measurement_publish', False)
            c.spin_for(0.3)
            n = len(meas)
            c.spin_for(1.0)
            assert len(meas) == n and len(states) > n_s
            set_param(c, '/rvcal/sim_arm', 'measurement_publish', True)
            assert c.spin_until(lambda: len(meas) > n + 10, 10.0)
    finally:
        assert stop(sim) == 0, node_log(sim)[-3000:]


# ============================================================================ recorder
WINDOW = 0.3


class Rig:
    """The simulated tracker, the recorder (and later the calibrator) of one session."""

    def __init__(self, c, tmp, model, sim, rec, meas_type=PointStamped):
        self.c, self.tmp, self.model, self.sim, self.rec = c, tmp, model, sim, rec
        self.hold = c.collect(Int32, '/rvcal/hold_index', QOS_RESULT)
        self.poses = c.collect(JointState, '/rvcal/poses', QOS_LATCHED)
        self.meas = c.collect(meas_type, '/rvcal/measurements', QOS_LATCHED)
        self.events = c.collect(String, '/rvcal/events', QOS_LATCHED)
        self.status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
        self.results = c.collect(String, '/rvcal/calibration', QOS_RESULT)
        self.states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)

    def in_hold(self, settle: float = WINDOW + 0.4) -> int:
        """Wait for the start of the next hold, then for a still window inside it."""
        c = self.c
        assert c.spin_until(lambda: self.hold, 30.0), node_log(self.sim)[-2000:]
        h = self.hold[-1].data
        assert c.spin_until(lambda: self.hold[-1].data not in (h, -1), 30.0)
        # settle s of the hold's joint states (at the arm's rate) received, not slept
        n = len(self.states) + int(np.ceil(settle * RATE))
        assert c.spin_until(lambda: len(self.states) >= n, 30.0 + settle), \
            node_log(self.sim)[-2000:]
        return self.hold[-1].data

    def capture(self):
        return self.c.call_trigger('/rvcal/capture', timeout=20.0)

    def capture_in_hold(self):
        self.in_hold()
        return self.capture()

    def captures(self) -> list:
        return [e for e in map(lambda m: json.loads(m.data), self.events)
                if e['event'] == 'capture']

    def recorder_status(self, name='recorder') -> dict:
        for m in reversed(self.status):
            for st in m.status:
                if st.name.endswith(name):
                    return {**{kv.key: kv.value for kv in st.values}, 'message': st.message}
        return {}


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('live_point')
    model = instrument_model(tmp, 'point', sigma_mm=0.05)
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': model, 'rate_hz': RATE, 'n_poses': 40, 'hold_s': HOLD_S,
                      'seed': 7, 'truth_out': str(tmp / 'truth.yaml'), 'speed_deg_s': 120.0},
                     tmp)
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': model, 'log_dir': str(tmp / 'rec'),
                      'still_window_s': WINDOW, 'still_tolerance_deg': 0.1,
                      'stale_s': 0.5, 'measurement_still_mm': 0.5}, tmp, name='rec')
    cal = start_node('rvcal_ros.nodes.calibrator',
                     {'model_file': model, 'log_dir': str(tmp / 'results')}, tmp, name='cal')
    procs = [sim, rec, cal]
    try:
        with RosClient() as c:
            assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
            r = Rig(c, tmp, model, sim, rec)
            r.procs = procs
            yield r
    finally:
        for p in procs:
            if p.poll() is None:
                assert stop(p) == 0, node_log(p)[-3000:]


def test_captures_carry_the_trackers_mean_at_the_poses_stamp(rig):
    for _ in range(3):
        r = rig.capture_in_hold()
        assert r.success, r.message
        assert 'measured' in r.message and 'mm (' in r.message
    truth = load_model(rig.tmp / 'truth.yaml')
    kind = measurement_of(truth)
    c = rig.c
    assert c.spin_until(lambda: len(rig.meas) >= 3 and len(rig.poses) >= 3, 15.0)
    caps = rig.captures()
    assert len(caps) == 3
    for pose, meas, ev in zip(rig.poses, rig.meas, caps):
        assert meas.header.stamp == pose.header.stamp
        assert meas.header.frame_id == pose.header.frame_id == ''
        assert ev['role'] == 'calibrate'
        v = np.array([meas.point.x, meas.point.y, meas.point.z]) * 1000.0
        np.testing.assert_allclose(v, ev['measurement']['values_mm'], atol=1e-6)
        assert ev['measurement']['samples'] >= 0.5 * WINDOW * RATE
        # the truth's tracker at the captured joints: encoder noise averaged, the
        # tracker's 0.05 mm over ~30 samples
        want = kind.predict(truth, np.array(pose.position)[None])[0]
        assert np.linalg.norm(v - want) < 0.25


def test_a_jittering_tracker_is_refused_as_not_still(rig):
    set_param(rig.c, '/rvcal/sim_arm', 'measurement_jitter_mm', 3.0)
    try:
        r = rig.capture_in_hold()
    finally:
        set_param(rig.c, '/rvcal/sim_arm', 'measurement_jitter_mm', 0.0)
    assert not r.success
    assert r.message.startswith('instrument not still: the measurement on /tracker/point '
                                'spread'), r.message
    assert 'measurement_still_mm 0.5' in r.message


def test_a_tracker_that_stops_publishing_is_refused(rig):
    # the recorder has heard the tracker (else it is "missing", not stale)
    assert rig.c.spin_until(lambda: int(rig.recorder_status().get('measurement.received', 0))
                            > 0, 30.0), rig.recorder_status()
    set_param(rig.c, '/rvcal/sim_arm', 'measurement_publish', False)
    try:
        rig.in_hold(settle=0.8)                    # the last sample 0.8 s old: stale
        r = rig.capture()
    finally:
        set_param(rig.c, '/rvcal/sim_arm', 'measurement_publish', True)
    assert not r.success
    assert r.message.startswith('instrument stale: the last measurement on /tracker/point '
                                'arrived'), r.message
    r = rig.capture_in_hold()                      # back: accepted again
    assert r.success, r.message


def test_a_measurement_topic_of_another_type_is_refused_in_one_line(rig):
    pub = rig.c.publisher(Vector3, POINT_TOPIC, QOS_STREAM)
    try:
        assert rig.c.spin_until(lambda: rig.recorder_status().get(
            'measurement.wrong_type') == '1', 15.0), rig.recorder_status()
        r = rig.capture_in_hold()
        assert not r.success
        assert r.message.startswith(
            'measurement topic /tracker/point carries geometry_msgs/msg/Vector3; a point '
            'instrument publishes geometry_msgs/msg/PointStamped (from /'), r.message
        assert '\n' not in r.message
        st = rig.recorder_status()
        assert 'Vector3' in st['message']
    finally:
        rig.c.node.destroy_publisher(pub)
    assert rig.c.spin_until(lambda: rig.recorder_status().get(
        'measurement.wrong_type_now') == 'ok', 15.0)
    r = rig.capture_in_hold()
    assert r.success, r.message
    assert rig.recorder_status()['measurement.wrong_type'] == '1'     # counted, once
    log = node_log(rig.rec)
    assert log.count('carries geometry_msgs/msg/Vector3') == 1


def test_verify_captures_carry_their_role(rig):
    set_param(rig.c, '/rvcal/recorder', 'role', 'verify')
    try:
        for _ in range(2):
            r = rig.capture_in_hold()
            assert r.success, r.message
            assert r.message.endswith(', role verify')
    finally:
        set_param(rig.c, '/rvcal/recorder', 'role', 'calibrate')
    assert [e['role'] for e in rig.captures()][-2:] == ['verify', 'verify']
    with pytest.raises(AssertionError, match="'calibrate' or 'verify'"):
        set_param(rig.c, '/rvcal/recorder', 'role', 'test')


def test_a_tracker_re_referenced_mid_session_is_refused_naming_its_frames(rig):
    r = rig.capture_in_hold()
    assert r.success, r.message
    assert rig.captures()[-1]['measurement']['frame_id'] == 'tracker'
    n = len(rig.captures())
    set_param(rig.c, '/rvcal/sim_arm', 'measurement_frame', 'tracker_re')
    try:
        r = rig.capture_in_hold()
    finally:
        set_param(rig.c, '/rvcal/sim_arm', 'measurement_frame', 'tracker')
    assert not r.success
    assert r.message.startswith("instrument frame changed: the measurements on "
                                "/tracker/point are now in frame_id 'tracker_re', this "
                                "session's captures so far in 'tracker'"), r.message
    assert 'start a new session' in r.message and '\n' not in r.message
    r = rig.capture_in_hold()                      # back in the session's frame
    assert r.success, r.message
    rig.c.spin_for(0.5)
    assert len(rig.captures()) == n + 1


# ============================================================================ calibrator
def test_the_calibrator_fits_the_measured_captures_and_reports_the_verify_ones(rig):
    while sum(e['role'] == 'calibrate' for e in rig.captures()) < 12:
        r = rig.capture_in_hold()
        assert r.success, r.message
    set_param(rig.c, '/rvcal/recorder', 'role', 'verify')
    try:
        while sum(e['role'] == 'verify' for e in rig.captures()) < 5:
            r = rig.capture_in_hold()
            assert r.success, r.message
    finally:
        set_param(rig.c, '/rvcal/recorder', 'role', 'calibrate')
    c = rig.c
    caps = rig.captures()
    assert c.spin_until(lambda: len(rig.meas) == len(rig.poses) == len(caps), 15.0)
    r = c.call_trigger('/rvcal/calibrate', timeout=60.0)
    assert r.success, r.message + node_log(rig.procs[2])[-3000:]
    n_cal = sum(e['role'] == 'calibrate' for e in caps)
    assert f'poses {n_cal}/{n_cal} used' in r.message
    assert '; verify: 5 poses kept out of the fit, realised ' in r.message
    assert c.spin_until(lambda: rig.results, 15.0)
    data = yaml.safe_load(rig.results[-1].data)
    ver = data['verify']
    assert ver['poses'] == 5
    assert ver['indices'] == [e['index'] for e in caps if e['role'] == 'verify']
    assert data['poses']['total'] == len(caps)
    # the same through the core, from the messages the recorder published
    model = load_model(rig.model)
    role = {(e['stamp_ns']): e['role'] for e in caps}
    stamp = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in rig.poses]
    q = np.array([p.position for p in rig.poses])
    by = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec:
          1000.0 * np.array([m.point.x, m.point.y, m.point.z]) for m in rig.meas}
    V = np.array([by[s] for s in stamp])
    fit = np.array([role[s] == 'calibrate' for s in stamp])
    res = calibrate(model, q[fit], values=V[fit])
    for name, p in data['parameters'].items():
        assert p['calibrated'] == pytest.approx(res.calibrated.get(name), abs=1e-6), name
    base, _ = instrument_baseline(model, q[fit], values=V[fit])
    want = held_out(res, q[~fit], values=V[~fit], baseline=base)
    for k in ('rms_mm', 'max_mm', 'nominal_rms_mm', 'predicted_rms_mm'):
        assert ver[k] == pytest.approx(want[k], abs=1e-4), k
    # of the size predicted, far below the nominal robot's
    assert ver['rms_mm'] < 2.5 * ver['predicted_rms_mm']
    assert ver['rms_mm'] < 0.2 * ver['nominal_rms_mm']
    # and the status, next to the predicted figure
    assert c.spin_until(lambda: 'verify.rms_mm' in rig.recorder_status('calibrator'),
                        15.0), rig.recorder_status('calibrator')
    st = rig.recorder_status('calibrator')
    assert float(st['verify.rms_mm']) == pytest.approx(ver['rms_mm'])
    assert float(st['verify.predicted_rms_mm']) == pytest.approx(ver['predicted_rms_mm'])
    assert 'verify: 5 poses kept out of the fit' in st['message']
    # issue 20: the verify captures decide the verdict, live as offline (the same function)
    v = data['verdict']
    assert v['evidence'] == 'verified' and v['poses'] == 5, v
    from rvcal_ros.estimation.accuracy import predict_accuracy
    from rvcal_ros.pipeline import judge
    acc = predict_accuracy(res, rng=np.random.default_rng(0))
    want = judge(res, acc, v['target_mm'], None, held_out(res, q[~fit], values=V[~fit]))
    assert v['status'] == want.status and v['realised_mm'] == pytest.approx(
        want.evidence.realised_mm, abs=1e-4)
    assert st['verdict_status'] == v['status'] and st['verified'] == 'true'


# ============================================================================ session log
def test_the_session_log_keeps_the_stream_and_the_captures(rig):
    from rclpy.serialization import deserialize_message

    from rvcal_ros.bag import iter_messages, session_topics
    n = len(rig.captures())
    assert stop(rig.rec) == 0, node_log(rig.rec)[-3000:]
    (session,) = (rig.tmp / 'rec').iterdir()
    topics = session_topics(session)
    assert topics[POINT_TOPIC][0] == 'geometry_msgs/msg/PointStamped'
    assert topics[POINT_TOPIC][1] > 5 * n * WINDOW * RATE * 0.5
    assert topics['/rvcal/measurements'] == ('geometry_msgs/msg/PointStamped', n)
    stamps = [deserialize_message(d, JointState).header.stamp
              for _, _, _, _, d in iter_messages(session, ['/rvcal/poses'])]
    poses = {(s.sec, s.nanosec) for s in stamps}
    assert len(poses) == n
    meas = [deserialize_message(d, PointStamped)
            for _, _, _, _, d in iter_messages(session, ['/rvcal/measurements'])]
    assert {(m.header.stamp.sec, m.header.stamp.nanosec) for m in meas} == poses
    assert [(m.point.x, m.point.y, m.point.z) for m in meas] == \
        [(m.point.x, m.point.y, m.point.z) for m in rig.meas]
    # the raw stream as received: every message the recorder logged decodes
    stream = [deserialize_message(d, PointStamped)
              for _, _, _, _, d in iter_messages(session, [POINT_TOPIC])]
    # the stream as received (re-referenced for a while), the captures in one frame: the
    # offline reader takes the log (no "two frames" refusal), each capture's frame kept in
    # its event; a table of it, through the reader calibrate uses (too few poses to fit)
    assert {m.header.frame_id for m in stream} == {'tracker', 'tracker_re'}
    assert {e['measurement']['frame_id'] for e in rig.captures()} == {'tracker'}
    from rvcal_ros.cli import main
    table = rig.tmp / 'captures.csv'
    assert main(['table', str(session), '--model', str(rig.model), '--out', str(table)]) == 0
    assert len(table.read_text().splitlines()) == 1 + n
