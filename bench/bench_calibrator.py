"""
A calibrator that joins late: time to rebuild its pose list from latched messages.

Run by hand: .venv/bin/python bench/bench_calibrator.py [--counts 100,500,2000]
[--runs 3] [--baseline main]

This process plays the recorder: it publishes N poses (/rvcal/poses) and their capture
events (/rvcal/events, the session protocol: session_start, then one capture per pose
tied to its pose by stamp), latched, then starts a calibrator process and measures

- rebuild: from the moment both of the calibrator's subscriptions are matched (seen on
  this side's publishers; the latched history is sent from then on) until the first
  status of that process that reports all N poses;
- total: from the process start to the same status (imports, model, setup, discovery).

The baseline is the calibrator of another git revision (``--baseline``, exported with
``git archive`` into a temporary folder and run from there) on the same latched data,
interleaved with the current tree run by run. Figures are medians.
"""
import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import REPO, RosClient, node_command, ros_env, stop  # noqa: E402

from benchlib import export  # noqa: E402

MODEL = str(REPO / 'config' / 'rv3aj_paper.yaml')
CAL = 'rvcal_ros.nodes.calibrator'
SESSION = '20260101-000000_bench'


def publish_session(c: RosClient, model, q: np.ndarray):
    """Latched session_start + N (pose, capture event) pairs; keeps the publishers."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from rvcal_ros.nodes.common import QOS_LATCHED
    poses = c.publisher(JointState, '/rvcal/poses', QOS_LATCHED)
    events = c.publisher(String, '/rvcal/events', QOS_LATCHED)
    t0 = time.time_ns()
    events.publish(String(data=json.dumps({
        'event': 'session_start', 'session': SESSION, 'time_ns': t0,
        'recorder': '/rvcal/recorder', 'model': model.name, 'setup': ''})))
    names = list(model.joint_names)
    for i, row in enumerate(q):
        stamp = t0 + (i + 1) * 1_000_000
        msg = JointState(name=names, position=[float(x) for x in row])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        poses.publish(msg)
        events.publish(String(data=json.dumps({
            'event': 'capture', 'session': SESSION, 'index': i, 'setup': '',
            'stamp_ns': stamp, 'samples': 100, 'time_ns': stamp,
            'positions_deg': {n: round(float(np.degrees(v)), 6)
                              for n, v in zip(names, row)}})))
    return poses, events


def measure(c: RosClient, pubs, n: int, src: Path, tmp: Path) -> tuple[float, float]:
    """(rebuild s, total s) of one calibrator process run from source tree ``src``."""
    from diagnostic_msgs.msg import DiagnosticArray

    from rvcal_ros.nodes.common import QOS_STATUS
    done: list[float] = []
    t_start_ns = time.time_ns()

    def on_status(msg):
        st = msg.status[0]
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        kv = {v.key: v.value for v in st.values}
        if stamp >= t_start_ns and kv.get('poses') == str(n) and not done:
            done.append(time.monotonic())

    sub = c.node.create_subscription(DiagnosticArray, '/rvcal/status', on_status,
                                     QOS_STATUS)
    log = open(tmp / 'calibrator.log', 'ab')
    t_start = time.monotonic()
    proc = subprocess.Popen(node_command(CAL, {'model_file': MODEL, 'log_dir': str(tmp)}),
                            cwd=str(src), env=ros_env(tmp, PYTHONPATH=str(src)),
                            stdout=log, stderr=subprocess.STDOUT)
    log.close()
    t_match = None
    try:
        deadline = t_start + 120.0
        while not done and time.monotonic() < deadline:
            c.executor.spin_once(timeout_sec=0.005)
            if t_match is None and all(p.get_subscription_count() > 0 for p in pubs):
                t_match = time.monotonic()
        if not done:
            raise RuntimeError(f'no status with {n} poses from {src} within 120 s; '
                               f'see {tmp / "calibrator.log"}')
    finally:
        stop(proc)
        c.node.destroy_subscription(sub)
    return done[0] - (t_match or t_start), done[0] - t_start


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--counts', default='100,500,2000')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--baseline', default='main', help='git revision to compare with '
                    '("" for none)')
    args, _ = ap.parse_known_args()
    from rvcal_ros.model import load_model
    from rvcal_ros.planning.reachable import sample_reachable
    model = load_model(MODEL)
    trees = {'this tree': REPO}
    if args.baseline:
        trees = {f'baseline {args.baseline}': export(args.baseline, 'bench_cal_'), **trees}
    tmp = Path(tempfile.mkdtemp(prefix='bench_calibrator_'))
    rng = np.random.default_rng(3)
    print(f'{"poses":>6} {"tree":<16} {"rebuild s (median)":>19} {"total s":>8}   runs')
    for n in [int(x) for x in args.counts.split(',')]:
        q = sample_reachable(model, n, rng)
        times = {k: [] for k in trees}
        with RosClient(f'bench_cal_{n}') as c:
            pubs = publish_session(c, model, q)
            for _ in range(args.runs):
                for name, src in trees.items():
                    times[name].append(measure(c, pubs, n, src, tmp))
        for name, got in times.items():
            rebuild = statistics.median(t[0] for t in got)
            total = statistics.median(t[1] for t in got)
            runs = ' '.join(f'{t[0]:.3f}' for t in got)
            print(f'{n:>6} {name:<16} {rebuild:>19.3f} {total:>8.2f}   {runs}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
