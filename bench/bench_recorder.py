"""
Recorder under a 1 kHz x 6-joint JointState stream from another process, beside a baseline.

The baseline recorder (by default the one on the ``main`` branch) runs side by side in
the same run.

Run by hand (minutes; on a quiet machine):

    .venv/bin/python bench/bench_recorder.py [--seconds 120] [--rounds 3] [--rate 1000]
        [--baseline main] [--variants base,ours]

Each round starts every variant as its own process in its own namespace, all subscribed
to the one publisher's ``/joint_states``, for ``--seconds``; a client captures on each
recorder once a second (arm still). Variants: ``base`` (the recorder of the git ref
``--baseline``, exported with ``git archive`` into a temporary folder and run with its own
PYTHONPATH), ``ours`` (this checkout), ``ours-single`` (this checkout with
``stream_executor:=single``: what the EventsExecutor saves).

Per recorder: messages published vs logged, RSS at start and end, CPU time per message
and share of a core (from /proc), capture reply latency p50/p99, delivery lag (log time -
header stamp). The summary gives the median over rounds of each.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import REPO, RosClient, node_command, node_log, ros_env, stop  # noqa: E402

MODEL = 'config/ur_like_6axis.yaml'


def publish(seconds: float, rate: float, subscribers: int) -> None:
    """Child mode: publish a still 6-joint arm with sensor noise; print the count."""
    from sensor_msgs.msg import JointState

    from rvcal_ros.bag.cdr import encode_joint_state
    from rvcal_ros.model import load_model
    from rvcal_ros.nodes.common import QOS_STREAM
    names = load_model(REPO / MODEL).joint_names
    rng = np.random.default_rng(0)
    base = np.radians([10.0, -40.0, 60.0, 20.0, 30.0, -15.0])[:len(names)]
    with RosClient('bench_pub') as c:
        pub = c.publisher(JointState, '/joint_states', QOS_STREAM)
        assert c.spin_until(lambda: pub.get_subscription_count() >= subscribers, 60.0)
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
    tick = os.sysconf('SC_CLK_TCK')
    return rss, (int(fields[11]) + int(fields[12])) / tick


def export_baseline(ref: str, into: Path) -> Path:
    """Export the tree of git ref ``ref`` (e.g. main) into ``into``."""
    into.mkdir(parents=True)
    archive = subprocess.run(['git', '-C', str(REPO), 'archive', ref], check=True,
                             capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(into)], input=archive, check=True)
    return into


def start(variant: str, tree: Path, tmp: Path, env: dict) -> subprocess.Popen:
    ns = '/' + variant.replace('-', '_')
    params = {'model_file': str(tree / MODEL), 'log_dir': str(tmp / variant / 'sessions')}
    if variant == 'ours-single':
        params['stream_executor'] = 'single'
    cmd = node_command('rvcal_ros.nodes.recorder', params, ['-r', f'__ns:={ns}'])
    env = dict(env, PYTHONPATH=os.pathsep.join(
        [str(tree)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep)
                       if p and Path(p).resolve() != REPO.resolve()]))
    log = open(tmp / f'{variant}.log', 'ab')
    proc = subprocess.Popen(cmd, cwd=str(tree), env=env, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    proc.log_path = tmp / f'{variant}.log'
    proc.ns = ns
    return proc


def one_round(args, trees: dict, tmp: Path) -> dict:
    from rvcal_ros.bag import iter_messages
    from rvcal_ros.bag.cdr import decode_joint_state
    env = ros_env(tmp)
    procs = {v: start(v, trees[v], tmp, env) for v in args.variants}
    out = {v: {'lat': [], 'refused': []} for v in procs}
    try:
        with RosClient('bench') as c:
            for v, p in procs.items():
                assert c.wait_for_service(f'{p.ns}/capture', timeout=60.0), node_log(p)
            pub = subprocess.Popen([sys.executable, __file__, '--publish', '--seconds',
                                    str(args.seconds), '--rate', str(args.rate),
                                    '--subscribers', str(len(procs))],
                                   env=env, stdout=subprocess.PIPE, text=True)
            # measure from the moment every recorder captures (data flowing everywhere)
            deadline = time.monotonic() + 60.0
            for v, p in procs.items():
                while not c.call_trigger(f'{p.ns}/capture').success:
                    assert time.monotonic() < deadline, f'{v}: no capture'
                    c.spin_for(0.5)
            t0 = time.monotonic()
            stats0 = {v: proc_stats(p.pid) for v, p in procs.items()}
            while pub.poll() is None and time.monotonic() - t0 < args.seconds + 30:
                for v, p in procs.items():
                    t = time.perf_counter()
                    r = c.call_trigger(f'{p.ns}/capture')
                    if r.success:
                        out[v]['lat'].append((time.perf_counter() - t) * 1e3)
                    else:
                        out[v]['refused'].append(r.message)
                c.spin_for(1.0)
            stats1 = {v: proc_stats(p.pid) for v, p in procs.items()}
            elapsed = time.monotonic() - t0
            published = int(pub.communicate(timeout=30)[0].strip().splitlines()[-1])
    finally:
        for v, p in procs.items():
            code = stop(p, timeout=60)
            assert code == 0, f'{v} exit {code}\n{node_log(p)[-2000:]}'
    for v in procs:
        (folder,) = (tmp / v / 'sessions').iterdir()
        logged, lag = 0, []
        for _, _, log_ns, _, data in iter_messages(folder, ['/joint_states']):
            logged += 1
            if logged % 10 == 0:
                lag.append((log_ns - decode_joint_state(data).stamp_ns) / 1e6)
        cpu = stats1[v][1] - stats0[v][1]
        lat = np.array(out[v]['lat'] or [np.nan])
        out[v].update(published=published, logged=logged, missing=published - logged,
                      rss0=stats0[v][0], rss1=stats1[v][0], cpu_s=cpu,
                      cpu_pct=100 * cpu / elapsed, us_per_msg=1e6 * cpu / max(published, 1),
                      p50=float(np.percentile(lat, 50)), p99=float(np.percentile(lat, 99)),
                      max=float(np.max(lat)), n=len(out[v]['lat']),
                      lag50=float(np.percentile(lag, 50)) if lag else float('nan'),
                      lag99=float(np.percentile(lag, 99)) if lag else float('nan'),
                      elapsed=elapsed)
    return out


def show(v: str, r: dict) -> str:
    return (f'{v:12s} published {r["published"]} logged {r["logged"]} missing {r["missing"]}'
            f' | CPU {r["cpu_pct"]:.1f}% of a core, {r["us_per_msg"]:.0f} us/msg'
            f' | RSS {r["rss0"]:.0f} -> {r["rss1"]:.0f} MiB'
            f' | capture ms p50 {r["p50"]:.1f} p99 {r["p99"]:.1f} max {r["max"]:.1f}'
            f' (n={r["n"]}, refused {len(r["refused"])}'
            + (f': {sorted(set(r["refused"]))[:3]}' if r['refused'] else '') + ')'
            f' | lag ms p50 {r["lag50"]:.2f} p99 {r["lag99"]:.1f}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=120.0)
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--baseline', default='main', help='git ref of the baseline recorder')
    ap.add_argument('--variants', default='base,ours',
                    help='comma-separated: base, ours, ours-single')
    ap.add_argument('--publish', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--subscribers', type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publish:
        publish(args.seconds, args.rate, args.subscribers)
        return 0
    args.variants = [v.strip() for v in args.variants.split(',') if v.strip()]
    tmp = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    trees = {v: REPO for v in args.variants}
    if 'base' in args.variants:
        trees['base'] = export_baseline(args.baseline, tmp / 'baseline')
    print(f'{args.rounds} rounds of {args.seconds:g} s at {args.rate:g} Hz x 6 joints; '
          f'baseline = {args.baseline}; load before: {os.getloadavg()[0]:.2f}', flush=True)
    rounds = []
    for k in range(args.rounds):
        res = one_round(args, trees, tmp / f'round{k}')
        rounds.append(res)
        print(f'-- round {k + 1} (load {os.getloadavg()[0]:.2f})', flush=True)
        for v, r in res.items():
            print('  ' + show(v, r), flush=True)
    print('-- medians over rounds')
    for v in args.variants:
        med = {key: float(np.median([r[v][key] for r in rounds]))
               for key in ('published', 'logged', 'missing', 'rss0', 'rss1', 'cpu_s',
                           'cpu_pct', 'us_per_msg', 'p50', 'p99', 'max', 'n', 'lag50',
                           'lag99')}
        med['refused'] = [m for r in rounds for m in r[v]['refused']]
        print('  ' + show(v, {**med, 'published': int(med['published']),
                              'logged': int(med['logged']), 'missing': int(med['missing']),
                              'n': int(med['n'])}))
    print(f'logs in {tmp}')
    return 0 if all(r[v]['missing'] == 0 for r in rounds for v in r) else 1


if __name__ == '__main__':
    raise SystemExit(main())
