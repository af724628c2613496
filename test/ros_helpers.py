"""
Shared helpers for cross-process ROS 2 tests: isolated env, node processes, a client.

Every test process gets its own ROS_DOMAIN_ID (10 + pid % 90), discovery on localhost
only, and ROS logs in a temporary folder. Synchronisation is by spinning an executor
until a future or a predicate is done, with timeouts (discovery can take 2-3 s), never
by a fixed sleep: ``spin_until`` (a ROS condition), ``wait_until`` / ``log_says`` (a file,
a node's log), ``delivered`` (so many seconds of a feeder's stream received here),
``wait_stale`` (a recorder's status saying its arm data is stale). ``spin_for`` is for a
check that nothing happens for a while, and for the pause of a poll.

    env = ros_env(tmp_path)
    proc = start_node('rvcal_ros.nodes.recorder', {'model_file': MODEL}, tmp_path, env)
    with RosClient() as c:
        assert c.wait_for_service('/rvcal/capture')
        r = c.call_trigger('/rvcal/capture')
    assert stop(proc) == 0
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
MODEL = str(REPO / 'config' / 'rv3aj_paper.yaml')
# children of a test process (and helpers they run) inherit its domain
DOMAIN_ID = int(os.environ.get('RVCAL_TEST_DOMAIN_ID', 10 + os.getpid() % 90))
if str(REPO) not in sys.path:          # usable from bench/ scripts too
    sys.path.insert(0, str(REPO))

# the client in this process must use the same discovery settings as its children
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', str(VENV))


def ros_env(tmp: str | Path, **extra: str) -> dict:
    """Environment for a child node process (starts from os.environ: see the notes)."""
    log_dir = Path(tmp) / 'ros_log'
    log_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), RVCAL_TEST_DOMAIN_ID=str(DOMAIN_ID),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir), AMENT_PREFIX_PATH=str(VENV),
               PYTHONPATH=os.pathsep.join(
                   [str(REPO)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]),
               PYTHONUNBUFFERED='1', PYTHONWARNINGS='ignore::DeprecationWarning')
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.update(extra)
    return env


def _param(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def node_command(module: str, params: dict | None = None, ros_args: list | tuple = ()) -> list:
    cmd = [sys.executable, '-m', module, '--ros-args']
    for name, value in (params or {}).items():
        cmd += ['-p', f'{name}:={_param(value)}']
    return cmd + list(ros_args)


def start_node(module: str, params: dict | None, tmp: str | Path, env: dict | None = None,
               ros_args: list | tuple = (), name: str | None = None) -> subprocess.Popen:
    """Start ``python -m module --ros-args -p ...``; its output goes to tmp/<name>.log."""
    tmp = Path(tmp)
    name = name or module.rsplit('.', 1)[-1]
    log = open(tmp / f'{name}.log', 'ab')
    proc = subprocess.Popen(node_command(module, params, ros_args), cwd=str(REPO),
                            env=env if env is not None else ros_env(tmp),
                            stdout=log, stderr=subprocess.STDOUT)
    proc.log_path = tmp / f'{name}.log'
    log.close()
    return proc


def node_log(proc: subprocess.Popen) -> str:
    try:
        return Path(proc.log_path).read_text(errors='replace')
    except (AttributeError, OSError):
        return ''


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
    """Signal a node process and wait for it; returns its exit code (kills on timeout)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            raise AssertionError(f'{proc.args[2]} did not exit {timeout} s after signal {sig}'
                                 f'\n{node_log(proc)[-3000:]}')
    return proc.returncode


def wait_until(predicate: Callable[[], bool], timeout: float = 10.0,
               period: float = 0.05) -> bool:
    """Poll a condition without ROS (a file written, a log line, a process gone) until true."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(period)
    return True


def log_says(proc: subprocess.Popen, text: str, timeout: float = 20.0) -> bool:
    """Wait until a node's log holds ``text`` (its output reaches the file when written)."""
    return wait_until(lambda: text in node_log(proc), timeout)


def spin_until(executor, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        executor.spin_once(timeout_sec=min(left, 0.05))
    return True


def call_trigger(node, executor, name: str, timeout: float = 10.0, clients: dict | None = None):
    """Call a std_srvs/Trigger service; returns the response (AssertionError on timeout)."""
    from std_srvs.srv import Trigger
    client = (clients or {}).get(name) or node.create_client(Trigger, name)
    if clients is not None:
        clients[name] = client
    assert spin_until(executor, client.service_is_ready, timeout), f'no service {name}'
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout), f'{name}: no reply in {timeout} s'
    return future.result()


