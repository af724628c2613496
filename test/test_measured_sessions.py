"""
Sessions with measurements: the instrument's stream and the captured measurements in MCAP.

CDR of sensor_msgs/Range and geometry_msgs/PointStamped against rclpy's serializer and
rosbags, their schemas from the installed share folders; simulated sessions of a
``distance`` and a ``point`` instrument (extracted and captured) through ``rvcal
calibrate``, ``table`` and ``info``; captures without their measurement or with two for
one stamp skipped with a reason; still stretches where the instrument is missing or
moves counted; a measurement topic of the wrong type and a captured session without
``/rvcal/measurements`` refused in one line.
"""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvcal_ros.bag import SessionWriter, iter_messages, open_session, session_topics
from rvcal_ros.bag import msgdefs
from rvcal_ros.bag.cdr import CdrError, encode_stamped
from rvcal_ros.bag.measurements import MEASUREMENTS_TOPIC
from rvcal_ros.measurement import TYPES
from rvcal_ros.cli import main
from rvcal_ros.model import load_model
from rvcal_ros.poses.measured import average_over
from rvcal_ros.poses.table import read_table

from instrument_helpers import paper_variant

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
POINT, DISTANCE = TYPES['point'], TYPES['distance']
POINT_STAMPED, RANGE = POINT.message_type, DISTANCE.message_type


def encode_range(stamp_ns, range_m, frame_id=''):
    """Return a Range as a driver sends it (infrared, max_range 100 m): the bag layer CDR."""
    return encode_stamped(stamp_ns, frame_id, [('<B', 1), ('<5f', 4)],
                          (1, 0.0, 0.0, 100.0, range_m, 0.0))


def encode_point_stamped(stamp_ns, point, frame_id=''):
    return encode_stamped(stamp_ns, frame_id, [('<3d', 8)], [float(v) for v in point])


def decode_range(data):
    m = DISTANCE.read(data)
    return (m.stamp_ns, m.frame_id, (m.value[4],))


def decode_point_stamped(data):
    return POINT.read(data)


# ----- CDR and schemas ---------------------------------------------------------------------
def test_range_and_point_layout_and_round_trip():
    data = encode_range(7_000_000_008, 0.3125, 'A')
    assert data == bytes.fromhex('00010000' '07000000' '08000000' '02000000' '4100' '01' '00'
                                 '00000000' '00000000' '0000c842' '0000a03e' '00000000')
    assert decode_range(data) == (7_000_000_008, 'A', (0.3125,))
    data = encode_point_stamped(-1_500_000_000, (1.5, -2.0, 0.25), 'abc')
    assert decode_point_stamped(data) == (-1_500_000_000, 'abc', (1.5, -2.0, 0.25))
    for good, decode in ((encode_range(5, 1.0, 'st'), decode_range),
                         (encode_point_stamped(5, (1, 2, 3), 'st'), decode_point_stamped)):
        for n in range(len(good)):
            with pytest.raises(CdrError):
                decode(good[:n])


def test_rclpy_serializer_agrees():
    pytest.importorskip('rclpy')
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Range
    m = Range()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 7, 8, 'A'
    m.radiation_type, m.range, m.max_range = 1, 0.3125, 100.0
    ours, theirs = encode_range(7_000_000_008, 0.3125, 'A'), serialize_message(m)
    pad = 4 + 8 + 4 + 2 + 1              # the one padding byte after radiation_type
    assert len(theirs) == len(ours)
    assert ours[:pad] == theirs[:pad] and ours[pad + 1:] == theirs[pad + 1:]
    back = deserialize_message(ours, Range)
    assert back.range == pytest.approx(0.3125) and back.header.frame_id == 'A'
    p = PointStamped()
    p.header.stamp.sec, p.header.frame_id = 3, 'B'
    p.point.x, p.point.y, p.point.z = 0.1, -0.2, 0.3
    ours = encode_point_stamped(3_000_000_000, (0.1, -0.2, 0.3), 'B')
    theirs = serialize_message(p)
    pad = slice(4 + 8 + 4 + 2, 4 + 8 + 4 + 2 + 2)    # aligning the point to 8: junk in theirs
    assert len(theirs) == len(ours) and ours[pad] == b'\x00\x00'
    assert ours[:pad.start] == theirs[:pad.start] and ours[pad.stop:] == theirs[pad.stop:]
    assert deserialize_message(ours, PointStamped).point.y == -0.2


