"""The recorder's capture core (rvcal_ros.poses.capture, output.status), without ROS."""
from pathlib import Path

import numpy as np
import pytest

from rvcal_ros.bag.cdr import encode_joint_state
from rvcal_ros.bag.joint_states import learn_layout, match_layout, tail_fits
from rvcal_ros.output.status import ERROR, OK, WARN, recorder_status
from rvcal_ros.errors import CaptureRefusal as Refusal
from rvcal_ros.poses.capture import (BATCH_N, CaptureBook, JointIntake,
                                     capture_reply, rivals_text)

MS = 1_000_000
NAMES = ['J1', 'J2']
TOPIC = '/joint_states'
TOL = np.array([0.1, 0.1])           # deg
TO_DEG = 180.0 / np.pi
PAPER = Path(__file__).resolve().parents[1] / 'config' / 'rv3aj_paper.yaml'


class Log:
    """A stand-in session log: keeps the records it is given."""

    def __init__(self, refuse=False):
        self.records, self.refuse = [], refuse

    def write_all(self, records):
        if self.refuse:
            return len(records)
        self.records.extend(records)
        return 0


def intake(log=None, capacity=1000):
    warned, bugs = [], []
    log = log or Log()
    got = JointIntake(NAMES, capacity, TOPIC, log.write_all, warned.append,
                      lambda: bugs.append(1))
    return got, log, warned, bugs


def feed(it, n, q=(0.1, 0.2), t0=10**18, r0=10**9, period=5 * MS, names=NAMES, **kw):
    for k in range(n):
        data = encode_joint_state(t0 + k * period, names, q, **kw)
        it.queue(data, t0 + k * period, r0 + k * period)
    it.drain()
    return r0 + (n - 1) * period


def window(it, mono, stale_s=0.5):
    return it.window(mono, 0.5, stale_s, TOL, ['deg', 'deg'], TO_DEG, lambda: 'no publisher')


def test_a_still_stream_gives_its_window_and_every_message_is_logged():
    it, log, warned, bugs = intake()
    last = feed(it, 300)
    w = window(it, last)
    assert w.samples == 101 and w.mean == pytest.approx([0.1, 0.2])
    assert len(log.records) == 300 and log.records[0][0] == TOPIC
    assert it.received == it.arm_received == 300 and not warned and not bugs


def test_a_batch_is_taken_every_batch_n_messages():
    it, log, _, _ = intake()
    data = encode_joint_state(1, NAMES, [0.0, 0.0])
    due = [it.queue(data, 1, 10**12 + k) for k in range(2 * BATCH_N)]
    # the first message is taken at once (no batch yet), then every BATCH_N
    assert due.count(True) == 2 and due[0] and len(log.records) == BATCH_N + 1


def test_no_data_yet_says_what_the_graph_says():
    it, _, _, _ = intake()
    with pytest.raises(Refusal, match=r'^no data yet: no JointState received on '
                                      r'/joint_states \(no publisher\)$'):
        window(it, 10**9)


def test_stale_and_other_messages_are_said():
    it, _, _, _ = intake()
    last = feed(it, 200)
    feed(it, 3, q=(0.5,), names=['gripper'], r0=last + MS)
    with pytest.raises(Refusal, match=r'arm data is stale: .* arrived 1\.00 s ago '
                                      r'\(stale_s 0\.5\); 3 other JointStates since'):
        window(it, last + 1000 * MS)
    assert it.malformed['unknown_names_only'] == 3


def test_a_fresh_malformed_message_refuses_and_is_warned_once():
    it, _, warned, _ = intake()
    last = feed(it, 200)
    feed(it, 2, q=(np.nan, 0.0), r0=last + MS)
    with pytest.raises(Refusal, match=r'^JointState on /joint_states .*within the last 0\.5 s'):
        window(it, last + 2 * MS)
    assert it.malformed['nan_or_inf'] == 2 and len(warned) == 1 and 'nan_or_inf' in warned[0]


def test_undecodable_bytes_are_logged_counted_not_ringed():
    it, log, _, _ = intake()
    it.queue(b'\x00\x01\x00\x00garbage', 1, 1)
    it.drain()
    assert it.malformed['undecodable'] == 1 and it.arm_received == 0
    assert len(log.records) == 1 and it.ring.size == 0


