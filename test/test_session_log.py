"""
The recorder's session log (rvcal_ros.bag.session_log), without ROS.

A full disk is simulated under the writer: its file object writes what is left of a
byte budget and then raises OSError(ENOSPC), as the kernel does (a short write, then
the error), so that a half-written chunk is left behind for the log to cut back.
"""
import errno
import io
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import rvcal_ros.bag.writer as writer_module
from rvcal_ros.bag import (needs_repair, read_captured_poses, read_joint_states, repair,
                           session_metadata, session_qos, session_topics)
from rvcal_ros.bag.cdr import decode_string, encode_joint_state
from rvcal_ros.bag.session_log import (SessionLog, SessionLogDown, log_error_text,
                                       session_folder)
from rvcal_ros.bag.sessions import iter_messages

JS = 'sensor_msgs/msg/JointState'
STR = 'std_msgs/msg/String'
JOINTS = ['j1', 'j2', 'j3']
STREAM, POSES, EVENTS = '/joint_states', '/rvcal/poses', '/rvcal/events'
CALIBRATION = '/rvcal/calibration'
# the recorder's layout (Recorder._log_topics): stream volatile, the rest latched
TOPICS = [(STREAM, JS, 'reliable_volatile', 1000),
          (POSES, JS, 'reliable_transient_local', 10000),
          (EVENTS, STR, 'reliable_transient_local', 10000),
          (CALIBRATION, STR, 'reliable_transient_local', 1)]
MODEL_YAML = 'name: toy arm\njoints: [j1, j2, j3]\n'
FULL = 'log disk full: No space left on device'


class Disk:
    """Bytes the session files may still take (None: no limit)."""

    def __init__(self):
        self.free = None

    def take(self, n: int) -> int:
        if self.free is None:
            return n
        if self.free <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(n, self.free)
        self.free -= n
        return n


class _Raw(io.RawIOBase):
    def __init__(self, f, disk: Disk):
        self.f, self.disk = f, disk

    def writable(self):
        return True

    def write(self, b):
        return self.f.write(bytes(b[:self.disk.take(len(b))]))

    def seekable(self):
        return True

    def seek(self, offset, whence=0):
        return self.f.seek(offset, whence)

    def tell(self):
        return self.f.tell()

    def fileno(self):
        return self.f.fileno()

    def close(self):
        self.f.close()
        super().close()


@pytest.fixture
def disk(monkeypatch):
    """Give the session files opened from now on a byte budget (``disk.free``)."""
    d = Disk()

    def limited_open(path, mode='r', *args, **kwargs):
        assert mode == 'xb', mode                  # the writer's one use of open
        return io.BufferedWriter(_Raw(open(path, mode, buffering=0), d))

    monkeypatch.setattr(writer_module, 'open', limited_open, raising=False)
    return d


@pytest.fixture
def said():
    return []


def new_log(log_dir, said, robot='toy arm') -> SessionLog:
    return SessionLog(log_dir, robot, TOPICS, metadata={'rvcal_model': {'yaml': MODEL_YAML}},
                      report=said.append)


def start(log: SessionLog) -> None:
    """Open a session and log its first event, as the recorder does."""
    log.open()
    log.commit([(EVENTS, log.event('session_start', 1, recorder='/rvcal/recorder'))])


def stream(log: SessionLog, q, n=20, t0=1_700_000_000_000_000_000) -> bool:
    """Log ``n`` JointStates at ``q`` (rad); False when one was not logged."""
    ok = True
    for k in range(n):
        t = t0 + k * 1_000_000
        ok &= log.write(STREAM, encode_joint_state(t, JOINTS, q), t, t, 'logging a JointState')
    return ok


def capture(log: SessionLog, index: int, q, stamp: int) -> None:
    """Commit a pose and its capture event, as the recorder does before it answers."""
    log.commit([(POSES, encode_joint_state(stamp, JOINTS, q)),
                (EVENTS, log.event('capture', 2, index=index, setup='', stamp_ns=stamp,
                                   samples=20, role='calibrate'))])


def events(path) -> list[dict]:
    return [json.loads(decode_string(d)) for _, _, _, _, d in iter_messages(path, EVENTS)]


Q = np.radians([[10.0, -20.0, 30.0], [15.0, 5.0, -40.0], [0.5, 60.0, 12.0]])
STAMPS = [1_700_000_000_019_000_000 + k for k in range(3)]