def test_rosbags_agrees():
    typesys = pytest.importorskip('rosbags.typesys')
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    ours = encode_point_stamped(3_000_000_004, (0.1, -0.2, 0.3), 'B')
    msg = store.deserialize_cdr(ours, POINT_STAMPED)
    assert (msg.point.x, msg.point.y, msg.point.z) == (0.1, -0.2, 0.3)
    assert store.serialize_cdr(msg, POINT_STAMPED) == ours
    ours = encode_range(3_000_000_004, 0.5, 'S')
    msg = store.deserialize_cdr(ours, RANGE)
    assert msg.range == 0.5 and msg.header.frame_id == 'S'
    assert store.serialize_cdr(msg, RANGE) == ours


def test_schemas_come_from_the_installed_share_folder():
    share = ROOT / '.venv' / 'share'
    if not share.is_dir():
        pytest.skip('no venv share directory')
    for type_name in (RANGE, POINT_STAMPED):
        assert msgdefs.msg_text(type_name) == (share / f'{type_name}.msg').read_text()
        hashes = json.loads((share / f'{type_name}.json').read_text())['type_hashes']
        assert msgdefs.type_hash(type_name) == hashes[0]['hash_string']
    text = msgdefs.schema_text(POINT_STAMPED)
    assert [ln for ln in text.splitlines() if ln.startswith('MSG: ')] == [
        'MSG: geometry_msgs/Point', 'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']


# ----- simulated sessions ------------------------------------------------------------------
@pytest.fixture(scope='module')
def sessions(tmp_path_factory):
    """Per instrument: its model file, an extracted and a captured session, the truth."""
    root = tmp_path_factory.mktemp('measured')
    out = {}
    for kind in ('point', 'distance'):
        model = root / f'{kind}.yaml'
        paper_variant(kind, '/tracker/point' if kind == 'point' else None).save(model)
        bag, cap, truth = root / f'{kind}_bag', root / f'{kind}_cap', root / f'{kind}_t.yaml'
        assert main(['simulate', '--model', str(model), '--out', str(bag), '--poses', '30',
                     '--seed', '5', '--truth-out', str(truth)]) == 0
        assert main(['simulate', '--model', str(model), '--out', str(cap), '--poses', '30',
                     '--seed', '6', '--captures', '--true-model', str(truth)]) == 0
        out[kind] = (model, bag, cap, truth)
    return out


@pytest.mark.parametrize('kind', ['point', 'distance'])
def test_simulated_sessions_carry_the_instrument(kind, sessions):
    model, bag, cap, _ = sessions[kind]
    want = {'point': ('/tracker/point', POINT_STAMPED),
            'distance': ('/instrument/range', RANGE)}[kind]
    topics = session_topics(cap)
    assert topics[want[0]][0] == want[1]
    assert topics[want[0]][1] == topics['/joint_states'][1]
    assert topics[MEASUREMENTS_TOPIC] == (want[1], 30)
    assert MEASUREMENTS_TOPIC not in session_topics(bag)
    qos = yaml.safe_load(open_session(cap).path.joinpath('metadata.yaml').read_text())
    offered = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
               for t in qos['rosbag2_bagfile_information']['topics_with_message_count']}
    assert 'transient_local' in str(offered[MEASUREMENTS_TOPIC]).lower() or \
        'durability: 1' in str(offered[MEASUREMENTS_TOPIC])


