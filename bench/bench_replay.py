"""
Replay throughput: messages/s republished by `rvcal replay` vs the recorded rate.

Run by hand: .venv/bin/python bench/bench_replay.py [--seconds 60] [--rate-hz 1000]

Writes a session of --seconds of 6-joint JointState at --rate-hz (plus a few poses),
replays it at 1x, 10x and as fast as it goes (--rate 1000), with a subscriber in this process
counting what arrives.
"""
import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import REPO, RosClient, ros_env  # noqa: E402

from rvcal_ros.bag import SessionWriter  # noqa: E402
from rvcal_ros.bag.cdr import encode_joint_state  # noqa: E402

T0 = 1_760_000_000 * 10**9


def write_session(path: Path, seconds: float, rate_hz: float) -> int:
    names = [f'joint_{i}' for i in range(1, 7)]
    n = int(seconds * rate_hz)
    q = np.cumsum(np.random.default_rng(0).normal(0, 1e-4, (n, 6)), axis=0)
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(n):
            t = T0 + int(k * 1e9 / rate_hz)
            w.write('/joint_states', encode_joint_state(t, names, q[k]), t, t)
    return n


def run(session: Path, tmp: Path, rate: float, n: int) -> tuple[float, float, int, str]:
    from sensor_msgs.msg import JointState

    from rvcal_ros.nodes.common import QOS_STREAM
    with RosClient('bench_replay') as c:
        got = []
        c.node.create_subscription(JointState, '/joint_states',
                                   lambda d: got.append(time.monotonic()), QOS_STREAM,
                                   raw=True)
        proc = subprocess.Popen([sys.executable, '-m', 'rvcal_ros.cli', 'replay', str(session),
                                 '--rate', str(rate), '--start-delay', '15'],
                                cwd=str(REPO), env=ros_env(tmp), stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        c.spin_until(lambda: len(got) >= n or proc.poll() is not None, 3600)
        c.spin_until(lambda: len(got) >= n, 5.0)
        out = proc.communicate(timeout=60)[0].strip()
    span = got[-1] - got[0] if len(got) > 1 else 0.0
    return (len(got) - 1) / span if span else 0.0, span, len(got), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rate-hz', type=float, default=1000.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench_replay_'))
    session = tmp / 'session'
    n = write_session(session, args.seconds, args.rate_hz)
    print(f'session: {n} messages, {args.seconds:g} s recorded at {args.rate_hz:g} msg/s')
    print(f'{"--rate":>8} {"received msg/s":>15} {"expected msg/s":>15} {"received":>10} '
          f'{"wall s":>8}')
    for rate in (1.0, 10.0, 1000.0):
        got_rate, span, count, out = run(session, tmp, rate, n)
        expected = args.rate_hz * rate
        print(f'{rate:>8g} {got_rate:>15.0f} {expected:>15.0f} {count:>10} {span:>8.1f}')
        print(f'         replay said: {out.splitlines()[-1] if out else "?"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
