"""
Bursts of calibrate calls: answered, how fast, at what cost, beside a baseline.

Run by hand: .venv/bin/python bench/bench_calibrate_burst.py [--runs 3] [--poses 40]
[--burst 10] [--baseline main]

This process plays the recorder (latched poses and capture events of one session, closed
loop poses simulated with a true robot that differs from the model) and starts a
calibrator process from each tree in turn: the baseline (``--baseline``, exported with
``git archive``) and this one, interleaved run by run. Two scenarios per run:

- burst: ``--burst`` calibrate calls sent at once, all poses there;
- queued: 20 more poses in fives-after-fours: after every 4th capture, 5 calls at once.

Per scenario: calls answered (of those sent), successes, calibrations run (result files
written), seconds from the first call to the last answer, CPU seconds of the calibrator
process over it (from /proc), and whether the process was still up. Figures are medians
over runs (the answered counts: the minimum too).
"""
import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import REPO, RosClient, node_command, ros_env  # noqa: E402

from benchlib import export  # noqa: E402

MODEL = str(REPO / 'config' / 'rv3aj_paper.yaml')
CAL = 'rvcal_ros.nodes.calibrator'
TIMEOUT_S = 120.0


def cpu_s(pid: int) -> float:
    import os
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Session:
    """Latched poses and events of one recorder session (the protocol's stamps)."""

    def __init__(self, c: RosClient, model, name: str):
        import json

        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from rvcal_ros.nodes.common import QOS_LATCHED
        self.json, self.JointState, self.String = json, JointState, String
        self.poses = c.publisher(JointState, '/rvcal/poses', QOS_LATCHED)
        self.events = c.publisher(String, '/rvcal/events', QOS_LATCHED)
        self.model, self.name, self.n = model, name, 0
        self.t = time.time_ns()
        self._event({'event': 'session_start', 'recorder': '/rvcal/recorder',
                     'model': model.name, 'setup': ''})

    def _event(self, e):
        self.t += 1_000_000
        self.events.publish(self.String(data=self.json.dumps(
            {**e, 'session': self.name, 'time_ns': self.t, 'wall_ns': time.time_ns()})))

    def capture(self, q):
        self.t += 1_000_000
        msg = self.JointState(name=list(self.model.joint_names), position=[float(x) for x in q])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.t, 1_000_000_000)
        self.poses.publish(msg)
        self._event({'event': 'capture', 'index': self.n, 'stamp_ns': self.t, 'setup': '',
                     'samples': 100})
        self.n += 1


def wait_poses(c: RosClient, got: list, n: int, timeout: float = 60.0) -> bool:
    def ok():
        for m in got[-3:]:
            kv = {v.key: v.value for v in m.status[0].values}
            if m.status[0].name == 'rvcal calibrator' and kv.get('poses') == str(n):
                return True
        return False
    return c.spin_until(ok, timeout)


def calls(c: RosClient, k: int) -> list:
    from std_srvs.srv import Trigger
    cli = c._clients['/rvcal/calibrate']
    return [cli.call_async(Trigger.Request()) for _ in range(k)]


def run_once(src: Path, q, burst: int, n0: int, tmp: Path, tag: str) -> dict:
    """Both scenarios against one calibrator process run from source tree ``src``."""
    from diagnostic_msgs.msg import DiagnosticArray

    from rvcal_ros.model import load_model
    from rvcal_ros.nodes.common import QOS_STATUS
    model = load_model(MODEL)
    out = tmp / tag
    out.mkdir(parents=True)
    log = open(out / 'calibrator.log', 'ab')
    proc = subprocess.Popen(node_command(CAL, {'model_file': MODEL, 'log_dir': str(out)}),
                            cwd=str(src), env=ros_env(out, PYTHONPATH=str(src)),
                            stdout=log, stderr=subprocess.STDOUT)
    log.close()
    res = {}
    try:
        with RosClient(f'bench_burst_{tag}') as c:
            status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
            s = Session(c, model, f'20260101-000000_{tag}')
            assert c.spin_until(lambda: s.poses.get_subscription_count() > 0
                                and s.events.get_subscription_count() > 0, 60)
            for row in q[:n0]:
                s.capture(row)
            assert c.wait_for_service('/rvcal/calibrate', timeout=60)
            assert wait_poses(c, status, n0), f'no status with {n0} poses ({out})'

            def scenario(futures_of, name):
                files0 = len(list(out.glob('*_result*.yaml')))
                cpu0, t0 = cpu_s(proc.pid), time.monotonic()
                futures = futures_of()
                c.spin_until(lambda: all(f.done() for f in futures) or proc.poll() is not None,
                             TIMEOUT_S)
                c.spin_for(0.2)
                answered = [f for f in futures if f.done()]
                res[name] = {
                    'sent': len(futures), 'answered': len(answered),
                    'success': sum(f.result().success for f in answered),
                    'calibrations': len(list(out.glob('*_result*.yaml'))) - files0,
                    'seconds': (time.monotonic() - t0) if len(answered) == len(futures)
                    else float('nan'),
                    'cpu_s': cpu_s(proc.pid) - cpu0, 'alive': proc.poll() is None}

            scenario(lambda: calls(c, burst), 'burst')

            def queued():
                futures = []
                for k in range(n0, n0 + 20, 4):
                    for row in q[k:k + 4]:
                        s.capture(row)
                    futures += calls(c, 5)
                    c.spin_for(0.2)
                return futures
            if proc.poll() is None:
                scenario(queued, 'queued')
            else:
                res['queued'] = {'sent': 25, 'answered': 0, 'success': 0, 'calibrations': 0,
                                 'seconds': float('nan'), 'cpu_s': float('nan'),
                                 'alive': False}
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--poses', type=int, default=40, help='poses before the burst')
    ap.add_argument('--burst', type=int, default=10)
    ap.add_argument('--baseline', default='main', help='git revision to compare with '
                    '("" for none)')
    args, _ = ap.parse_known_args()
    from rvcal_ros.model import load_model
    from rvcal_ros.simulate import simulate_session
    model = load_model(MODEL)
    q = simulate_session(model, args.poses + 20, seed=8, rate_hz=20.0,
                         hold_s=0.5).hold_means()
    trees = {'this tree': REPO}
    if args.baseline:
        trees = {f'baseline {args.baseline}': export(args.baseline, 'bench_burst_'), **trees}
    tmp = Path(tempfile.mkdtemp(prefix='bench_burst_'))
    got = {name: [] for name in trees}
    for run in range(args.runs):
        for k, (name, src) in enumerate(trees.items()):
            got[name].append(run_once(src, q, args.burst, args.poses, tmp, f'r{run}t{k}'))
            print(f'run {run} {name}: {got[name][-1]}', flush=True)
    print()
    print(f'{"tree":<16} {"scenario":<8} {"answered":>12} {"success":>8} {"fits":>5} '
          f'{"seconds":>8} {"CPU s":>6} {"up":>4}')
    for name, runs in got.items():
        for sc in ('burst', 'queued'):
            rows = [r[sc] for r in runs]
            answered = [r['answered'] for r in rows]
            sec = [r['seconds'] for r in rows]
            print(f'{name:<16} {sc:<8} '
                  f'{statistics.median(answered):>5g}/{rows[0]["sent"]:<2} (min {min(answered)}) '
                  f'{statistics.median(r["success"] for r in rows):>4g} '
                  f'{statistics.median(r["calibrations"] for r in rows):>5g} '
                  f'{statistics.median(sec):>8.2f} '
                  f'{statistics.median(r["cpu_s"] for r in rows):>6.2f} '
                  f'{sum(r["alive"] for r in rows)}/{len(rows)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
