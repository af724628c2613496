"""
Never calibrate a wrong pose list.

Unusable captured poses are skipped and keep their index, damaged chunks are skipped
and named (and refuse a captured session they may have shifted), compressed bags of
every rosbag2 kind are read.
"""
import json
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import yaml

from conftest import PAPER, ROOT
from rvcal_ros import bag
from rvcal_ros.bag import SessionError, SessionWriter
from rvcal_ros.bag.scan import McapScan
from rvcal_ros.bag.cdr import encode_joint_state, encode_string
from rvcal_ros.poses.session import load_poses
from rvcal_ros.simulate import simulate_session, write_session

JS = 'sensor_msgs/msg/JointState'
T0 = 1_700_000_000_000_000_000
SESSION = '20261214-211500_rv3aj_paper'


def rvcal(*args):
    return subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)


def _one_line_error(p):
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'Traceback' not in p.stderr, p.stderr
    return lines[0]


def captured_session(path, model, q, *, bad=None, events=True, stamps=True, session=SESSION,
                     js_per_hold=20, tail=0, **kw):
    """
    Write a recorder-like session log.

    Per pose a burst of /joint_states, then (each in a chunk of its own, as the recorder
    flushes) the pose and its capture event.
    """
    bad = bad or {}
    names = model.joint_names
    with SessionWriter(path, **kw) as w:
        w.add_topic('/joint_states', JS, 'best_effort')
        w.add_topic('/rvcal/poses', JS, 'reliable_transient_local', 1)
        w.add_topic('/rvcal/events', 'std_msgs/msg/String', 'reliable_transient_local', 1)
        t = T0

        def event(**e):
            body = {'session': session, **e} if session else e
            w.write('/rvcal/events', encode_string(json.dumps(body)), t, t)

        if events:
            event(event='session_start', time_ns=t, recorder='/rvcal/recorder',
                  model=model.name, setup='')
        for k, pose in enumerate(q):
            for _ in range(js_per_hold):
                t += 10_000_000
                w.write('/joint_states', encode_joint_state(t, names, pose), t, t)
            w.flush()
            t += 1_000_000
            data = bad[k](t, names, pose) if k in bad else encode_joint_state(t, names, pose)
            w.write('/rvcal/poses', data, t, t)
            if events:
                extra = {'stamp_ns': t} if stamps else {}
                event(event='capture', index=k, setup='', samples=js_per_hold, time_ns=t,
                      **extra)
            w.flush()
        for _ in range(tail):                # the arm still streaming after the last capture
            t += 10_000_000
            w.write('/joint_states', encode_joint_state(t, names, q[-1]), t, t)
    return path


def sim_poses(model, n=30, seed=7):
    sim = simulate_session(model, n, seed=seed, n_gross=1)
    return sim.hold_means(), int(sim.gross[0])


def flip(path, pos):
    data = bytearray(path.read_bytes())
    data[pos] ^= 0x55
    path.write_bytes(bytes(data))


def chunk_of(path, topic, k=0):
    """Return the k-th chunk holding messages of ``topic`` (by its message index)."""
    scan = McapScan(path)
    cid = next(c for c, ch in scan.channels.items() if ch.topic == topic)
    return [b for b in scan.blocks if b.chunk and cid in b.channels][k]