class RosClient:
    """A test-side rclpy Context + node + SingleThreadedExecutor in the test domain."""

    def __init__(self, name: str = 'test_client'):
        self.name = f'{name}_{os.getpid()}'

    def __enter__(self) -> 'RosClient':
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.node = Node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict = {}
        self.echoes: dict = {}          # topic -> messages received, for ``delivered``
        return self

    def __exit__(self, *exc) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    # -- helpers
    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        return spin_until(self.executor, predicate, timeout)

    def spin_for(self, seconds: float) -> None:
        """Keep callbacks flowing for a while (nothing-happens checks, polls; not waits)."""
        spin_until(self.executor, lambda: False, seconds)

    def wait_for_service(self, name: str, srv_type=None, timeout: float = 15.0) -> bool:
        from std_srvs.srv import Trigger
        from rclpy.qos import QoSProfile
        client = self._clients.get(name) or self.node.create_client(
            srv_type or Trigger, name, qos_profile=QoSProfile(depth=1000))  # bursts
        self._clients[name] = client
        return self.spin_until(client.service_is_ready, timeout)

    def call_trigger(self, name: str, timeout: float = 10.0):
        return call_trigger(self.node, self.executor, name, timeout, self._clients)

    def call_async(self, name: str, n: int | None = None, request=None):
        """
        Send a call (n: so many, all before any reply) to service ``name``; its future(s).

        The service must be ready (``wait_for_service``); the request defaults to a
        Trigger's. The caller spins (``spin_until(future.done)``) for the reply.
        """
        from std_srvs.srv import Trigger
        client = self._clients.get(name)
        assert client is not None and client.service_is_ready(), \
            f'{name}: call wait_for_service first'
        futures = [client.call_async(request or Trigger.Request()) for _ in range(n or 1)]
        return futures[0] if n is None else futures

    def call_many(self, name: str, n: int, timeout: float = 30.0) -> list:
        """Send n concurrent Trigger calls (all sent before any reply); return their responses."""
        assert self.wait_for_service(name)
        futures = self.call_async(name, n)
        assert self.spin_until(lambda: all(f.done() for f in futures), timeout), \
            f'{name}: {sum(not f.done() for f in futures)} of {n} calls unanswered'
        return [f.result() for f in futures]

    def collect(self, msg_type, topic: str, qos, raw: bool = False) -> list:
        """Subscribe; every message received is appended to the returned list."""
        got: list = []
        self.node.create_subscription(msg_type, topic, got.append, qos, raw=raw)
        return got

    def publisher(self, msg_type, topic: str, qos):
        return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscriber(self, publisher, timeout: float = 15.0) -> bool:
        return self.spin_until(lambda: publisher.get_subscription_count() > 0, timeout)


def delivered(c: 'RosClient', feeder, seconds: float, timeout: float = 30.0) -> None:
    """
    Wait until ``seconds`` of a feeder's stream (at its rate) have come back to this process.

    What a sleep of ``seconds`` stood in for: the stream went on that long, counted by a
    subscriber of the feeder's topic here, however long a loaded machine takes for it.
    """
    import numpy as np
    from sensor_msgs.msg import JointState

    from rvcal_ros.nodes.common import QOS_STREAM
    topic = feeder.pub.topic_name
    echo = c.echoes
    if topic not in echo:
        got: list = []
        sub = c.node.create_subscription(JointState, topic, got.append, QOS_STREAM,
                                         raw=True)
        echo[topic] = got
        assert c.spin_until(lambda: sub.get_publisher_count() > 0, 15.0), f'no {topic}'
    got = echo[topic]
    n = len(got) + int(np.ceil(seconds * feeder.rate))
    assert c.spin_until(lambda: len(got) >= n, timeout + seconds), \
        f'{topic}: {n - len(got)} of {int(np.ceil(seconds * feeder.rate))} samples missing'


def wait_stale(c: 'RosClient', values, stale_s: float = 0.5, timeout: float = 10.0) -> bool:
    """
    Wait for a status, newer than the call, saying the arm data is older than stale_s.

    ``values()``: the key/values of the recorder's statuses received so far, in order.
    """
    n0 = len(values())

    def stale() -> bool:
        return any(v.get('arm_data_age_s', 'none') != 'none' and
                   float(v['arm_data_age_s']) > stale_s for v in values()[n0:])
    return c.spin_until(stale, timeout)