@pytest.mark.parametrize('kind', ['point', 'distance'])
@pytest.mark.parametrize('which', ['extracted', 'captured'])
def test_calibrate_sessions_with_measurements(kind, which, sessions, tmp_path, capsys):
    model, bag, cap, truth_file = sessions[kind]
    session = bag if which == 'extracted' else cap
    out = tmp_path / 'r.yaml'
    assert main(['calibrate', str(session), '--model', str(model), '--out', str(out)]) == 0
    err = capsys.readouterr().err
    assert f'30 poses {which}' in err and 'measured values from' in err
    res = yaml.safe_load(out.read_text())
    assert res['poses']['used'] >= 28
    truth = load_model(truth_file)
    m = load_model(model)
    for n, e in res['parameters'].items():
        if e['status'] == 'estimated' and m.layout.param(n).group == 'joint':
            assert abs(e['calibrated'] - truth.get(n)) < 6 * e['std'] + 1e-3, n
    assert res['residuals_mm']['after_rms'] < 0.3 * res['residuals_mm']['before_rms']


def test_table_of_a_captured_session_holds_its_measurements(sessions, tmp_path):
    model, _, cap, _ = sessions['point']
    out = tmp_path / 'cap.csv'
    assert main(['table', str(cap), '--model', str(model), '--out', str(out)]) == 0
    t = read_table(out, load_model(model))
    logged = [decode_point_stamped(d) for _, _, _, _, d in
              iter_messages(open_session(cap), [MEASUREMENTS_TOPIC])]
    np.testing.assert_allclose(t.values, np.array([m.value for m in logged]) * 1000.0,
                               rtol=1e-14)
    assert len(t.q) == 30


def test_info_names_the_measurement_topics(sessions, capsys):
    model, _, cap, _ = sessions['distance']
    assert main(['info', str(cap), '--model', str(model)]) == 0
    out = capsys.readouterr().out
    assert '/instrument/range: ' in out and f'{MEASUREMENTS_TOPIC}: 30 messages' in out


def _rewrite(src, dst, edit):
    """Copy a session, each message through edit(topic, data) -> [(topic, data), ...]."""
    types = {t: ty for t, (ty, _) in session_topics(src).items()}
    types.update({'/other/point': POINT_STAMPED})
    with SessionWriter(dst) as w:
        for t, ty in types.items():
            w.add_topic(t, ty, qos='reliable_transient_local' if t.startswith('/rvcal')
                        else 'reliable_volatile')
        for topic, _, log, _, data in iter_messages(open_session(src)):
            for t, d in edit(topic, data):
                w.write(t, d, log, log)


def _run(argv, capsys):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_captures_without_or_with_two_measurements_are_skipped(sessions, tmp_path, capsys):
    model, _, cap, _ = sessions['point']
    seen = []

    def edit(topic, data):
        if topic != MEASUREMENTS_TOPIC:
            return [(topic, data)]
        seen.append(1)
        n = len(seen) - 1
        if n == 3:
            return []                                   # capture 3 has no measurement
        if n == 7:
            return [(topic, data), (topic, data)]       # capture 7 has two
        return [(topic, data)]
    dst = tmp_path / 'edited'
    _rewrite(cap, dst, edit)
    out = tmp_path / 'r.yaml'
    code, err = _run(['calibrate', str(dst), '--model', str(model), '--out', str(out)], capsys)
    assert code == 0
    res = yaml.safe_load(out.read_text())
    assert res['poses']['total'] == 30 and res['poses']['used'] == 28
    reasons = {e['index']: e['reason'] for e in res['poses']['skipped']}
    assert reasons[3] == 'no_measurement' and reasons[7].startswith('two_measurements')
    assert 'skipped 2 of 30 poses' in ' '.join(err)