def test_a_session_reads_back_as_the_recorder_lays_it_out(tmp_path, said):
    log = new_log(tmp_path / 'sessions', said)
    assert not log.up and log.path is None
    start(log)
    assert log.up and log.session == log.path.name
    assert re.fullmatch(r'\d{8}-\d{6}_toy_arm', log.session), log.session
    for k, q in enumerate(Q):
        assert stream(log, q)
        capture(log, k, q, STAMPS[k])
    assert log.write(CALIBRATION, b'\x00\x01\x00\x00\x03\x00\x00\x00ok\x00', 5, 5)
    assert log.close() == f'session log finished: {log.path}'
    folder = log.path
    assert sorted(p.name for p in folder.iterdir()) == [f'{folder.name}_0.mcap',
                                                        'metadata.yaml']
    assert needs_repair(folder) == ''
    got = read_captured_poses(folder)
    assert got.session == folder.name
    assert np.allclose(got.positions, Q) and got.stamps == STAMPS
    js = read_joint_states(folder, STREAM, JOINTS)
    assert len(js.t) == 60 and np.allclose(js.positions[-1], Q[-1])
    assert not any(js.skipped.values())
    assert session_metadata(folder) == {'rvcal_model': {'yaml': MODEL_YAML}}
    assert session_topics(folder) == {STREAM: (JS, 60), POSES: (JS, 3), EVENTS: (STR, 4),
                                      CALIBRATION: (STR, 1)}
    qos = session_qos(folder)
    assert [(p['durability'], p['depth']) for t in (STREAM, POSES, CALIBRATION)
            for p in qos[t]] == [('volatile', 1000), ('transient_local', 10000),
                                 ('transient_local', 1)]
    kinds = [(e['event'], e['session']) for e in events(folder)]
    assert kinds == [('session_start', folder.name)] + [('capture', folder.name)] * 3
    assert said == []
    assert log.close() == ''                          # idempotent: nothing said twice
    assert needs_repair(folder) == ''
    with pytest.raises(SessionLogDown) as err:
        capture(log, 3, Q[0], 1)
    assert err.value.error == ''                      # closed: no failure to name


def test_session_folders_are_never_reused(tmp_path):
    t = 1_765_000_000.0
    first = session_folder(tmp_path, 'ur5e/left arm', t)
    assert first.parent == tmp_path and first.name.endswith('_ur5e_left_arm')
    first.mkdir()
    second = session_folder(tmp_path, 'ur5e/left arm', t)
    assert second.name == first.name + '_2'
    second.mkdir()
    assert session_folder(tmp_path, 'ur5e/left arm', t).name == first.name + '_3'
    assert session_folder(tmp_path, '', t).name.endswith('_robot')


def test_a_full_disk_keeps_every_committed_capture_and_refuses_the_rest(
        tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)
    for k in (0, 1):
        stream(log, Q[k])
        capture(log, k, Q[k], STAMPS[k])
    size = log.path.joinpath(f'{log.session}_0.mcap').stat().st_size
    stream(log, Q[2], n=200)              # in the open chunk, not flushed yet
    disk.free = 100                       # the next chunk is cut short, then ENOSPC
    with pytest.raises(SessionLogDown) as err:
        capture(log, 2, Q[2], STAMPS[2])
    why = f'{FULL} (writing a capture)'
    assert str(err.value) == err.value.error == why == log.error
    assert not log.up
    # cut back to the last complete flush: the half-written chunk is gone
    mcap = log.path / f'{log.session}_0.mcap'
    assert mcap.stat().st_size == size
    # said once, in one line, naming the way back
    assert len(said) == 1 and said[0].startswith(why) and 'rvcal repair' in said[0]
    assert '\n' not in said[0]
    # every later record refused with the same line; nothing reaches the file
    disk.free = None
    for _ in range(2):
        with pytest.raises(SessionLogDown, match=re.escape(why)):
            capture(log, 2, Q[2], STAMPS[2])
    assert not stream(log, Q[2], n=3)
    log.flush()
    assert mcap.stat().st_size == size and len(said) == 1
    # read back as a killed session is, every acknowledged capture in it
    got = read_captured_poses(log.path)
    assert np.allclose(got.positions, Q[:2]) and got.stamps == STAMPS[:2] and not got.damaged
    assert 'unfinished' in needs_repair(log.path)
    line = log.close()
    assert line.startswith(f'session log NOT finished ({why}): {log.path} keeps everything '
                           'acknowledged') and f'rvcal repair {log.path}' in line
    assert log.close() == ''                          # said once
    assert mcap.stat().st_size == size
    repair(log.path)
    assert np.allclose(read_captured_poses(log.path).positions, Q[:2])


