"""Session log: rosbag2-compatible writing, fast reading, killed writers, repair."""
import json
import os
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvcal_ros import bag
from rvcal_ros.bag import SessionError, SessionWriter
from rvcal_ros.bag.cdr import decode_joint_state, encode_joint_state, encode_string
from rvcal_ros.errors import RvcalError

from session_helpers import kill_when_ready

JS = 'sensor_msgs/msg/JointState'
NAMES = ['J1', 'J2', 'J3', 'J4', 'J5', 'J6']
T0 = 1_700_000_000_000_000_000
ROOT = Path(__file__).resolve().parents[1]


def _q(i):
    return np.arange(6) * 0.1 + i * 1e-3


def make_session(path, n=50, compression='zstd', chunk_size=1 << 20, **kw):
    with SessionWriter(path, compression=compression, chunk_size=chunk_size,
                       metadata={'rvcal_model': {'yaml': 'rvcal_model: 1\n'}}, **kw) as w:
        w.add_topic('/joint_states', JS, 'best_effort')
        w.add_topic('/rvcal/events', 'std_msgs/msg/String', 'reliable_transient_local', 1)
        for i in range(n):
            t = T0 + i * 10_000_000
            w.write('/joint_states', encode_joint_state(t, NAMES, _q(i)), t + 5, t)
        w.write('/rvcal/events', encode_string('{"event": "reset"}'), T0 + 1)
    return Path(path)


