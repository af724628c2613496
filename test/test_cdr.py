"""CDR encode/decode of JointState and String: exactness, interop, robustness."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvcal_ros.bag.cdr import (CdrError, decode_joint_state, decode_string, encode_joint_state,
                               encode_string)
from rvcal_ros.bag import msgdefs

NAMES = ['J1', 'J22', 'J333']


def test_known_layout_bytes():
    data = encode_joint_state(1_000_000_002, NAMES, [1.0, 2.0, 3.0], frame_id='ab')
    expected = bytes.fromhex(
        '00010000' '01000000' '02000000' '03000000' '616200' '00'  # stamp, frame_id + pad
        '03000000' '03000000' '4a310000' '04000000' '4a323200' '05000000' '4a33333300' '000000'
        '03000000' '00000000' '000000000000f03f' '0000000000000040' '0000000000000840'
        '00000000' '00000000')  # empty velocity / effort: no 8-byte alignment
    assert data == expected


def test_round_trip_and_empty_arrays():
    data = encode_joint_state(-1_700_000_000, ['a'], [], [], [0.5], frame_id='base')
    msg = decode_joint_state(data)
    assert msg.stamp_ns == -1_700_000_000 and msg.frame_id == 'base' and msg.names == ('a',)
    assert msg.position.size == 0 and msg.velocity.size == 0
    assert msg.effort.tolist() == [0.5] and msg.effort.dtype == np.float64


def test_string_round_trip():
    assert encode_string('hello') == bytes.fromhex('00010000' '06000000' '68656c6c6f00')
    assert decode_string(encode_string('{"é": 1}')) == '{"é": 1}'
    assert decode_string(memoryview(encode_string(''))) == ''


def test_every_truncation_and_bad_header_raise_cdr_error():
    data = encode_joint_state(5, NAMES, [1.0, 2.0, 3.0], [0.0] * 3, frame_id='f')
    for n in range(len(data)):
        with pytest.raises(CdrError):
            decode_joint_state(data[:n])
    with pytest.raises(CdrError, match='little-endian'):
        decode_joint_state(b'\x00\x00\x00\x00' + data[4:])
    with pytest.raises(CdrError):
        decode_string(b'\x00\x01\x00\x00\xff\xff\xff\xff')
    from rvcal_ros.errors import RvcalError
    assert issubclass(CdrError, RvcalError)      # bad input, not a bug


def test_trailing_junk_padding_is_tolerated():
    data = encode_joint_state(5, NAMES, [1.0, 2.0, 3.0])
    assert decode_joint_state(data + b'\x7f' * 8).position.tolist() == [1.0, 2.0, 3.0]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_never_crashes(raw):
    for decode in (decode_joint_state, decode_string):
        try:
            decode(b'\x00\x01\x00\x00' + raw)
        except CdrError:
            pass


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(stamp=st.integers(-2**31 * 10**9, 2**31 * 10**9 - 1),
       names=st.lists(st.text(st.characters(blacklist_categories=('Cs',),
                                            blacklist_characters='\x00'), max_size=8),
                      max_size=7),
       frame=st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                     max_size=5),
       data=st.data())
def test_round_trip_property(stamp, names, frame, data):
    n = len(names)
    pos = data.draw(st.lists(finite, min_size=n, max_size=n))
    vel = data.draw(st.sampled_from([[], [1.5] * n]))
    eff = data.draw(st.lists(finite, max_size=3))
    msg = decode_joint_state(encode_joint_state(stamp, names, pos, vel, eff, frame_id=frame))
    assert msg.stamp_ns == stamp and msg.frame_id == frame and list(msg.names) == names
    np.testing.assert_array_equal(msg.position, np.array(pos, dtype=float))
    np.testing.assert_array_equal(msg.velocity, np.array(vel, dtype=float))
    np.testing.assert_array_equal(msg.effort, np.array(eff, dtype=float))


def _rosbags_store():
    typesys = pytest.importorskip('rosbags.typesys')
    return typesys.get_typestore(typesys.Stores.ROS2_JAZZY)


@pytest.mark.parametrize('vel,eff', [([], []), ([0.1, 0.2, 0.3], []), ([], [4.0, 5.0, 6.0])])
def test_rosbags_agrees_both_ways(vel, eff):
    store = _rosbags_store()
    ours = encode_joint_state(3_000_000_004, NAMES, [1.0, 2.0, 3.0], vel, eff, frame_id='ab')
    msg = store.deserialize_cdr(ours, 'sensor_msgs/msg/JointState')
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 4)
    assert msg.name == NAMES and msg.position.tolist() == [1.0, 2.0, 3.0]
    assert store.serialize_cdr(msg, 'sensor_msgs/msg/JointState') == ours
    text = store.deserialize_cdr(encode_string('x y'), 'std_msgs/msg/String')
    assert text.data == 'x y'


def _padding_mask(data: bytes) -> np.ndarray:
    """Return True at bytes that carry content; padding bytes (always 0 in ours) are False."""
    mask = np.ones(len(data), bool)
    msg = decode_joint_state(data)
    pos = 16 + len(msg.frame_id) + 1

    def pad(to):
        nonlocal pos
        n = -(pos - 4) % to
        mask[pos:pos + n] = False
        pos += n

    pad(4)
    pos += 4
    for name in msg.names:
        pad(4)
        pos += 4 + len(name.encode()) + 1
    for arr in (msg.position, msg.velocity, msg.effort):
        pad(4)
        pos += 4
        if arr.size:
            pad(8)
            pos += 8 * arr.size
    assert pos == len(data)
    return mask


def test_rclpy_interop():
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 7, 8, 'ab'
    m.name, m.position, m.velocity = NAMES, [1.0, 2.0, 3.0], [0.0, -1.0, 2.5]
    ours = encode_joint_state(7_000_000_008, NAMES, [1.0, 2.0, 3.0], [0.0, -1.0, 2.5],
                              frame_id='ab')
    theirs = serialize_message(m)
    # the trap: rclpy pads to its estimated size with junk, and its padding is junk too
    assert len(theirs) >= len(ours)
    mask = _padding_mask(ours)
    a, b = np.frombuffer(ours, np.uint8), np.frombuffer(theirs[:len(ours)], np.uint8)
    assert (a[mask] == b[mask]).all() and (a[~mask] == 0).all()
    back = deserialize_message(ours, JointState)
    assert list(back.name) == NAMES and list(back.velocity) == [0.0, -1.0, 2.5]
    assert back.header.stamp.nanosec == 8 and back.header.frame_id == 'ab'
    assert serialize_message(String(data='hello')) == encode_string('hello')
    assert deserialize_message(encode_string('hi'), String).data == 'hi'


def test_msgdefs_match_installed_files():
    from pathlib import Path
    import json
    share = Path(__file__).resolve().parents[1] / '.venv' / 'share'
    if not share.is_dir():
        pytest.skip('no venv share directory')
    for type_name, text in msgdefs.MSG_TEXTS.items():
        assert (share / f'{type_name}.msg').read_text() == text
        hashes = json.loads((share / f'{type_name}.json').read_text())['type_hashes']
        assert hashes[0]['hash_string'] == msgdefs.type_hash(type_name)


def test_schema_text_layout():
    sep = '\n' + '=' * 80 + '\n'
    text = msgdefs.schema_text('sensor_msgs/msg/JointState')
    assert text == (msgdefs.MSG_TEXTS['sensor_msgs/msg/JointState']
                    + sep + 'MSG: std_msgs/Header\n' + msgdefs.MSG_TEXTS['std_msgs/msg/Header']
                    + sep + 'MSG: builtin_interfaces/Time\n'
                    + msgdefs.MSG_TEXTS['builtin_interfaces/msg/Time'])
    diag = msgdefs.schema_text('diagnostic_msgs/msg/DiagnosticArray')
    heads = [line for line in diag.splitlines() if line.startswith('MSG: ')]
    assert heads == ['MSG: diagnostic_msgs/DiagnosticStatus', 'MSG: diagnostic_msgs/KeyValue',
                     'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert msgdefs.schema_text('std_msgs/msg/String') == msgdefs.MSG_TEXTS['std_msgs/msg/String']
    with pytest.raises(KeyError):
        msgdefs.schema_text('foo_msgs/msg/Bar')