def test_a_full_disk_met_by_the_stream_refuses_the_next_capture(tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)
    capture(log, 0, Q[0], STAMPS[0])
    disk.free = 0
    # the stream fills a chunk (writes happen when one is full): that write fails
    assert not stream(log, Q[1], n=20000)
    why = f'{FULL} (logging a JointState)'
    assert log.error == why and not log.up
    with pytest.raises(SessionLogDown, match=re.escape(why)):
        capture(log, 1, Q[1], STAMPS[1])
    assert np.allclose(read_captured_poses(log.path).positions, Q[:1])


def test_a_batch_of_the_stream_says_how_many_were_not_logged(tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)

    def batch(n, t0):
        return [(STREAM, encode_joint_state(t0 + k, JOINTS, Q[0]), t0 + k, t0 + k)
                for k in range(n)]

    assert log.write_all(batch(50, 1_700_000_000_000_000_000)) == 0
    capture(log, 0, Q[0], STAMPS[0])
    disk.free = 0
    # a chunk fills and is written mid-batch: that message and the rest are not logged
    lost = log.write_all(batch(20000, 1_700_000_001_000_000_000), 'logging a JointState')
    assert 0 < lost < 20000
    assert log.error == f'{FULL} (logging a JointState)' and len(said) == 1
    assert log.write_all(batch(5, 1_700_000_002_000_000_000)) == 5
    assert len(read_joint_states(log.path, STREAM, JOINTS).t) == 50


def test_a_failed_periodic_flush_brings_the_log_down(tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)
    stream(log, Q[0])
    disk.free = 0
    log.flush('flushing the session log')
    assert log.error == f'{FULL} (flushing the session log)' and not log.up


def test_a_failed_fsync_refuses_the_capture(tmp_path, said, monkeypatch):
    log = new_log(tmp_path, said)
    start(log)

    def fsync(fd):                        # the capture's is the only one from now on
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(os, 'fsync', fsync)
    with pytest.raises(SessionLogDown) as err:
        capture(log, 0, Q[0], STAMPS[0])
    assert err.value.error == log.error == (
        f'log write failed: [Errno {errno.EIO}] {os.strerror(errno.EIO)} (syncing a capture)')
    assert not log.up


def test_a_session_folder_removed_under_the_log_refuses_the_next_capture(tmp_path, said):
    log = new_log(tmp_path / 'sessions', said)
    start(log)
    capture(log, 0, Q[0], STAMPS[0])
    folder = log.path
    shutil.rmtree(folder)                 # the file stays open: writes would still "succeed"
    stream(log, Q[1])
    with pytest.raises(SessionLogDown) as err:
        capture(log, 1, Q[1], STAMPS[1])
    assert err.value.error == log.error
    assert log.error.startswith(f'log write failed: [Errno {errno.ENOENT}] the session file ')
    assert log.error.endswith(' was removed (syncing a capture)'), log.error
    assert not log.up and len(said) == 1
    assert log.close().startswith(f'session log NOT finished ({log.error})')
    assert not folder.exists()
    # the periodic flush notices it too, without a capture
    log2 = new_log(tmp_path / 'sessions', said)
    start(log2)
    shutil.rmtree(log2.path)
    log2.flush('flushing the session log')
    assert not log2.up and log2.error.endswith('was removed (flushing the session log)')


def test_reset_finishes_the_session_and_starts_a_new_one(tmp_path, said):
    log = new_log(tmp_path, said)
    start(log)
    capture(log, 0, Q[0], STAMPS[0])
    first = log.path
    reset = log.event('reset', 3)
    assert log.end((EVENTS, reset, time.time_ns())) == ''
    assert not log.up and needs_repair(first) == ''
    assert [e['event'] for e in events(first)] == ['session_start', 'capture', 'reset']
    start(log)
    assert log.path != first and log.session == log.path.name
    capture(log, 0, Q[1], STAMPS[1])
    log.close()
    np.testing.assert_array_equal(read_captured_poses(first).positions, Q[:1])
    got = read_captured_poses(log.path)
    assert got.session == log.path.name and np.allclose(got.positions, Q[1:2])
    with pytest.raises(RuntimeError):     # one session at a time
        log2 = new_log(tmp_path, said)
        log2.open()
        log2.open()


