"""
The simulated arm's JointState rate as a subscriber in another process receives it.

Run by hand (on a quiet machine; what test_sim_arm no longer asserts):

    .venv/bin/python bench/bench_sim_arm.py [--rate 250] [--seconds 10] [--rounds 3]

Each round starts ``rvcal_sim_arm`` at ``--rate`` and counts the messages a client
receives over ``--seconds`` after the first one; prints received msg/s and its ratio to
the rate asked, per round and the median. On an idle 2-core machine it should be near 1;
under load (two live tests at once) it was seen at 0.6.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import MODEL, RosClient, node_log, start_node, stop  # noqa: E402


def one_round(rate: float, seconds: float, tmp: Path) -> float:
    from sensor_msgs.msg import JointState

    from rvcal_ros.nodes.common import QOS_STREAM
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': MODEL, 'rate_hz': rate, 'n_poses': 4, 'hold_s': 1.5},
                     tmp)
    try:
        with RosClient('bench_sim_arm') as c:
            states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
            if not c.spin_until(lambda: len(states) > 10, 30.0):
                raise SystemExit(f'no JointState from the sim arm\n{node_log(sim)[-2000:]}')
            n0, t0 = len(states), time.monotonic()
            c.spin_until(lambda: False, seconds)
            return (len(states) - n0) / (time.monotonic() - t0)
    finally:
        stop(sim)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument('--rate', type=float, default=250.0)
    p.add_argument('--seconds', type=float, default=10.0)
    p.add_argument('--rounds', type=int, default=3)
    a = p.parse_args()
    got = []
    with tempfile.TemporaryDirectory(prefix='bench_sim_arm_') as tmp:
        for i in range(a.rounds):
            r = one_round(a.rate, a.seconds, Path(tmp))
            got.append(r)
            print(f'round {i + 1}: {r:.1f} msg/s received of {a.rate:g} ({r / a.rate:.3f})')
    m = float(np.median(got))
    print(f'median: {m:.1f} msg/s of {a.rate:g} ({m / a.rate:.3f})')


if __name__ == '__main__':
    main()