# ---------------------------------------------------------------- 1: unusable captured poses
def test_unusable_captured_poses_are_skipped_and_keep_their_index(tmp_path, paper_model):
    q, gross = sim_poses(paper_model, 30, seed=next(s for s in range(100) if
                                                    simulate_session(paper_model, 30, seed=s,
                                                                     n_gross=1).gross[0] > 8))
    assert gross > 8

    def nan(t, names, pose):
        return encode_joint_state(t, names, np.r_[pose[:2], np.nan, pose[3:]])

    def no_j3(t, names, pose):
        keep = [i for i, n in enumerate(names) if n != 'J3']
        return encode_joint_state(t, [names[i] for i in keep], pose[keep])

    def mismatch(t, names, pose):
        return encode_joint_state(t, names, pose[:-1])

    path = captured_session(tmp_path / 'cap.mcap', paper_model, q,
                            bad={2: nan, 4: no_j3, 7: mismatch})
    out = tmp_path / 'r.yaml'
    p = rvcal('calibrate', path, '--model', PAPER, '--out', out)
    assert p.returncode == 0, p.stderr
    assert ('27 poses captured from /rvcal/poses; skipped 3 of 30 poses: 2 (nan_or_inf J3), '
            '4 (missing_joint J3), 7 (length_mismatch)') in p.stderr
    r = yaml.safe_load(out.read_text())
    assert r['poses']['total'] == 30 and r['poses']['used'] == 26
    assert r['poses']['skipped'] == [{'index': 2, 'reason': 'nan_or_inf J3'},
                                     {'index': 4, 'reason': 'missing_joint J3'},
                                     {'index': 7, 'reason': 'length_mismatch'}]
    assert r['poses']['rejected'] == [gross]                 # a pose-list position
    assert r['rejections'][0]['index'] == gross
    after = r['residuals_mm']['after_per_pose']
    assert len(after) == 30 and after[2] is None and after[4] is None and after[7] is None
    assert abs(after[gross]) > 1.0 and all(abs(x) < 0.1 for i, x in enumerate(after)
                                           if x is not None and i != gross)
    assert f'rejected {gross}' in p.stdout and 'skipped 2 (nan_or_inf J3)' in p.stdout


def test_captured_poses_api_positions_and_old_logs(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 12)

    def nan(t, names, pose):
        return encode_joint_state(t, names, np.full(len(pose), np.inf))

    for events, stamps, session in ((True, True, SESSION), (True, False, None),
                                    (False, False, None)):
        path = captured_session(tmp_path / f'c{events}{stamps}.mcap', paper_model, q,
                                bad={5: nan}, events=events, stamps=stamps, session=session)
        got = bag.read_captured_poses(path, joints=paper_model.joint_names)
        assert got.list_indices == [i for i in range(12) if i != 5]
        assert got.skipped == [(5, 'nan_or_inf ' + ' '.join(paper_model.joint_names))]
        assert got.total == 12
        assert got.session == session
        np.testing.assert_array_equal(got.positions, np.delete(q, 5, axis=0))
    poses = load_poses(path, paper_model)
    assert poses.indices == got.list_indices and poses.total == 12
    assert poses.skipped == {'nan_or_inf': 1}


def test_a_joint_in_no_pose_is_an_error(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 8)
    path = captured_session(tmp_path / 'c.mcap', paper_model, q)
    with pytest.raises(SessionError, match='joint J9 is in no pose message'):
        bag.read_captured_poses(path, joints=paper_model.joint_names[:5] + ['J9'])


def test_events_of_two_sessions_are_refused(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 12)
    path = captured_session(tmp_path / 'c.mcap', paper_model, q)
    mixed = tmp_path / 'mixed.mcap'
    with SessionWriter(mixed) as w:
        for topic, type_name, log, pub, data in bag.iter_messages(path):
            if topic not in w.topics:
                w.add_topic(topic, type_name)
            w.write(topic, data, log, pub)
        w.write('/rvcal/events', encode_string(json.dumps(
            {'event': 'session_start', 'session': '20261214-220000_rv3aj_paper',
             'time_ns': log + 1})), log + 1)
    line = _one_line_error(rvcal('calibrate', mixed, '--model', PAPER))
    assert 'events of 2 recorder sessions' in line and SESSION in line


def test_a_capture_whose_pose_has_another_stamp_is_refused(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 12)

    def late(t, names, pose):
        return encode_joint_state(t + 5, names, pose)

    path = captured_session(tmp_path / 'c.mcap', paper_model, q, bad={3: late})
    line = _one_line_error(rvcal('calibrate', path, '--model', PAPER))
    assert 'capture event 3 (index 3)' in line and 'missing or out of order' in line


# ---------------------------------------------------------------- 4: damaged chunks
def _zstd_flip_that_decodes(path, block):
    """Find a byte of the chunk whose flip still decompresses (to wrong bytes), if any."""
    import zstandard
    data = bytearray(path.read_bytes())
    good = zstandard.ZstdDecompressor().decompress(
        bytes(data[block.data_pos:block.data_pos + block.data_len]), max_output_size=block.size)
    for pos in range(block.data_pos + block.data_len - 8, block.data_pos + 16, -7):
        data[pos] ^= 0x55
        try:
            out = zstandard.ZstdDecompressor().decompress(
                bytes(data[block.data_pos:block.data_pos + block.data_len]),
                max_output_size=block.size)
            if out != good and len(out) == len(good):
                return pos
        except zstandard.ZstdError:
            pass
        data[pos] ^= 0x55
    return None