def test_records_the_log_refuses_are_counted():
    it, _, _, _ = intake(Log(refuse=True))
    feed(it, 5)
    assert it.unlogged == 5


def test_a_moving_arm_says_wait():
    it, _, _, _ = intake()
    last = feed(it, 200)
    feed(it, 20, q=(0.3, 0.2), t0=10**18 + 200 * 5 * MS, r0=last + 5 * MS)
    with pytest.raises(Refusal) as e:
        window(it, last + 100 * MS)
    assert e.value.wait and 'J1 moved' in str(e.value)


def test_one_layout_decoder_learns_matches_and_checks_the_tail():
    data = encode_joint_state(5, ['x', 'J2', 'J1'], [1.0, 2.0, 3.0], velocity=[0.0] * 3)
    lay = learn_layout(data, NAMES)
    assert lay.kind is None and list(lay.index) == [2, 1] and lay.n == 3
    q = np.frombuffer(data, '<f8', lay.n, lay.offset)[lay.index]
    assert list(q) == [3.0, 2.0] and tail_fits(data, lay.end)
    other = encode_joint_state(9, ['x', 'J2', 'J1'], [4.0, 5.0, 6.0])
    assert match_layout(other, [lay]) is lay
    assert match_layout(other[:-4], [lay]) is None                  # its tail cut
    assert match_layout(encode_joint_state(9, NAMES, [0, 0]), [lay]) is None


def test_the_book_keeps_setups_repeats_and_the_instrument_frame():
    book = CaptureBook()
    q = np.array([0.1, 0.2])
    assert book.add(q, 'A', TOL, TO_DEG) == ''
    assert book.add(q, 'B', TOL, TO_DEG) == ''                  # another placement
    assert 'same as pose 0' in book.add(q + 1e-5, 'A', TOL, TO_DEG)
    assert book.repeats == {2: 0} and book.repeats_text() == 'pose 2 same as pose 0'
    assert book.instrument_frame('s1') is None
    book.frame = ('s1', 'tracker')
    assert book.instrument_frame('s1') == 'tracker' and book.instrument_frame('s2') is None
    book.discard()
    assert len(book) == 2 and book.repeats == {}
    book.clear()
    assert len(book) == 0 and book.instrument_frame('s1') is None


def test_the_capture_reply():
    assert capture_reply('J1 1.000 deg', 3, 101, '', 'A', 'verify', '') == \
        'pose 3 captured: J1 1.000 deg (101 samples), setup A, role verify'


def test_rivals_name_the_other_nodes_not_this_one():
    me = '/rvcal/recorder'
    assert rivals_text(me, '/rvcal/capture', 1, [], {'/rvcal/events': [me]}) == ''
    text = rivals_text(me, '/rvcal/capture', 2, [me, '/x/rec'],
                       {'/rvcal/events': [me, '/x/rec'], '/rvcal/poses': [me]})
    assert text == ('another recorder answers /rvcal/capture (node /x/rec); 1 other '
                    'publisher on /rvcal/events (/x/rec)')


def test_the_status_levels_and_keys():
    base = dict(poses=2, rate_hz=100.0, arm_rate_hz=100.0, received=5, arm=5, age_s=0.01,
                last_refusal='', log_path='/tmp/s', session='s', setup='', log_up=True,
                log_error='', unlogged=0, rivals='', stamps='', role='calibrate',
                instrument=None, wrong_type='', malformed={'nan_or_inf': 0}, repeats='')
    level, message, values = recorder_status(**base)
    assert level == OK and message == '2 poses, 100 Hz'
    assert values['arm_data_age_s'] == '0.01' and values['malformed.nan_or_inf'] == '0'
    assert list(values)[-1] == 'repeated_poses'
    level, message, _ = recorder_status(**{**base, 'malformed': {'nan_or_inf': 1}})
    assert level == WARN and message == '2 poses, 100 Hz, 1 malformed'
    level, message, values = recorder_status(**{**base, 'log_up': False, 'log_error': 'full',
                                                'arm': 0})
    assert level == ERROR and message.endswith('; full') and values['arm_data_age_s'] == 'none'