class JointFeeder:
    """
    Publishes JointState (raw CDR) from a thread at ``rate_hz``; change it live.

    ``q_deg`` (dict name -> deg, or a callable t -> dict), ``noise_deg`` per sample,
    ``names`` (defaults to q's keys), ``nan`` (names whose value is NaN). ``stop()``/
    ``start()`` pause and resume the stream; ``published`` counts messages.
    """

    CATCH_UP_S = 2.0            # the longest stall of this thread made up for

    def __init__(self, client: RosClient, q_deg, rate_hz: float = 200.0,
                 noise_deg: float = 0.0, topic: str = '/joint_states', seed: int = 0):
        import threading

        import numpy as np
        from sensor_msgs.msg import JointState

        from rvcal_ros.nodes.common import QOS_STREAM
        self.pub = client.publisher(JointState, topic, QOS_STREAM)
        self.q_deg, self.rate, self.noise = q_deg, rate_hz, noise_deg
        self.names: list | None = None
        self.nan: set = set()
        self.rng = np.random.default_rng(seed)
        self.published = 0
        self._np = np
        self._run = threading.Event()
        self._quit = threading.Event()
        self._resume = False
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def start(self) -> None:
        self._run.set()

    def stop(self) -> None:
        self._run.clear()
        self._resume = True

    def close(self) -> None:
        self._quit.set()
        self._run.set()
        self._thread.join(2.0)

    def _loop(self) -> None:
        # The samples are stamped on a fixed grid of 1/rate, as a driver's encoder reads
        # are: when this thread stalls (a loaded machine), it catches up by publishing the
        # samples it owes with their own stamps (up to CATCH_UP_S), so that a stall of the
        # test process is not a gap in the stamps the recorder would rightly refuse.
        # stop() pauses the stream for real: no samples are owed for a pause.
        from rvcal_ros.bag.cdr import encode_joint_state
        np = self._np
        wall0 = time.time_ns()
        next_ns = None
        while True:
            self._run.wait()
            if self._quit.is_set():
                return
            now_ns = time.time_ns()
            period_ns = int(1e9 / self.rate)
            if next_ns is None or self._resume or now_ns - next_ns > self.CATCH_UP_S * 1e9:
                next_ns, self._resume = now_ns, False
            while next_ns <= now_ns:
                t = (next_ns - wall0) / 1e9
                q = self.q_deg(t) if callable(self.q_deg) else self.q_deg
                names = list(self.names if self.names is not None else q)
                vals = np.array([np.nan if n in self.nan else q.get(n, 0.0) for n in names])
                vals = np.radians(vals + self.rng.normal(0, self.noise, len(vals))
                                  if self.noise else vals)
                try:
                    self.pub.publish(encode_joint_state(next_ns, names, vals))
                except Exception:  # noqa: BLE001 - the client context closed under us
                    return
                self.published += 1
                next_ns += period_ns
            self._quit.wait(max(next_ns - time.time_ns(), 0) / 1e9)


# ============================================================================ live vs offline
def calibrate_offline(session, model_file, tmp, target_accuracy: float = 0.1,
                      name: str = 'offline') -> tuple[int, str, dict | None]:
    """
    Run ``rvcal calibrate`` on a session log as a user would after the live session.

    ``--allow-missing-setups``: what the live calibrator does (a setup still to be
    captured is left out). Returns (exit code, stderr, the result file's content or None).
    """
    import yaml
    tmp = Path(tmp)
    out = tmp / f'{name}_{time.monotonic_ns()}.yaml'
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', 'calibrate', str(session), '--model',
           str(model_file), '--out', str(out), '--allow-missing-setups',
           '--target-accuracy', repr(float(target_accuracy))]
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(tmp), capture_output=True, text=True,
                       timeout=300)
    data = yaml.safe_load(out.read_text()) if p.returncode == 0 and out.exists() else None
    return p.returncode, p.stderr, data


def result_of_reply(message: str) -> dict:
    """Return the result file a successful calibrate reply names."""
    import re

    import yaml
    m = re.search(r'; result (\S+\.yaml)', message)
    assert m, f'the reply names no result file: {message}'
    return yaml.safe_load(Path(m.group(1)).read_text())


def assert_offline_agrees(reply, session, model_file, tmp, target_accuracy: float = 0.1,
                          session_id: str | None = None) -> None:
    """
    Check that ``rvcal calibrate`` on the session's log answers as the live calibrator did.

    A live success: the same poses used, rejected and skipped (index and kind), the same
    parameters (nominal, calibrated, std, status, to the result file's precision), rank,
    held set and predicted accuracy. A live refusal: an offline refusal (exit 2) with the
    same reason (session names aside: the live one names the session id, the offline
    one the log's path).
    """
    rc, err, off = calibrate_offline(session, model_file, tmp, target_accuracy)
    if reply.success:
        assert rc == 0, f'live: {reply.message}\noffline (exit {rc}): {err}'
        live = result_of_reply(reply.message)
        for key in ('total', 'used', 'rejected'):
            assert live['poses'][key] == off['poses'][key], (key, live['poses'], off['poses'])
        kinds = [[(s['index'], s['reason'].split()[0]) for s in d['poses'].get('skipped', [])]
                 for d in (live, off)]
        assert kinds[0] == kinds[1], kinds
        assert live['parameters'] == off['parameters']
        for key in ('rank', 'held', 'free'):
            assert live['identifiability'][key] == off['identifiability'][key], key
        assert live['accuracy']['distance_rms_mm'] == off['accuracy']['distance_rms_mm']
        assert live['residuals_mm'] == off['residuals_mm']
        # one source of advice: the verdict (and what would help) in the same words
        assert live.get('verdict') == off.get('verdict'), (live.get('verdict'),
                                                           off.get('verdict'))
        return
    assert rc == 2, f'live refused: {reply.message}\noffline (exit {rc}): {err}'
    line = [ln for ln in err.splitlines() if ': error: ' in ln][-1].split(': error: ', 1)[1]
    want = reply.message
    if session_id:
        line = line.replace(str(session), session_id)
    assert want.split(' (')[0] in line, f'live: {want}\noffline: {line}'