def test_a_flipped_byte_in_a_chunk_is_named_and_skipped(tmp_path, paper_model):
    sim = simulate_session(paper_model, 30, seed=3, rate_hz=100, hold_s=2.0)
    path = tmp_path / 's.mcap'
    from rvcal_ros.bag import writer as writer_mod
    real = writer_mod.SessionWriter.__init__

    def small_chunks(self, *a, **kw):
        kw['chunk_size'] = 20_000
        real(self, *a, **kw)

    writer_mod.SessionWriter.__init__ = small_chunks
    try:
        write_session(sim, paper_model, path)
    finally:
        writer_mod.SessionWriter.__init__ = real
    clean = load_poses(path, paper_model)
    scan = McapScan(path)
    block = scan.blocks[len(scan.blocks) // 2]
    pos = _zstd_flip_that_decodes(path, block)
    assert pos is not None                      # decodes silently: only the CRC tells
    flip(path, pos)
    p = rvcal('info', path)
    assert p.returncode == 0, p.stderr
    assert f'damaged_chunks: 1\n  {path} at byte {block.offset}: CRC mismatch' in p.stdout
    n_js = int(p.stdout.split('\n  /joint_states: ')[1].split()[0])
    assert 0 < len(sim.t) - n_js < 2000          # only that chunk's messages are missing
    p = rvcal('calibrate', path, '--model', PAPER)
    assert p.returncode == 0, p.stderr
    assert f'1 damaged chunk skipped ({path} at byte {block.offset}: CRC mismatch)' in p.stderr
    got = load_poses(path, paper_model)
    assert got.damaged == [(str(path), block.offset, 'CRC mismatch')]
    assert got.skipped['damaged_chunk'] == 1
    assert len(clean.q) - 1 <= len(got.q) + got.dropped_holds <= len(clean.q)
    # a flip that breaks the zstd data itself: also named, never a whole-session error
    flip(path, pos)
    flip(path, block.data_pos + 5)
    info = bag.session_info(path)
    assert len(info['damaged_chunks']) == 1 and f'at byte {block.offset}' in \
        info['damaged_chunks'][0]


def test_damaged_chunk_with_a_pose_refuses_the_session(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 20)
    path = captured_session(tmp_path / 'c.mcap', paper_model, q, compression=None)
    block = chunk_of(path, '/rvcal/poses', 6)
    flip(path, block.data_pos + block.data_len - 3)
    line = _one_line_error(rvcal('calibrate', path, '--model', PAPER))
    assert f'damaged chunk at byte {block.offset} (CRC mismatch)' in line
    assert 'refusing a possibly wrong pose list' in line


def test_damaged_chunk_of_joint_states_only_leaves_captured_poses(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 20)
    path = captured_session(tmp_path / 'c.mcap', paper_model, q, compression=None)
    block = chunk_of(path, '/joint_states', 6)
    flip(path, block.data_pos + 40)
    p = rvcal('calibrate', path, '--model', PAPER)      # that chunk is not even read
    assert p.returncode == 0, p.stderr
    assert '20 poses captured from /rvcal/poses' in p.stderr
    p = rvcal('info', path)
    assert f'damaged_chunks: 1\n  {path} at byte {block.offset}: CRC mismatch' in p.stdout


def test_without_message_indexes_the_events_must_prove_the_list(tmp_path, paper_model):
    """
    No message index and no statistics: the capture events must prove the list.

    A damaged chunk may have held anything. The capture events (stamps, indices) prove
    the list when the chunk lies before the last capture; a damaged chunk after it could
    have held a discard: refused.
    """
    q, _ = sim_poses(paper_model, 20)
    for where, ok in ((6, True), (-1, False)):
        path = captured_session(tmp_path / f'c{where}.mcap', paper_model, q,
                                compression=None, indexed=False, tail=20)
        scan = McapScan(path)
        assert scan.statistics is None and all(not b.channels for b in scan.blocks)
        bursts = [b for b in scan.blocks if b.size > 2000]      # the /joint_states bursts
        assert len(bursts) == 21
        flip(path, bursts[where].data_pos + 40)
        p = rvcal('calibrate', path, '--model', PAPER)
        if ok:
            assert p.returncode == 0, p.stderr
            assert '20 poses captured' in p.stderr and '1 damaged chunk' in p.stderr
        else:
            line = _one_line_error(p)
            assert f'damaged chunk at byte {bursts[where].offset}' in line
            assert 'may hold records after the last capture event' in line


# ---------------------------------------------------------------- 2: compressed bags
def _rosbags_session(path, model, mode, seed=11):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    sim = simulate_session(model, 20, seed=seed, rate_hz=50, hold_s=1.5)
    JointState = store.types[JS]
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(getattr(CompressionMode, mode), CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection('/joint_states', JS, typestore=store)
        for i, (t, q) in enumerate(zip(sim.t, sim.q)):
            ns = T0 + int(t * 1e9)
            msg = JointState(Header(Time(ns // 10**9, ns % 10**9), ''), model.joint_names, q,
                             np.array([]), np.array([]))
            writer.write(conn, ns, store.serialize_cdr(msg, JS))
    return sim


@pytest.mark.parametrize('mode', ['MESSAGE', 'FILE'])
def test_rosbag2_message_and_file_compression(tmp_path, paper_model, mode):
    path = tmp_path / 'rb'
    sim = _rosbags_session(path, paper_model, mode)
    assert yaml.safe_load((path / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['compression_mode'] == mode.lower()
    stream = bag.read_joint_states(path)
    assert sum(stream.skipped.values()) == 0 and len(stream.t) == len(sim.t)
    np.testing.assert_array_equal(stream.positions, sim.q)
    assert len(list(bag.iter_messages(path))) == len(sim.t)
    p = rvcal('calibrate', path, '--model', PAPER)
    assert p.returncode == 0, p.stderr
    assert '20 poses extracted from /joint_states' in p.stderr


def _rechunk(src, dst, frames, kind='zstd'):
    """
    Copy an uncompressed-chunk MCAP, compressing each chunk as ``frames`` separate frames.

    As a streaming compressor may write them; the copy ends after its chunks (no
    summary: read as an unfinished file).
    """
    import lz4.frame
    import zstandard
    data = src.read_bytes()
    out = bytearray(data[:8])
    pos = 8
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        body = data[pos + 9:pos + 9 + length]
        if op == 0x0F:
            break
        if op == 0x06:
            start, end, size, crc = struct.unpack_from('<QQQI', body, 0)
            (n,) = struct.unpack_from('<I', body, 28)
            assert body[32:32 + n] == b''
            raw = body[32 + n + 8:]
            cuts = np.linspace(0, len(raw), frames + 1).astype(int)
            if kind == 'zstd':
                comp = b''.join(zstandard.ZstdCompressor().compress(raw[a:b])
                                for a, b in zip(cuts[:-1], cuts[1:]))
            else:
                comp = b''.join(lz4.frame.compress(raw[a:b]) for a, b in zip(cuts[:-1], cuts[1:]))
            kb = kind.encode()
            body = (struct.pack('<QQQI', start, end, size, zlib.crc32(raw))
                    + struct.pack('<I', len(kb)) + kb + struct.pack('<Q', len(comp)) + comp)
        out += bytes([op]) + struct.pack('<Q', len(body)) + body
        pos += 9 + length
    dst.write_bytes(bytes(out))
    return dst


@pytest.mark.parametrize('kind', ['zstd', 'lz4'])
def test_chunks_of_several_frames(tmp_path, kind):
    names = [f'J{i}' for i in range(1, 7)]
    src = tmp_path / 'plain.mcap'
    with SessionWriter(src, compression=None, chunk_size=5000) as w:
        w.add_topic('/joint_states', JS)
        for i in range(400):
            w.write('/joint_states', encode_joint_state(T0 + i, names, np.arange(6) + i), T0 + i)
    dst = _rechunk(src, tmp_path / 'frames.mcap', 3, kind)
    scan = McapScan(dst)
    assert len(scan.blocks) > 5 and all(b.compression == kind for b in scan.blocks)
    stream = bag.read_joint_states(dst)
    assert len(stream.t) == 400 and not stream.damaged
    np.testing.assert_array_equal(stream.positions[:, 0], np.arange(400))


# ---------------------------------------------------------------- 3: bounded memory
def test_reading_keeps_one_chunk_in_memory(tmp_path, paper_model):
    """
    A 300k-message session: reading it allocates a small fraction of its decompressed size.

    Reading it for poses, iterating it for replay and counting it.
    """
    import tracemalloc
    names = paper_model.joint_names
    path = tmp_path / 'big.mcap'
    n = 300_000
    i = np.arange(n)
    level = i // 3000 + np.clip((i % 3000 - 2000) / 1000, 0, 1)   # 2 s holds, 1 s moves
    q = np.radians([10.0, 20, 30, 40, 50]) + 0.01 * level[:, None]
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', JS)
        for k in range(n):
            t = T0 + k * 1_000_000
            w.write('/joint_states', encode_joint_state(t, names, q[k]), t, t)
    raw = sum(b.size for b in McapScan(path).blocks)
    assert raw > 40e6
    tracemalloc.start()
    try:
        poses = load_poses(path, paper_model)
        _, peak_poses = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        count = sum(1 for _ in bag.iter_messages(path))
        _, peak_iter = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        info = bag.session_info(path)
        _, peak_info = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(poses.q) == 100 and count == n and info['message_count'] == n
    assert max(peak_poses, peak_iter, peak_info) < raw / 4, (peak_poses, peak_iter,
                                                             peak_info, raw)


# ---------------------------------------------------------------- 5: the summary section
from session_helpers import positions, recorder_session  # noqa: E402


def _summary_channel(path, topic):
    """Return the offset of the summary's Channel record of ``topic``."""
    data = path.read_bytes()
    pos = McapScan(path).summary_start
    while data[pos] != 0x02:
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        if data[pos] == 0x04:
            (n,) = struct.unpack_from('<I', data, pos + 13)
            if data[pos + 17:pos + 17 + n] == topic.encode():
                return pos
        pos += 9 + length
    raise AssertionError(f'no summary channel {topic}')


@pytest.mark.parametrize('compression', ['zstd', None])
@pytest.mark.parametrize('where', ['events channel id', 'poses topic'])
def test_a_flipped_byte_in_the_summary_is_named_and_changes_nothing(
        tmp_path, paper_model, compression, where):
    """
    The summary's Channel record damaged: named by byte offset, the data section read.

    Before: the events channel id flipped brought the 2 discarded poses back (30 of 28)
    with no damage line, and one character of /rvcal/poses replaced the captured poses
    by ones extracted from /joint_states.
    """
    q, _ = sim_poses(paper_model, 30)
    path = tmp_path / 'rec.mcap'
    listed, _ = recorder_session(path, paper_model, q, compression=compression)
    assert len(listed) == 28
    start = McapScan(path).summary_start
    rec = _summary_channel(path, '/rvcal/events' if where.startswith('events') else
                           '/rvcal/poses')
    flip(path, rec + 9 if where.startswith('events') else rec + 17 + 3)
    out = tmp_path / 'r.yaml'
    p = rvcal('calibrate', path, '--model', PAPER, '--out', out)
    assert p.returncode == 0, p.stderr
    assert '28 poses captured from /rvcal/poses' in p.stderr
    assert (f'{path} at byte {start}: damaged summary (summary CRC mismatch); read from the '
            'data section; nothing lost') in p.stderr
    r = yaml.safe_load(out.read_text())
    assert r['poses']['total'] == 28
    assert r['poses']['damaged_chunks'][0]['offset'] == start
    got = load_poses(path, paper_model)
    np.testing.assert_array_equal(got.q, positions(listed))
    p = rvcal('info', path)
    assert f'damaged_chunks: 1\n  {path} at byte {start}: damaged summary' in p.stdout
    assert '/rvcal/events: 33 messages (std_msgs/msg/String)' in p.stdout
    # a writer without summary CRCs: the summary must agree with the data section
    data = bytearray(path.read_bytes())
    data[-12:-8] = bytes(4)                           # the footer's summary_crc: none
    path.write_bytes(bytes(data))
    got = load_poses(path, paper_model)
    np.testing.assert_array_equal(got.q, positions(listed))
    assert got.damaged[0][1] == start and 'damaged summary (its' in got.damaged[0][2]


# ---------------------------------------------------------------- 6: unfinished sessions
@pytest.mark.parametrize('fraction', [0.5, 0.75, 0.9, 0.97])
def test_a_cut_session_says_it_is_unfinished(tmp_path, paper_model, fraction):
    """
    A session cut short: calibrated from what it holds, and saying so.

    Before: 14/21/25/27 of 28 poses, 'poses: 21 of 21 used', no word about it.
    """
    q, _ = sim_poses(paper_model, 30)
    path = tmp_path / 'rec.mcap'
    listed, checkpoints = recorder_session(path, paper_model, q, js_per_hold=150)
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(len(data) * fraction)])
    got = load_poses(cut, paper_model)
    sizes = [c for c, _ in checkpoints]
    k = int(np.searchsorted(sizes, int(len(data) * fraction), side='right')) - 1
    np.testing.assert_array_equal(got.q, positions(checkpoints[k][1]))     # up to the cut
    n, done = len(got.q), McapScan(cut).size
    assert 12 <= n <= 28 and checkpoints[k][0] <= done <= len(data) * fraction
    out = tmp_path / 'r.yaml'
    p = rvcal('calibrate', cut, '--model', PAPER, '--out', out)
    assert p.returncode == 0, p.stderr
    whole = len(data) * fraction > McapScan(path).summary_start   # cut in the summary
    if whole:
        assert f'session file cut after its data section (no footer): all {n} poses' in \
            p.stderr
    else:
        assert (f'session unfinished (no footer): {n} poses up to byte {done} of '
                f'{int(len(data) * fraction)} in {cut}; the recorder may have captured more'
                ) in p.stderr
    r = yaml.safe_load(out.read_text())
    assert r['poses']['unfinished'] == [{'session': str(cut), 'file': str(cut), 'poses': n,
                                         'bytes': done, 'data_complete': whole}]


RECORDER = '''
import sys, time
sys.path.insert(0, sys.argv[3])
from pathlib import Path
import numpy as np
from rvcal_ros.model import load_model
from session_helpers import recorder_session
model = load_model(sys.argv[2])
q = np.load(sys.argv[4])
recorder_session(Path(sys.argv[1]), model, q, finish=False)
print('ready', flush=True)
time.sleep(60)
'''


def test_a_killed_recorder_says_it_is_unfinished(tmp_path, paper_model):
    from session_helpers import kill_when_ready
    q, _ = sim_poses(paper_model, 12)
    np.save(tmp_path / 'q.npy', q)
    path = tmp_path / 'killed.mcap'
    kill_when_ready(RECORDER, path, PAPER, ROOT / 'test', tmp_path / 'q.npy', cwd=ROOT)
    p = rvcal('calibrate', path, '--model', PAPER)
    assert p.returncode == 0, p.stderr
    assert ('11 poses captured from /rvcal/poses; session unfinished (no footer): 11 poses '
            f'up to byte {path.stat().st_size} of {path.stat().st_size} in {path}; the '
            'recorder may have captured more') in p.stderr


def test_a_file_cut_in_its_summary_lost_no_pose(tmp_path, paper_model):
    q, _ = sim_poses(paper_model, 12)
    path = tmp_path / 'rec.mcap'
    listed, _ = recorder_session(path, paper_model, q)
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:McapScan(path).summary_start + 30])
    got = load_poses(cut, paper_model)
    np.testing.assert_array_equal(got.q, positions(listed))
    assert 'session file cut after its data section (no footer): all 11 poses read' in \
        got.describe()


# ---------------------------------------------------------------- 7: damage anywhere (fuzz)
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from session_helpers import record_map  # noqa: E402


@pytest.fixture(scope='module', params=['zstd', None, 'zstd, unfinished'])
def recorded(request, tmp_path_factory):
    """
    Write a recorder-like session (30 captures, 2 discarded); its records, flush points.

    'unfinished': as a killed recorder leaves it (no summary, no footer).
    """
    from rvcal_ros.model import load_model
    model = load_model(PAPER)
    tmp = tmp_path_factory.mktemp('fuzz')
    path = tmp / 'rec.mcap'
    q = simulate_session(model, 30, seed=7).hold_means()
    listed, checkpoints = recorder_session(path, model, q,
                                           compression=request.param and 'zstd')
    data = path.read_bytes()
    if request.param and 'unfinished' in request.param:
        data = data[:McapScan(path).data_end]
    return model, data, record_map(data), listed, checkpoints, tmp


def _read(path, model):
    try:
        return load_poses(path, model)
    except SessionError as exc:
        assert str(exc) and '\n' not in str(exc)
        return None                              # refused, one line


@settings(max_examples=120, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_damaged_session_gives_its_exact_poses_or_says_why_not(recorded, data):
    """
    A byte flipped, or the file cut, anywhere (any record type): the intact poses or a refusal.

    Flipped: exactly the intact pose list (the damage named or not), or a refusal. Cut:
    exactly the pose list flushed up to the cut (known from the writing script, not from
    the reader) and the "unfinished" line, or a refusal. The full sweep over every byte is
    bench/bench_damage.py.
    """
    model, intact, rmap, listed, checkpoints, tmp = recorded
    start, end, kind = data.draw(st.sampled_from(rmap))       # every record type alike
    off = data.draw(st.integers(start, end - 1))
    copy = tmp / 'damaged.mcap'
    if data.draw(st.booleans()):
        damaged = bytearray(intact)
        damaged[off] ^= data.draw(st.integers(1, 255))
        copy.write_bytes(bytes(damaged))
        got = _read(copy, model)
        if got is not None:
            assert got.source == 'captured', (off, kind, got.describe())
            np.testing.assert_array_equal(got.q, positions(listed), err_msg=f'{off} {kind}')
        return
    copy.write_bytes(intact[:max(off, 8)])
    got = _read(copy, model)
    if got is None:
        return
    sizes = [c for c, _ in checkpoints]
    k = int(np.searchsorted(sizes, off, side='right')) - 1
    lists = [checkpoints[k][1]] + [checkpoints[k + 1][1] if k + 1 < len(checkpoints) else
                                   listed]
    assert any(got.q.shape == positions(o).reshape(-1, 5).shape and
               np.array_equal(got.q, positions(o).reshape(-1, 5)) for o in lists), (off, kind)
    assert got.unfinished and ('session unfinished (no footer)' in got.describe() or
                               'cut after its data section' in got.describe())


# ---------------------------------------------------------------- 8: the files of one bag
def _split_bag(src, folder):
    """Rewrite a session as a rosbag2 bag of two files (as a split recording is)."""
    from rvcal_ros.bag.writer import bag_info, write_metadata_yaml
    msgs = list(bag.iter_messages(src))
    folder.mkdir()
    chans = McapScan(src).channels.values()
    stats, topics = [], {}
    for k, rows in enumerate((msgs[:len(msgs) // 2], msgs[len(msgs) // 2:])):
        w = SessionWriter(folder / f'{folder.name}_{k}.mcap')
        for c in chans:
            w.add_channel(c.topic, c.type_name, c.metadata.get('offered_qos_profiles', ''),
                          c.metadata.get('topic_type_hash', ''), c.schema_data)
        for topic, _, log, pub, data in rows:
            w.write(topic, data, log, pub)
        w.close()
        stats.append(w.file_stats())
        for name, t in w.topics.items():
            topics.setdefault(name, t)
    write_metadata_yaml(folder, bag_info(stats, list(topics.values())))
    return folder


def test_files_of_one_bag_that_disagree_are_refused(tmp_path, paper_model):
    """
    A split bag reads whole; a file copied over another, or one metadata.yaml omits, refuses.

    Before: a bag whose second file was a copy of the first calibrated 18 wrong poses, and
    a file metadata.yaml did not list was left out without a word (9 of 18 poses).
    """
    import shutil
    q, _ = sim_poses(paper_model, 20)
    src = tmp_path / 'src.mcap'
    listed, _ = recorder_session(src, paper_model, q)
    split = _split_bag(src, tmp_path / 'split')
    np.testing.assert_array_equal(load_poses(split, paper_model).q, positions(listed))
    dup = tmp_path / 'dup'
    shutil.copytree(split, dup)
    shutil.copy(dup / 'split_0.mcap', dup / 'split_1.mcap')
    line = _one_line_error(rvcal('calibrate', dup, '--model', PAPER))
    assert "metadata.yaml says split_1.mcap holds" in line and 'disagree' in line
    (dup / 'metadata.yaml').unlink()                     # no metadata: the messages tell
    line = _one_line_error(rvcal('calibrate', dup, '--model', PAPER))
    assert 'message (log time' in line and 'is in the session twice' in line
    extra = tmp_path / 'extra'
    shutil.copytree(split, extra)
    meta = yaml.safe_load((extra / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    info['relative_file_paths'], info['files'] = ['split_0.mcap'], info['files'][:1]
    (extra / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    line = _one_line_error(rvcal('calibrate', extra, '--model', PAPER))
    assert 'split_1.mcap is in the bag folder but not in its metadata.yaml' in line
