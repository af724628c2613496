"""
A recorder's session log, written with the project's writer, for damage tests and benches.

The recorder's order of writing: metadata (the model), its topics (the joint stream, the
captured poses and events, the calibrator's latched outputs), a ``session_start`` event;
the joint stream as it arrives (chunks fill and close by size); each capture's pose and
its event, then a flush (and each discard's event, then a flush); a latched result at the
end; the file finished. One attachment (a calibration photo, say) is added mid-session so
that every MCAP record type the project may meet is in the file (the recorder writes
none; other tools do). The pose list it leaves, and the pose list as of any byte the
file may be cut at, are known from the script, so a reader of a damaged or cut copy can
be checked against them independently of the reader.
"""
import json
import os
import signal
import struct
import subprocess
import sys

import numpy as np

from rvcal_ros.bag import SessionWriter
from rvcal_ros.bag.cdr import encode_joint_state, encode_string

JS = 'sensor_msgs/msg/JointState'
STR = 'std_msgs/msg/String'
T0 = 1_700_000_000_000_000_000
SESSION = '20261214-211500_rv3aj_paper'


def recorder_session(path, model, q, *, discards=(7, 19), js_per_hold=15, chunk_size=4000,
                     compression='zstd', session=SESSION, finish=True, attachment=True,
                     verify=()):
    """
    Write a session of ``len(q)`` captures; ``discards``: after these captures, discard_last.

    Return the expected pose list: a list of (capture number, pose row of q) and, for each
    flush, (file size after it, the pose list then) so that a cut file's list is known.
    ``finish`` False: the writer is left open after its last flush (as a killed recorder
    leaves it; returned third). ``verify``: the capture numbers made with the recorder's
    ``role: verify`` (the others: calibrate).
    """
    names = model.joint_names
    listed = []                 # (capture ordinal, q row) of the current list
    checkpoints = [(0, [])]
    w = SessionWriter(path, compression=compression, chunk_size=chunk_size,
                      metadata={'rvcal_model': {'yaml': model.to_yaml()}})
    w.add_topic('/joint_states', JS, 'reliable_volatile')
    w.add_topic('/rvcal/poses', JS, 'reliable_transient_local', 1)
    w.add_topic('/rvcal/events', STR, 'reliable_transient_local', 1)
    for topic in ('/rvcal/calibration', '/rvcal/robot_description'):
        w.add_topic(topic, STR, 'reliable_transient_local', 1)
    t = T0

    def event(**e):
        w.write('/rvcal/events', encode_string(json.dumps(
            {'event': e.pop('event'), 'session': session, **e, 'time_ns': t})), t, t)

    def flush():
        w.flush()
        checkpoints.append((path.stat().st_size, list(listed)))

    event(event='session_start', recorder='/rvcal/recorder', model=model.name, setup='')
    flush()
    for k, pose in enumerate(q):
        for i in range(js_per_hold):
            t += 10_000_000
            noisy = pose + np.radians(0.002) * np.sin(i + k)
            w.write('/joint_states', encode_joint_state(t, names, noisy), t, t)
        t += 1_000_000
        w.write('/rvcal/poses', encode_joint_state(t, names, pose), t, t)
        deg = {n: round(float(np.degrees(v)), 6) for n, v in zip(names, pose)}
        event(event='capture', index=len(listed), setup='', samples=js_per_hold,
              stamp_ns=t, positions_deg=deg, role='verify' if k in verify else 'calibrate')
        listed.append((k, pose))
        flush()
        if k in discards:
            t += 1_000_000
            event(event='discard', index=len(listed) - 1)
            listed.pop()
            flush()
        if k == len(q) // 2 and attachment:
            w.add_attachment(t, t, 'cell.jpg', 'image/jpeg', bytes(range(256)) * 2)
            checkpoints.append((path.stat().st_size, list(listed)))
    t += 1_000_000
    w.write('/rvcal/calibration', encode_string('rvcal_result: 1\n'), t, t)
    w.flush()
    if not finish:
        return listed, checkpoints, w
    w.close()
    return listed, checkpoints


def positions(listed) -> np.ndarray:
    return np.array([pose for _, pose in listed], dtype=np.float64)


NAMES = {0x01: 'header', 0x02: 'footer', 0x03: 'schema', 0x04: 'channel', 0x05: 'message',
         0x06: 'chunk', 0x07: 'message index', 0x08: 'chunk index', 0x09: 'attachment',
         0x0A: 'attachment index', 0x0B: 'statistics', 0x0C: 'metadata',
         0x0D: 'metadata index', 0x0E: 'summary offset', 0x0F: 'data end'}


def record_map(data: bytes) -> list[tuple[int, int, str]]:
    """Return (start, end, kind) of every top-level record; chunk header and payload apart."""
    out = [(0, 8, 'magic')]
    pos, summary = 8, False
    finished = data[-8:] == data[:8]
    while pos + 9 <= len(data) - (8 if finished else 0):
        op = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + 9 + length
        kind = NAMES.get(op, f'op {op:#x}')
        if op == 0x06:
            (n,) = struct.unpack_from('<I', data, pos + 9 + 28)
            head = pos + 9 + 32 + n + 8
            out.append((pos, head, 'chunk header'))
            out.append((head, end, 'chunk payload'))
        else:
            out.append((pos, end, f'{"summary " if summary and op != 0x02 else ""}{kind}'))
        summary = summary or op == 0x0F
        pos = end
    if finished:
        out.append((len(data) - 8, len(data), 'magic'))
    return out


def kind_at(rmap, off: int) -> str:
    for a, b, kind in rmap:
        if a <= off < b:
            return kind
    return '?'


def kill_when_ready(script: str, *args, cwd) -> None:
    """Run ``python -c script args`` until it prints ``ready``, then SIGKILL it."""
    proc = subprocess.Popen([sys.executable, '-c', script, *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, env=dict(os.environ), text=True)
    try:
        assert proc.stdout.readline().strip() == 'ready'
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