def test_a_session_ended_by_reset_reads_back_with_the_poses_it_finished_with(
        tmp_path, said, capsys):
    """
    The reset event is the finished session's last record: it ends it, it does not empty it.

    (The reader applied it as "empty the list": a session ended by reset read 0 poses.)
    """
    log = new_log(tmp_path, said)
    start(log)
    for k, q in enumerate(Q):
        capture(log, k, q, STAMPS[k])
    log.commit([(EVENTS, log.event('discard', 3, index=2))])     # discard_last: pose 2
    first = log.path
    assert log.end((EVENTS, log.event('reset', 4), time.time_ns())) == ''
    assert [e['event'] for e in events(first)][-2:] == ['discard', 'reset']
    start(log)                                  # the new session: nothing captured yet
    log.close()
    got = read_captured_poses(first)
    assert got.session == first.name and got.total == 2 and got.list_indices == [0, 1]
    np.testing.assert_array_equal(got.positions, Q[:2])
    assert got.stamps == STAMPS[:2] and got.skipped == []
    assert read_captured_poses(log.path).total == 0
    from rvcal_ros.cli import main                 # rvcal info says how it ended
    assert main(['info', str(first)]) == 0
    assert f'recorder session: {first.name}; finished by a reset\n' in capsys.readouterr().out


def test_after_a_full_disk_a_reset_starts_again_once_there_is_space(tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)
    capture(log, 0, Q[0], STAMPS[0])
    first = log.path
    disk.free = 0
    with pytest.raises(SessionLogDown):
        capture(log, 1, Q[1], STAMPS[1])
    why = log.error
    # the old session is left as it is; the new one cannot start: no folder is left
    assert log.end((EVENTS, log.event('reset', 3), 7)) == why
    with pytest.raises(OSError):
        log.open()
    assert log.error == f'{FULL} (starting a new session in {tmp_path})'
    assert sorted(tmp_path.iterdir()) == [first] and log.path == first
    with pytest.raises(SessionLogDown, match=re.escape(log.error)):
        capture(log, 1, Q[1], STAMPS[1])
    disk.free = None
    assert log.end() == f'{FULL} (starting a new session in {tmp_path})'
    start(log)
    assert log.up and log.error == '' and log.path != first
    capture(log, 0, Q[2], STAMPS[2])
    assert log.close() == f'session log finished: {log.path}'
    assert np.allclose(read_captured_poses(first).positions, Q[:1])
    assert np.allclose(read_captured_poses(log.path).positions, Q[2:])


def test_a_failed_finish_at_reset_is_said_and_keeps_the_session_readable(
        tmp_path, disk, said):
    log = new_log(tmp_path, said)
    start(log)
    capture(log, 0, Q[0], STAMPS[0])
    disk.free = 0                         # the footer cannot be written
    ended = log.end((EVENTS, log.event('reset', 3), 7))
    assert ended == f'{FULL} (finishing the session at reset)' == log.error
    assert len(said) == 1
    assert np.allclose(read_captured_poses(log.path).positions, Q[:1])


def test_a_session_that_cannot_start_leaves_no_folder(tmp_path, disk, said, monkeypatch):
    log = new_log(tmp_path / 'full', said)
    log.open()
    started = log.path.joinpath(f'{log.session}_0.mcap').stat().st_size
    log.close()
    # the disk full anywhere in the start: the header, the model
    for free in range(0, started, 7):
        disk.free = free
        log = new_log(tmp_path / 'sessions', said)
        with pytest.raises(OSError):
            log.open()
        assert list((tmp_path / 'sessions').iterdir()) == [], free
        assert not log.up and log.error.startswith(FULL) and log.path is None
    disk.free = None
    # or the disk refusing the first sync
    real = os.fsync

    def fsync(fd):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(os, 'fsync', fsync)
    with pytest.raises(OSError):
        log.open()
    monkeypatch.setattr(os, 'fsync', real)
    assert list((tmp_path / 'sessions').iterdir()) == []
    assert log.error.startswith(f'log write failed: [Errno {errno.EIO}]')
    blocked = tmp_path / 'a file'
    blocked.write_text('')
    log = new_log(blocked, said)          # log_dir is a file: mkdir fails
    with pytest.raises(OSError):
        log.open()
    assert log.error.startswith('log write failed: [Errno ')
    assert log.close() == ''              # nothing to finish, nothing said
    assert said == []


def test_log_error_text_is_one_line_naming_a_full_disk():
    assert log_error_text(OSError(errno.EDQUOT, 'Disk quota exceeded'), 'x') == \
        'log disk full: Disk quota exceeded (x)'
    assert log_error_text(OSError(errno.EACCES, 'Permission denied')) == \
        f'log write failed: [Errno {errno.EACCES}] Permission denied'


def test_the_session_log_imports_no_ros():
    code = ('import sys, rvcal_ros.bag.session_log; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rosidl_runtime_py", "rcl_interfaces", "std_msgs", "sensor_msgs")))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       cwd=str(Path(__file__).resolve().parents[1]), timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == '[]', r.stdout