# ============================================================================ session
def live_session(tmp_path):
    import json

    from rvcal_ros.bag import JOINT_STATE, STRING
    from rvcal_ros.bag.cdr import decode_string
    from rvcal_ros.bag.session_log import SessionLog
    from rvcal_ros.model import load_model
    from rvcal_ros.poses.capture import LiveSession
    model = load_model(PAPER)
    topics = {'poses': '/rvcal/poses', 'events': '/rvcal/events'}
    log = SessionLog(tmp_path, model.name, [
        ('/rvcal/poses', JOINT_STATE, 'reliable_transient_local', 10),
        ('/rvcal/events', STRING, 'reliable_transient_local', 10)])
    published = []
    rec = LiveSession(log, model, topics, lambda key, data: published.append(
        (key, json.loads(decode_string(data)) if key == 'events' else data)), lambda: 7)
    rec.open('/rvcal/recorder', '')
    return rec, model, published


def still(model, q):
    from rvcal_ros.poses.window import StillWindow
    return StillWindow(np.asarray(q, dtype=float), 101, 10**18, 5 * 10**8)


def test_a_session_captures_discards_and_resets_as_the_replies_say(tmp_path):
    rec, model, published = live_session(tmp_path)
    assert [p[1]['event'] for p in published] == ['session_start']
    first = rec.session
    q = np.radians(np.arange(1, len(model.joint_names) + 1, dtype=float))
    tol = model.joint_tolerance(0.1, 0.1)
    reply = rec.capture(still(model, q), None, '', 'calibrate', tol)
    assert reply.startswith('pose 0 captured: ') and reply.endswith('(101 samples)')
    assert [k for k, _ in published] == ['events', 'poses', 'events']
    event = published[-1][1]
    assert event['event'] == 'capture' and event['index'] == 0 and event['time_ns'] == 7
    assert 'same as pose 0' in rec.capture(still(model, q), None, '', 'verify', tol)
    assert rec.discard() == 'pose 1 discarded; 1 poses left'
    reply = rec.reset(lambda: None, '/rvcal/recorder', '')
    assert reply.startswith(f'session {first} finished with 1 pose; new session ')
    assert len(rec.book) == 0 and rec.session != first
    with pytest.raises(Refusal, match='^no pose to discard$'):
        rec.discard()


def test_a_session_whose_log_is_down_refuses_and_publishes_nothing(tmp_path):
    rec, model, published = live_session(tmp_path)
    rec.log.close()
    n = len(published)
    with pytest.raises(Refusal):
        rec.capture(still(model, np.zeros(len(model.joint_names))), None, '', 'calibrate',
                    model.joint_tolerance(0.1, 0.1))
    assert len(published) == n and len(rec.book) == 0


# ============================================================================ instrument
def test_instrument_samples_judge_the_window_and_refuse_fresh_bad_ones():
    from rvcal_ros.poses.instrument import InstrumentRefusal, InstrumentSamples
    s = InstrumentSamples(1, maxlen=50)
    t0, r0 = 10**18, 10**9
    for k in range(200):                                     # only the last 50 kept
        s.push(t0 + k * 5 * MS, r0 + k * 5 * MS, False, np.array([100.0]), 'tracker')
    now = r0 + 199 * 5 * MS
    w = s.judge(now, t0 + 199 * 5 * MS, 100 * MS, 500 * MS, 0.5, '/range')
    assert w.mean == pytest.approx([100.0]) and w.frame_id == 'tracker'
    assert s.last_received() == now and len(s.messages) == 50
    assert s.count_bad('nan', now) and not s.count_bad('nan', now)
    with pytest.raises(InstrumentRefusal, match=r'^a measurement on /range with a non-finite '
                                                r'value within the last 0\.1 s \(2 so far\)'):
        s.judge(now, t0 + 199 * 5 * MS, 100 * MS, 500 * MS, 0.5, '/range')
    with pytest.raises(InstrumentRefusal, match='frame'):
        s.judge(now + 200 * MS, t0 + 199 * 5 * MS, 100 * MS, 500 * MS, 0.5, '/range',
                expect_frame='world')
