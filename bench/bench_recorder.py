"""Recorder under a 1 kHz x 6-joint JointState stream from another process.

Run by hand: .venv/bin/python bench/bench_recorder.py [--seconds 600] [--rate 1000]

Reports messages published vs logged, recorder RSS at start and end, recorder CPU time
per message (from /proc), capture reply latency p50/p99 (arm still), and the delivery
lag (log time - header stamp) seen in the log.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import REPO, RosClient, node_log, ros_env, start_node, stop  # noqa: E402

MODEL = str(REPO / 'config' / 'ur_like_6axis.yaml')


def publish(seconds: float, rate: float) -> None:
    """Child mode: publish a still 6-joint arm with sensor noise; print the count."""
    from sensor_msgs.msg import JointState

    from rvcal_ros.cdr import encode_joint_state
    from rvcal_ros.model import load_model
    from rvcal_ros.nodes.common import QOS_STREAM
    names = load_model(MODEL).joint_names
    rng = np.random.default_rng(0)
    base = np.radians([10.0, -40.0, 60.0, 20.0, 30.0, -15.0])[:len(names)]
    with RosClient('bench_pub') as c:
        pub = c.publisher(JointState, '/joint_states', QOS_STREAM)
        assert c.wait_for_subscriber(pub, 30.0)
        time.sleep(1.0)
        n, t0 = 0, time.monotonic()
        end = t0 + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                break
            q = base + rng.normal(0, np.radians(0.002), len(names))
            pub.publish(encode_joint_state(time.time_ns(), names, q))
            n += 1
            delay = t0 + n / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        time.sleep(1.0)
        print(n, flush=True)


def proc_stats(pid: int) -> tuple[float, float]:
    """(RSS MiB, CPU seconds user+system) of a process."""
    with open(f'/proc/{pid}/status') as f:
        rss = next(int(line.split()[1]) for line in f if line.startswith('VmRSS')) / 1024
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    import os
    tick = os.sysconf('SC_CLK_TCK')
    return rss, (int(fields[11]) + int(fields[12])) / tick


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=600.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--publish', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publish:
        publish(args.seconds, args.rate)
        return 0
    import subprocess

    from rvcal_ros.bag import iter_messages
    from rvcal_ros.cdr import decode_joint_state
    tmp = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': MODEL, 'log_dir': str(tmp / 'sessions')}, tmp)
    latencies, refused = [], []
    with RosClient('bench') as c:
        assert c.wait_for_service('/rvcal/capture', timeout=30.0), node_log(rec)
        pub = subprocess.Popen([sys.executable, __file__, '--publish', '--seconds',
                                str(args.seconds), '--rate', str(args.rate)],
                               env=ros_env(tmp), stdout=subprocess.PIPE, text=True)
        c.spin_for(3.0)
        rss0, cpu0 = proc_stats(rec.pid)
        t0 = time.monotonic()
        samples = []
        while pub.poll() is None and time.monotonic() - t0 < args.seconds + 30:
            t = time.perf_counter()
            r = c.call_trigger('/rvcal/capture')
            (latencies if r.success else refused).append(
                (time.perf_counter() - t) * 1e3 if r.success else r.message)
            if len(latencies) % 30 == 1:
                samples.append(proc_stats(rec.pid))
            c.spin_for(1.0)
        rss1, cpu1 = proc_stats(rec.pid)
        published = int(pub.communicate(timeout=30)[0].strip().splitlines()[-1])
        elapsed = time.monotonic() - t0
    assert stop(rec, timeout=30) == 0, node_log(rec)
    (folder,) = (tmp / 'sessions').iterdir()
    logged, lag = 0, []
    for topic, _, log_ns, _, data in iter_messages(folder, ['/joint_states']):
        logged += 1
        if logged % 10 == 0:
            lag.append((log_ns - decode_joint_state(data).stamp_ns) / 1e6)
    lat = np.array(latencies)
    rss_path = ' '.join(f'{r:.0f}' for r, _ in samples)
    print(f'seconds={args.seconds:g} rate={args.rate:g} Hz x 6 joints')
    print(f'published={published} logged={logged} missing={published - logged}')
    print(f'recorder RSS MiB: start {rss0:.1f} end {rss1:.1f} (samples: {rss_path})')
    print(f'recorder CPU: {cpu1 - cpu0:.1f} s over {elapsed:.0f} s = '
          f'{100 * (cpu1 - cpu0) / elapsed:.0f}% of a core, '
          f'{1e6 * (cpu1 - cpu0) / max(published, 1):.0f} us/message')
    if len(lat):
        print(f'capture latency ms (n={len(lat)}): p50 {np.percentile(lat, 50):.1f} '
              f'p99 {np.percentile(lat, 99):.1f} max {lat.max():.1f}; refused {len(refused)}'
              + (f' e.g. {refused[0]!r}' if refused else ''))
    if lag:
        print(f'delivery lag ms: p50 {np.percentile(lag, 50):.2f} '
              f'p99 {np.percentile(lag, 99):.1f} max {max(lag):.1f}')
    print(f'log: {folder} ({sum(f.stat().st_size for f in folder.iterdir()) / 1e6:.1f} MB)')
    return 0 if published == logged else 1


if __name__ == '__main__':
    raise SystemExit(main())