def test_still_stretches_without_a_still_instrument_are_not_poses(sessions, tmp_path, capsys):
    model, bag, _, _ = sessions['point']
    # find the holds: extract from the untouched session first
    from rvcal_ros.poses.session import load_poses
    m = load_model(model)
    poses = load_poses(bag, m)
    spans = poses.spans
    assert len(spans) == 30

    def edit(topic, data):
        if topic != '/tracker/point':
            return [(topic, data)]
        msg = decode_point_stamped(data)
        t = msg.stamp_ns / 1e9
        if spans[2, 0] - 0.01 <= t <= spans[2, 1] + 0.01:
            return []                                   # tracker lost over hold 2
        if spans[5, 0] <= t <= spans[5, 1]:             # drifting 5 mm over hold 5
            f = (t - spans[5, 0]) / (spans[5, 1] - spans[5, 0])
            p = np.array(msg.value) + np.array([0.005 * f, 0.0, 0.0])
            return [(topic, encode_point_stamped(msg.stamp_ns, p, msg.frame_id))]
        return [(topic, data)]
    dst = tmp_path / 'edited'
    _rewrite(bag, dst, edit)
    out = tmp_path / 'r.yaml'
    code, err = _run(['calibrate', str(dst), '--model', str(model), '--out', str(out)], capsys)
    assert code == 0, err
    text = ' '.join(err)
    assert '28 poses extracted' in text
    assert '1 still stretch not used: instrument missing' in text
    assert '1 still stretch not used: instrument moved more than 0.5 mm' in text
    # a looser tolerance takes the drifting hold
    code, err = _run(['calibrate', str(dst), '--model', str(model), '--measurement-still',
                      '6', '--out', str(out)], capsys)
    assert code == 0 and '29 poses extracted' in ' '.join(err)


def test_average_over_spans():
    t = np.arange(0.0, 10.0, 0.01)
    v = np.zeros((len(t), 1))
    v[(t > 4) & (t < 6), 0] = np.linspace(0, 2, int(np.sum((t > 4) & (t < 6))))
    mean, why = average_over(t, v, np.array([[1.0, 2.0], [4.2, 5.8], [20.0, 21.0]]), 0.5)
    assert why[0] == '' and mean[0, 0] == 0.0
    assert why[1].startswith('instrument moved') and why[2].startswith('instrument missing')


def test_refusals(sessions, tmp_path, capsys):
    model, bag, cap, _ = sessions['point']
    # the model's topic of the wrong type
    d = yaml.safe_load(Path(model).read_text())
    d['measurement']['topic'] = '/joint_states'
    wrong = tmp_path / 'wrong.yaml'
    wrong.write_text(yaml.safe_dump(d))
    out = tmp_path / 'r.yaml'
    code, err = _run(['calibrate', str(bag), '--model', str(wrong), '--out', str(out)], capsys)
    assert code == 2 and len(err) == 1 and 'measurement topic /joint_states is ' \
        'sensor_msgs/msg/JointState; a point instrument publishes ' \
        'geometry_msgs/msg/PointStamped' in err[0]
    # a captured session without /rvcal/measurements
    with SessionWriter(tmp_path / 'nomeas2') as w:     # without the topic at all
        for t, (ty, _) in session_topics(cap).items():
            if t != MEASUREMENTS_TOPIC:
                w.add_topic(t, ty)
        for topic, _, log, _, data in iter_messages(open_session(cap)):
            if topic != MEASUREMENTS_TOPIC:
                w.write(topic, data, log, log)
    code, err = _run(['calibrate', str(tmp_path / 'nomeas2'), '--model', str(model), '--out',
                      str(out)], capsys)
    assert code == 2 and f'no {MEASUREMENTS_TOPIC}' in err[-1]
    # two streams of the type and no topic named: which one?
    d['measurement'].pop('topic')
    anon = tmp_path / 'anon.yaml'
    anon.write_text(yaml.safe_dump(d))
    dst = tmp_path / 'two'

    def twice(t, data):
        return [(t, data)] + ([('/other/point', data)] if t == '/tracker/point' else [])
    _rewrite(bag, dst, twice)
    code, err = _run(['calibrate', str(dst), '--model', str(anon), '--out', str(out)], capsys)
    assert code == 2 and 'set measurement.topic' in err[-1]
    # a stream of joint states only
    joints = tmp_path / 'joints'
    with SessionWriter(joints) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for topic, _, log, _, data in iter_messages(open_session(bag), ['/joint_states']):
            w.write(topic, data, log, log)
    code, err = _run(['calibrate', str(joints), '--model', str(anon), '--out', str(out)],
                     capsys)
    assert code == 2 and 'no geometry_msgs/msg/PointStamped topic' in err[-1]
    assert not out.exists()