def rosbags_read(path):
    """
    Read the messages through rosbags (a bag folder).

    A bare .mcap file, which rosbags 0.10 does not open without metadata.yaml, is read
    through mcap's seeking reader + rosbags.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    if Path(path).is_file():
        from mcap.reader import make_reader
        with open(path, 'rb') as f:
            for schema, chan, msg in make_reader(f).iter_messages(log_time_order=True):
                out.append((chan.topic, msg.log_time,
                            store.deserialize_cdr(msg.data, schema.name)))
        return out
    with AnyReader([Path(path)], default_typestore=store) as r:
        for conn, t, raw in r.messages():
            out.append((conn.topic, t, r.deserialize(raw, conn.msgtype)))
    return out


# ---------------------------------------------------------------- writer layout
def test_folder_layout_and_metadata_yaml(tmp_path):
    path = make_session(tmp_path / 'sess')
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'sess_0.mcap']
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 51 and info['ros_distro'] == 'jazzy'
    assert info['relative_file_paths'] == ['sess_0.mcap']
    topic = info['topics_with_message_count'][0]
    assert topic['message_count'] == 50
    meta = topic['topic_metadata']
    assert meta['type_description_hash'].startswith('RIHS01_a13ee3a3')
    qos = yaml.safe_load(meta['offered_qos_profiles'])  # a string holding a YAML list
    assert qos[0]['reliability'] == 'best_effort' and qos[0]['history'] == 'keep_last'
    assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}


def test_mcap_records_as_rosbag2_writes_them(tmp_path):
    from mcap.reader import make_reader
    path = make_session(tmp_path / 'sess')
    with open(path / 'sess_0.mcap', 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schema = next(s for s in summary.schemas.values() if s.name == JS)
        assert schema.encoding == 'ros2msg'
        assert b'\nMSG: std_msgs/Header\n' in schema.data
        chan = next(c for c in summary.channels.values() if c.topic == '/rvcal/events')
        assert chan.message_encoding == 'cdr'
        assert 'durability: transient_local' in chan.metadata['offered_qos_profiles']
        assert chan.metadata['topic_type_hash'].startswith('RIHS01_')
        metas = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metas['rvcal_model'] == {'yaml': 'rvcal_model: 1\n'}
    inner = yaml.safe_load(metas['rosbag2']['serialized_metadata'])
    assert inner['version'] == 9 and inner['message_count'] == 51


def test_never_overwrites(tmp_path):
    make_session(tmp_path / 'sess')
    with pytest.raises(FileExistsError):
        SessionWriter(tmp_path / 'sess')
    (tmp_path / 'x.mcap').write_bytes(b'keep')
    with pytest.raises(FileExistsError):
        SessionWriter(tmp_path / 'x.mcap')
    assert (tmp_path / 'x.mcap').read_bytes() == b'keep'


# ---------------------------------------------------------------- interop with rosbags
def test_rosbags_reads_our_folder_and_file(tmp_path):
    for path in (make_session(tmp_path / 'sess'), make_session(tmp_path / 'one.mcap')):
        msgs = rosbags_read(path)
        js = [m for topic, _, m in msgs if topic == '/joint_states']
        assert len(js) == 50 and js[7].name == NAMES
        np.testing.assert_array_equal(js[7].position, _q(7))
        assert js[7].header.stamp.sec == (T0 + 70_000_000) // 10**9


@pytest.mark.parametrize('compression', ['none', 'zstd'])  # rosbags' mcap: zstd chunks only
def test_we_read_rosbags_writer(tmp_path, compression):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / 'rb'
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == 'zstd':
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    JointState = store.types[JS]
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    with writer:
        conn = writer.add_connection('/arm/joint_states', JS, typestore=store)
        for i in range(30):
            msg = JointState(Header(Time(1, i), 'base'), NAMES, _q(i), np.array([]),
                             np.array([]))
            writer.write(conn, T0 + i, store.serialize_cdr(msg, JS))
    got = list(bag.iter_messages(path))
    assert [g[2] for g in got] == [T0 + i for i in range(30)]
    assert got[3][0] == '/arm/joint_states' and got[3][1] == JS
    stream = bag.read_joint_states(path)
    assert stream.topic == '/arm/joint_states' and stream.positions.shape == (30, 6)
    np.testing.assert_allclose(stream.t, 1 + np.arange(30) * 1e-9)
    np.testing.assert_array_equal(stream.positions[5], _q(5))


# ---------------------------------------------------------------- reading
@pytest.mark.parametrize('compression', [None, 'lz4', 'zstd'])
def test_read_joint_states_compressions_and_chunks(tmp_path, compression):
    path = make_session(tmp_path / 's.mcap', n=500, compression=compression, chunk_size=2000)
    stream = bag.read_joint_states(path, joints=['J3', 'J1'])
    assert stream.joint_names == ['J3', 'J1'] and stream.topic == '/joint_states'
    assert stream.positions.shape == (500, 2)
    np.testing.assert_array_equal(stream.positions[:, 0], [_q(i)[2] for i in range(500)])
    np.testing.assert_allclose(stream.t, (T0 + np.arange(500) * 10_000_000) / 1e9)
    assert sum(stream.skipped.values()) == 0
    assert bag.session_topics(path) == {'/joint_states': (JS, 500),
                                        '/rvcal/events': ('std_msgs/msg/String', 1)}
    assert bag.session_metadata(path) == {'rvcal_model': {'yaml': 'rvcal_model: 1\n'}}


def test_iter_messages_log_time_order_and_filter(tmp_path):
    with SessionWriter(tmp_path / 's.mcap', compression=None) as w:
        w.add_topic('/a', 'std_msgs/msg/String')
        w.add_topic('/b', 'std_msgs/msg/String')
        for t, topic in [(30, '/a'), (10, '/b'), (20, '/a'), (10, '/a')]:
            w.write(topic, encode_string(f'{topic}{t}'), t)
    got = [(m[0], m[2]) for m in bag.iter_messages(tmp_path / 's.mcap')]
    assert got == [('/b', 10), ('/a', 10), ('/a', 20), ('/a', 30)]
    assert [m[2] for m in bag.iter_messages(tmp_path / 's.mcap', topics=['/a'])] == [10, 20, 30]


def test_skipped_reasons_and_unsorted(tmp_path):
    path = tmp_path / 's.mcap'
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', JS)
        good = [encode_joint_state(0, NAMES, _q(i)) for i in range(3)]
        rows = [(30, good[2]), (10, good[0]), (20, good[1]),
                (40, encode_joint_state(0, NAMES, [np.nan] + [0.0] * 5)),
                (41, encode_joint_state(0, NAMES, [0.0] * 5)),                 # mismatch
                (42, encode_joint_state(0, NAMES, _q(0), velocity=[1.0, 2.0])),  # mismatch
                (43, encode_joint_state(0, NAMES[:5], [0.0] * 5)),             # no J6
                (44, b'\x00\x01\x00\x00\x05'),                                  # garbage
                (45, encode_joint_state(0, NAMES + ['grip'], list(_q(9)) + [np.inf]))]
        for t, data in rows:
            w.write('/joint_states', data, t)
    stream = bag.read_joint_states(path, joints=NAMES)
    assert stream.skipped == {'nan_or_inf': 1, 'length_mismatch': 2, 'missing_joint': 1,
                              'undecodable': 1, 'duplicate_joint': 0, 'unknown_names_only': 0}
    assert stream.t.tolist() == [10e-9, 20e-9, 30e-9, 45e-9]  # stamp 0: log time
    np.testing.assert_array_equal(stream.positions[-1], _q(9))  # gripper inf ignored
    with pytest.raises(SessionError, match='J9'):
        bag.read_joint_states(path, joints=['J1', 'J9'])


def test_topic_choice(tmp_path):
    path = tmp_path / 's.mcap'
    with SessionWriter(path) as w:
        for topic in ('/a/joint_states', '/b/joint_states'):
            w.add_topic(topic, JS)
            w.write(topic, encode_joint_state(1, NAMES, _q(0)), 1)
    with pytest.raises(SessionError, match='/a/joint_states, /b/joint_states'):
        bag.read_joint_states(path)
    assert bag.read_joint_states(path, topic='/b/joint_states').positions.shape == (1, 6)
    empty = tmp_path / 'e.mcap'
    with SessionWriter(empty) as w:
        w.add_topic('/rvcal/events', 'std_msgs/msg/String')
    with pytest.raises(SessionError, match='no sensor_msgs/msg/JointState topic'):
        bag.read_joint_states(empty)


def test_bad_inputs_raise_session_error(tmp_path):
    (tmp_path / 'junk.mcap').write_bytes(os.urandom(1000))
    (tmp_path / 'empty').mkdir()
    cases = {tmp_path / 'missing': 'no such', tmp_path / 'junk.mcap': 'not an MCAP file',
             tmp_path / 'empty': 'not a bag'}
    for path, message in cases.items():
        for fn in (bag.session_info, bag.read_joint_states, lambda p: list(bag.iter_messages(p))):
            with pytest.raises(SessionError, match=message):
                fn(path)
    assert issubclass(SessionError, RvcalError)   # bad input: the CLI exits 2


def _layout(path):
    """Byte layout of a finished file, by the mcap library: chunk index, summary, footer."""
    import struct

    from mcap.reader import make_reader
    data = Path(path).read_bytes()
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    footer = len(data) - 8 - 29             # opcode, length, 2 offsets, CRC; closing magic
    _, _, summary_start, _, _ = struct.unpack('<BQQQI', data[footer:footer + 29])
    return data, chunks, summary_start, footer


@pytest.mark.parametrize('part', ['chunk', 'chunk_length', 'summary', 'header', 'footer'])
def test_damaged_bytes_are_named_and_the_rest_read_exactly(tmp_path, part):
    """
    Damage one named part of a finished file: the reader names it and what it lost.

    Every message it still returns is the one written (stamp and positions), and exactly
    the messages of the damaged chunk are missing: none when the damage is outside the
    data (summary, header, footer), whose parts a reader can do without.
    """
    good_path = make_session(tmp_path / 'g.mcap', n=20, compression=None, chunk_size=600)
    good, chunks, summary_start, footer = _layout(good_path)
    assert len(chunks) >= 4
    c = chunks[2]                           # a chunk of joint states only
    mid = c.chunk_start_offset + c.chunk_length // 2
    where, reason, lost = {
        'chunk': ((mid, mid + 16), r'CRC mismatch', True),
        'chunk_length': ((c.chunk_start_offset + 1, c.chunk_start_offset + 9),
                         r'record length \d+ runs past the end of the data; read on from the '
                         r'chunk index', True),
        'summary': ((summary_start + 10, summary_start + 26),
                    r'damaged summary .*; read from the data section; nothing lost', False),
        'header': ((9, 20), r'read on from the chunk index .*; nothing lost', False),
        'footer': ((footer + 9, footer + 17),
                   r'damaged summary \(the footer puts the summary .* outside the file\).*'
                   r'nothing lost', False)}[part]
    data = bytearray(good)
    data[where[0]:where[1]] = bytes(x ^ 0x5A for x in data[where[0]:where[1]])
    path = tmp_path / 'damaged.mcap'
    path.write_bytes(bytes(data))
    stream = bag.read_joint_states(path)
    assert len(stream.damaged) == 1, stream.damaged
    (file, offset, why), = stream.damaged
    assert Path(file) == path and re.search(reason, why), why
    if lost:
        assert offset == c.chunk_start_offset
    # log time = stamp + 5 ns: the chunk's messages by their index
    in_chunk = {i for i in range(20)
                if c.message_start_time <= T0 + i * 10_000_000 + 5 <= c.message_end_time}
    assert len(in_chunk) >= 2
    kept = [i for i in range(20) if not (lost and i in in_chunk)]
    assert stream.t.tolist() == pytest.approx([(T0 + i * 10_000_000) / 1e9 for i in kept],
                                              abs=1e-9, rel=0)
    assert np.array_equal(stream.positions, np.array([_q(i) for i in kept]))
    assert not any(stream.skipped.values())


def test_folder_without_metadata_yaml_reads_all_mcaps(tmp_path):
    folder = tmp_path / 'bag'
    folder.mkdir()
    make_session(folder / 'b_1.mcap', n=5)
    with SessionWriter(folder / 'b_0.mcap') as w:
        w.add_topic('/joint_states', JS)
        w.write('/joint_states', encode_joint_state(1, NAMES, _q(0)), 1)
    assert bag.session_files(folder) == [folder / 'b_0.mcap', folder / 'b_1.mcap']
    assert len(bag.read_joint_states(folder).t) == 6


def test_session_info(tmp_path):
    info = bag.session_info(make_session(tmp_path / 'sess'))
    assert info['complete'] and info['message_count'] == 51
    assert info['topics']['/joint_states'] == {'type': JS, 'count': 50}
    assert info['metadata'] == ['rvcal_model'] and info['start_ns'] == T0 + 1
    assert info['duration_s'] == pytest.approx((49 * 10_000_000 + 4) / 1e9)


# ---------------------------------------------------------------- captured poses
def test_read_captured_poses(tmp_path):
    path = tmp_path / 's.mcap'
    with SessionWriter(path) as w:
        w.add_topic('/rvcal/poses', JS, 'reliable_transient_local', 1)
        w.add_topic('/rvcal/events', 'std_msgs/msg/String', 'reliable_transient_local', 1)
        t = 0

        def pose(i):
            nonlocal t
            t += 1
            w.write('/rvcal/poses', encode_joint_state(0, NAMES[::-1], _q(i)[::-1]), t)
            ev(event='capture', index=i)

        def ev(**event):
            nonlocal t
            t += 1
            w.write('/rvcal/events', encode_string(json.dumps(event)), t)

        pose(0), pose(1), ev(event='reset')           # both dropped
        pose(0), pose(1), pose(2), ev(event='discard', index=1)
        pose(2)
    got = bag.read_captured_poses(path, joints=NAMES)
    assert got.indices == [2, 4, 5]
    np.testing.assert_array_equal(got.positions, [_q(0), _q(2), _q(2)])
    assert bag.read_captured_poses(make_session(tmp_path / 'no_poses')) is None


# ---------------------------------------------------------------- killed writer, repair
WRITER = textwrap.dedent('''
    import sys, time
    from rvcal_ros.bag import SessionWriter
    from rvcal_ros.bag.cdr import encode_joint_state
    w = SessionWriter(sys.argv[1], metadata={'rvcal_model': {'yaml': 'm'}})
    w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(int(sys.argv[2])):
        w.write('/joint_states', encode_joint_state(i + 1, ['J1'], [i * 0.5]), i + 1)
    w.flush(durable=True)
    for i in range(100):  # written, never flushed: lost on SIGKILL
        w.write('/joint_states', encode_joint_state(10**6 + i, ['J1'], [0.0]), 10**6 + i)
    print('ready', flush=True)
    time.sleep(60)
''')


def killed_session(path, n):
    kill_when_ready(WRITER, path, n, cwd=ROOT)
    return Path(path)


def test_killed_writer_keeps_flushed_messages(tmp_path):
    path = killed_session(tmp_path / 'sess', 1234)
    assert not (path / 'metadata.yaml').exists()
    stream = bag.read_joint_states(path)
    assert len(stream.t) == 1234 and stream.positions[-1, 0] == 1233 * 0.5
    info = bag.session_info(path)
    assert not info['complete'] and info['message_count'] == 1234
    assert bag.session_metadata(path) == {'rvcal_model': {'yaml': 'm'}}


def test_every_truncation_reads_a_prefix(tmp_path):
    path = tmp_path / 's.mcap'
    w = SessionWriter(path, compression='lz4', chunk_size=500)
    w.add_topic('/joint_states', JS)
    for i in range(200):
        w.write('/joint_states', encode_joint_state(i + 1, NAMES, _q(i)), i + 1)
    w.flush()
    data = path.read_bytes()
    w.close()
    assert len(bag.read_joint_states(path).t) == 200
    last = 200
    for size in range(len(data), len(data) // 2, -23):
        cut = tmp_path / f'cut{size}.mcap'
        cut.write_bytes(data[:size])
        stream = bag.read_joint_states(cut)
        n = len(stream.t)
        assert n <= last and stream.t.tolist() == [(i + 1) / 1e9 for i in range(n)]
        last = n
    assert last < 150


def test_repair_folder_in_place_opens_everywhere(tmp_path):
    from mcap.reader import make_reader
    path = killed_session(tmp_path / 'sess', 300)
    assert bag.repair(path) == path
    assert (path / 'sess_0.mcap.bak').exists() and (path / 'metadata.yaml').exists()
    assert bag.session_info(path)['complete']
    msgs = rosbags_read(path)
    assert len(msgs) == 300 and msgs[-1][2].position.tolist() == [299 * 0.5]
    with open(path / 'sess_0.mcap', 'rb') as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == 300
        assert len(list(reader.iter_messages())) == 300
    assert bag.session_metadata(path) == {'rvcal_model': {'yaml': 'm'}}


def test_repair_file_with_out(tmp_path):
    src = killed_session(tmp_path / 'sess', 40) / 'sess_0.mcap'
    out = bag.repair(src, out=tmp_path / 'fixed.mcap')
    assert len(rosbags_read(out)) == 40
    data = [decode_joint_state(m[4]).position[0] for m in bag.iter_messages(out)]
    assert data == [i * 0.5 for i in range(40)]
    in_place = bag.repair(src)
    assert in_place == src and (tmp_path / 'sess' / 'sess_0.mcap.bak').exists()
    assert len(rosbags_read(src)) == 40


# ---------------------------------------------------------------- record walk, loose records
from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([3, 4, 5, 5, 5, 7]), st.sampled_from([0, 1, 22, 40]),
                          st.integers(1, 300)), min_size=0, max_size=12))
def test_walk_finds_every_record_as_a_plain_walk(runs):
    """
    Runs of equal records (walked with numpy) mixed with odd ones: offsets of a plain walk.

    The same offsets as a record-by-record walk, and a cut record is refused.
    """
    from rvcal_ros.bag.scan import BadBlock, walk
    buf = bytearray()
    expect = []
    for op, length, count in runs:
        for _ in range(count):
            expect.append(len(buf))
            buf += bytes([op]) + length.to_bytes(8, 'little') + bytes([op ^ 0x5A]) * length
    assert walk(bytes(buf), 0, len(buf)).tolist() == expect
    if buf and len(buf) > 9:
        with pytest.raises(BadBlock):
            walk(bytes(buf[:-1]), 0, len(buf) - 1)


@pytest.mark.parametrize('chunking', [False, True])
def test_loose_and_interleaved_records_as_the_mcap_reader_reads_them(tmp_path, chunking):
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from rvcal_ros.bag.msgdefs import schema_text
    path = tmp_path / 'x.mcap'
    with open(path, 'wb') as f:
        w = Writer(f, use_chunking=chunking, compression=CompressionType.NONE, chunk_size=3000)
        w.start('ros2', 'test')
        ids = {}
        for topic, type_name in (('/joint_states', JS), ('/other', 'std_msgs/msg/String')):
            sid = w.register_schema(type_name, 'ros2msg', schema_text(type_name).encode())
            ids[topic] = w.register_channel(topic, 'cdr', sid)
        for i in range(3000):
            t = 3000 - i if i % 500 == 0 else i        # a few out of log-time order
            w.add_message(ids['/joint_states'], t, encode_joint_state(i + 1, NAMES, _q(i)), t)
            if i % 3 == 0:
                w.add_message(ids['/other'], t, encode_string('x' * (i % 7)), t)
        w.finish()
    with open(path, 'rb') as f:
        theirs = [(c.topic, m.log_time, m.data)
                  for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    ours = [(topic, log, data) for topic, _, log, _, data in bag.iter_messages(path)]
    assert sorted(ours, key=lambda r: r[1]) == sorted(theirs, key=lambda r: r[1])
    assert [r[1] for r in ours] == sorted(r[1] for r in ours)
    stream = bag.read_joint_states(path)
    assert len(stream.t) == 3000 and sum(stream.skipped.values()) == 0
    np.testing.assert_array_equal(stream.positions[-1], _q(2999))
