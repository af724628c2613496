"""Decode speed of JointState sessions: rvcal_ros.bag.read_joint_states vs rosbags.

Run by hand: .venv/bin/python bench/bench_decode.py [N_MESSAGES]
"""
import datetime
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rvcal_ros.bag import SessionWriter, read_joint_states  # noqa: E402
from rvcal_ros.cdr import encode_joint_state  # noqa: E402

JOINTS = [f'J{i}' for i in range(1, 7)]
RUNS = 5


def write_session(folder: Path, n: int) -> Path:
    path = folder / 'bench_session'
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(0, 1e-3, (n, 6)), axis=0)
    with SessionWriter(path, compression='zstd') as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState', 'best_effort')
        t0 = 1_700_000_000_000_000_000
        for i in range(n):
            t = t0 + i * 2_000_000
            w.write('/joint_states', encode_joint_state(t, JOINTS, q[i], q[i] * 0, ()), t)
    return path


def ours(path: Path) -> int:
    return len(read_joint_states(path, joints=JOINTS).t)


def rosbags_reader(path: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n = 0
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([path], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == '/joint_states']
        rows = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            rows.append(msg.position)
            n += 1
    return n


def measure(fn, path: Path, n: int) -> float:
    rates = []
    for _ in range(RUNS):
        start = time.perf_counter()
        got = fn(path)
        rates.append(n / (time.perf_counter() - start))
        assert got == n, (fn.__name__, got, n)
    return statistics.median(rates)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    print(f'date: {datetime.datetime.now().isoformat(timespec="seconds")}')
    print(f'machine: {platform.platform()}, {platform.processor() or platform.machine()}, '
          f'{os.cpu_count()} cpus, python {platform.python_version()}')
    with tempfile.TemporaryDirectory() as tmp:
        path = write_session(Path(tmp), n)
        size = sum(f.stat().st_size for f in path.iterdir())
        print(f'session: {n} JointState messages (6 joints, zstd chunks), {size / 1e6:.1f} MB')
        a = measure(ours, path, n)
        b = measure(rosbags_reader, path, n)
    print(f'{"reader":<36}{"median msg/s":>14}')
    print(f'{"rvcal_ros.bag.read_joint_states":<36}{a:>14,.0f}')
    print(f'{"rosbags AnyReader + deserialize":<36}{b:>14,.0f}')
    print(f'ratio: {a / b:.1f}x  ({RUNS} runs each, median)')


if __name__ == '__main__':
    main()