def test_verify_bag_sessions_and_their_recorded_instrument(sessions, tmp_path, capsys):
    model, bag, cap, _ = sessions['point']
    result, out = tmp_path / 'r.yaml', tmp_path / 'v.yaml'
    assert main(['calibrate', str(bag), '--model', str(model), '--out', str(result)]) == 0
    assert main(['verify', str(result), str(cap), '--out', str(out)]) == 0
    s = yaml.safe_load(out.read_text())['sessions'][0]
    assert s['poses'] == 30 and s['nominal_rms_mm'] > 3 * s['rms_mm']
    assert 0.6 < s['rms_mm'] / s['predicted_rms_mm'] < 1.6
    # a session log recorded with another instrument, or for another robot
    dmodel, dbag, _, _ = sessions['distance']
    ball = tmp_path / 'ball'
    assert main(['simulate', '--model', str(PAPER), '--out', str(ball), '--poses', '12',
                 '--seed', '1']) == 0
    six = tmp_path / 'six'
    assert main(['simulate', '--model', str(ROOT / 'config' / 'ur_like_6axis.yaml'),
                 '--out', str(six), '--poses', '12', '--seed', '1']) == 0
    ball_result = tmp_path / 'b.yaml'
    assert main(['calibrate', str(ball), '--model', str(PAPER), '--out',
                 str(ball_result)]) == 0
    out.unlink()
    for res, session, what in ((result, dbag, 'recorded with a distance instrument'),
                               (ball_result, cap, 'recorded with a point instrument'),
                               (result, six, 'was recorded for robot')):
        capsys.readouterr()
        code, err = _run(['verify', str(res), str(session), '--out', str(out)], capsys)
        assert code == 2 and len(err) == 1 and what in err[0], err
        assert not out.exists()


def test_verify_captures_stay_out_when_a_capture_lacks_its_measurement(sessions, tmp_path,
                                                                       capsys):
    """A skipped capture must not shift the roles: the verify captures stay the same poses."""
    from rvcal_ros.bag.cdr import decode_string, encode_string
    model, _, cap, _ = sessions['point']
    seen = []

    def edit(topic, data):
        if topic == MEASUREMENTS_TOPIC:
            seen.append(1)
            return [] if len(seen) == 4 else [(topic, data)]    # capture 3: none
        if topic == '/rvcal/events':
            event = json.loads(decode_string(data))
            if event.get('event') == 'capture' and event.get('index') in (10, 20):
                event['role'] = 'verify'
                return [(topic, encode_string(json.dumps(event)))]
        return [(topic, data)]
    dst = tmp_path / 'edited'
    _rewrite(cap, dst, edit)
    out = tmp_path / 'r.yaml'
    code, err = _run(['calibrate', str(dst), '--model', str(model), '--out', str(out)], capsys)
    assert code == 0, err
    res = yaml.safe_load(out.read_text())
    assert res['verify']['indices'] == [10, 20]
    assert res['poses']['used'] == 27


def test_a_column_read_as_two_names_is_refused(sessions, tmp_path, capsys):
    model, _, cap, _ = sessions['point']
    table = tmp_path / 't.csv'
    assert main(['table', str(cap), '--model', str(model), '--out', str(table)]) == 0
    capsys.readouterr()
    for columns in ('y=x', 'x=z,y=z'):
        code, err = _run(['calibrate', str(table), '--model', str(model), '--columns',
                          columns], capsys)
        assert code == 2 and len(err) == 1, err
        assert "column 'x'" in err[0] or "column 'z'" in err[0]
        assert 'would be read as both' in err[0]


def test_a_gross_disagreement_names_units_columns_or_frame_not_backlash(sessions, tmp_path,
                                                                        capsys):
    """A table whose y column holds x (what --columns y=x read): not backlash."""
    import csv
    model, _, cap, _ = sessions['point']
    table = tmp_path / 't.csv'
    assert main(['table', str(cap), '--model', str(model), '--out', str(table)]) == 0
    rows = list(csv.reader(table.read_text().splitlines()))
    x, y = rows[0].index('x'), rows[0].index('y')
    with open(tmp_path / 'yx.csv', 'w', newline='') as f:
        csv.writer(f).writerows([rows[0]] + [r[:y] + [r[x]] + r[y + 1:] for r in rows[1:]])
    capsys.readouterr()
    assert main(['calibrate', str(tmp_path / 'yx.csv'), '--model', str(model)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith('unexplained by the noise'))
    assert 'the fit and the data disagree grossly' in line and 'units' in line
    assert 'not backlash, compliance or heat' in line
    verdict = next(ln for ln in out.splitlines() if ln.startswith('verdict'))
    assert 'disagree grossly' in verdict and 'look for its cause' not in verdict


def test_two_frames_interleaved_on_one_topic_are_named(sessions, tmp_path, capsys):
    """Two trackers on one topic (frames 200 mm apart): named, not 'instrument moved'."""
    model, bag, _, _ = sessions['point']
    seen = []

    def edit(topic, data):
        if topic != '/tracker/point':
            return [(topic, data)]
        seen.append(1)
        msg = decode_point_stamped(data)
        if len(seen) % 2:
            return [(topic, data)]
        p = np.array(msg.value) + np.array([0.2, 0.0, 0.0])
        return [(topic, encode_point_stamped(msg.stamp_ns, p, 'tracker_b'))]
    dst = tmp_path / 'two'
    _rewrite(bag, dst, edit)
    code, err = _run(['calibrate', str(dst), '--model', str(model)], capsys)
    assert code == 2 and len(err) == 1, err
    assert "/tracker/point carries 2 frame_ids ('' " in err[0]
    assert "'tracker_b'" in err[0] and 'interleaved' in err[0]
    assert 'moved' not in err[0]


@pytest.mark.parametrize('where', ['events', 'stream'])
def test_captures_in_a_frame_changed_mid_session_are_refused(where, sessions, tmp_path,
                                                             capsys):
    """A tracker re-referenced after capture 7: its captures from pose 8 are named."""
    from rvcal_ros.bag.cdr import decode_string, encode_string
    model, _, cap, _ = sessions['point']
    stamps = []
    for _, _, _, _, d in iter_messages(open_session(cap), ['/rvcal/events']):
        e = json.loads(decode_string(d))
        if e.get('event') == 'capture':
            stamps.append(e['stamp_ns'])
    change = stamps[8] - 500_000_000          # before capture 8's window

    def edit(topic, data):
        if where == 'events' and topic == '/rvcal/events':
            e = json.loads(decode_string(data))
            if e.get('event') == 'capture':
                e.setdefault('measurement', {})['frame_id'] = (
                    'tracker' if e['index'] < 8 else 'tracker_re')
                return [(topic, encode_string(json.dumps(e)))]
        if where == 'stream' and topic == '/tracker/point':
            msg = decode_point_stamped(data)
            if msg.stamp_ns >= change:
                return [(topic, encode_point_stamped(msg.stamp_ns, msg.value, 'tracker_re'))]
        return [(topic, data)]
    dst = tmp_path / 'moved'
    _rewrite(cap, dst, edit)
    code, err = _run(['calibrate', str(dst), '--model', str(model)], capsys)
    assert code == 2 and len(err) == 1, err
    first = 'tracker' if where == 'events' else ''      # the simulated stream's: ''
    assert f"2 frame_ids ({first!r} 8, 'tracker_re' 22 captures)" in err[0], err
    assert "pose 8 the first in 'tracker_re'" in err[0] and 're-referencing' in err[0]
