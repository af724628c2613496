"""
``rvcal demo``: the live pipeline end to end, with a simulated arm.

More in docs/modules.md, ``rvcal_ros/cli/demo.py``.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..bag.cdr import decode_joint_state_names
from ..errors import UsageError
from ..measurement import TYPES
from ..model import DEFAULT_INSTRUMENT
from ..yamlfile import dump_yaml, load_yaml

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODEL = 'config/rv3aj_paper.yaml'
ROBOTS = {'paper': DEFAULT_MODEL, 'ur5e': 'config/ur5e.yaml'}
CELLS_MODEL = 'config/rv3aj_paper_cells.yaml'   # the paper robot, 25 deg cups, 3 placements
SETUP_POSES = 30                                # poses per placement with --setups
RATE_HZ = 100.0             # sim arm JointState rate
HOLD_S = 1.0                # sim arm hold length
SPEED_DEG_S = 90.0          # sim arm joint speed
SPEED_DEG_S_URDF = 360.0    # a UR-class arm's joints turn +-360 deg: quicker moves
STILL_WINDOW_S = 0.5        # recorder still window
CAPTURE_TRIES = 4
HOLD_TIMEOUT_S = 30.0
SAME_TOLERANCE = 1e-5       # live vs offline, file units (the result file keeps 6 digits)
GUIDANCE_EVERY = 10         # print the calibrator's live guidance every N poses
VERIFY_POSES = 5            # --measure: captures made with role verify at the end
INSTRUMENT_SIGMA_MM = 0.05  # --measure: the simulated instrument's noise (and sigma_*)


class DemoFailure(RuntimeError):
    """The pipeline did not do what it should (exit 1)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'demo', help='simulated arm + recorder + calibrator, end to end',
        description='Start a simulated arm, the recorder and the calibrator as separate '
                    'ROS 2 processes, capture a pose at each hold through /rvcal/capture, '
                    'calibrate through /rvcal/calibrate and compare with the truth.')
    p.add_argument('--model', default=None,
                   help=f'model YAML (default: {DEFAULT_MODEL}, or the --robot one)')
    p.add_argument('--robot', choices=sorted(ROBOTS), default='paper',
                   help='example robot: paper (the paper\'s 5-axis arm, default) or ur5e '
                        '(a URDF arm: the demo ends by writing its calibrated URDF and '
                        'checking it with a URDF library\'s forward kinematics)')
    p.add_argument('--poses', type=int, default=None,
                   help='poses to capture (default: 50; with --setups, per placement: 30)')
    p.add_argument('--setups', type=int, default=0, metavar='N',
                   help=f'N placements of the pivot in one session (default model with 3: '
                        f'{CELLS_MODEL}): the recorder\'s setup parameter is changed '
                        f'between them; ends with the predicted accuracy of one placement '
                        f'against all N, and the realised one against the simulated truth')
    p.add_argument('--measure', choices=tuple(TYPES), default=DEFAULT_INSTRUMENT,
                   help='the instrument: ' + '; '.join(
                       f'{t.name}: {t.summary}' for t in TYPES.values())
                   + f'; with one that measures the demo ends with {VERIFY_POSES} verify '
                   'captures (role verify)')
    p.add_argument('--no-verify-pivot', dest='verify_pivot', action='store_false',
                   help='one ball-bar placement: end without the live verify at the pivot '
                        'the calibrator proposes (registered there, then judged)')
    p.add_argument('--out', default='demo_out', help='output folder (default: %(default)s)')
    p.add_argument('--seed', type=int, default=1, help='seed of the true robot and path')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID (default: one derived from the process id)')
    p.set_defaults(func=run_demo)


# ===================================================================== processes
def _env(out: Path, domain_id: int) -> dict:
    env = dict(os.environ)
    path = [str(PACKAGE_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(out / 'ros_log'), PYTHONPATH=os.pathsep.join(path),
               PYTHONUNBUFFERED='1', PYTHONWARNINGS='ignore::DeprecationWarning')
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def _start(node: str, params: dict, out: Path, env: dict) -> subprocess.Popen:
    cmd = [sys.executable, '-m', f'rvcal_ros.nodes.{node}', '--ros-args']
    for k, v in params.items():
        cmd += ['-p', f'{k}:={v}']
    log = open(out / 'logs' / f'{node}.log', 'wb')
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    proc.node_name = node
    proc.log_path = out / 'logs' / f'{node}.log'
    return proc


def _stop(procs: list) -> list[str]:
    """SIGTERM every process (they finalise their files), then wait; problems found."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    problems = []
    for p in procs:
        try:
            rc = p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
            problems.append(f'{p.node_name} did not stop on SIGTERM (killed)')
            continue
        if rc != 0:
            problems.append(f'{p.node_name} exited with {rc}: {_tail(p)}')
    return problems


def _tail(proc, n: int = 3) -> str:
    try:
        lines = Path(proc.log_path).read_text(errors='replace').strip().splitlines()
    except OSError:
        return ''
    return ' | '.join(lines[-n:])


# ===================================================================== client
class _Client:
    """The demo's own rclpy node: hold/joint-state counters, service calls, results."""

    def __init__(self, domain_id: int, procs: list):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Int32, String
        from std_srvs.srv import Trigger

        from ..nodes.calibrator import STATUS_NAME
        from ..nodes.common import QOS_RESULT, QOS_STATUS, QOS_STREAM
        self.status_name = STATUS_NAME
        self.procs = procs
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(f'rvcal_demo_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.samples = 0
        self.captured = 0                       # captures the recorder acknowledged
        self.stamp = 0.0                        # stamp of the newest joint state (s)
        self.hold = (-1, 0.0)                   # (hold index, wall time it was seen)
        self.result: str | None = None
        self.status = None
        latched1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
        n = self.node
        n.create_subscription(JointState, '/joint_states', self._on_sample, QOS_STREAM,
                              raw=True)
        n.create_subscription(Int32, '/rvcal/hold_index', self._on_hold, latched1)
        self.hold_setup = None
        n.create_subscription(String, '/rvcal/hold_setup', self._on_hold_setup, latched1)
        n.create_subscription(String, '/rvcal/calibration', self._on_result, QOS_RESULT)
        n.create_subscription(DiagnosticArray, '/rvcal/status', self._on_status, QOS_STATUS)
        self.capture = n.create_client(Trigger, '/rvcal/capture')
        self.calibrate = n.create_client(Trigger, '/rvcal/calibrate')
        self.Trigger = Trigger

    def _on_sample(self, raw: bytes) -> None:
        self.samples += 1
        self.stamp = decode_joint_state_names(raw)[0] * 1e-9

    def _on_hold(self, msg) -> None:
        self.hold = (int(msg.data), time.time())

    def _on_hold_setup(self, msg) -> None:
        self.hold_setup = msg.data

    def set_recorder_setup(self, name: str, parameter: str = 'setup') -> None:
        """Move the recorder to another placement: its ``setup`` parameter, at run time."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        client = getattr(self, '_set_params', None) or self.node.create_client(
            SetParameters, '/rvcal/recorder/set_parameters')
        self._set_params = client
        self.spin_until(client.service_is_ready, 20.0, 'the recorder\'s parameters')
        req = SetParameters.Request(parameters=[Parameter(name=parameter, value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=name))])
        future = client.call_async(req)
        self.spin_until(future.done, 10.0, f'the recorder to take the new {parameter}')
        res = future.result().results[0]
        if not res.successful:
            raise DemoFailure(f'the recorder refused {parameter} {name!r}: {res.reason}')

    def _on_result(self, msg) -> None:
        self.result = msg.data

    def _on_status(self, msg) -> None:
        # recorder and calibrator both report on status: keep the calibrator's
        for st in msg.status:
            if st.name == self.status_name:
                self.status = st

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            for p in self.procs:
                if p.poll() is not None:
                    raise DemoFailure(f'{p.node_name} exited with {p.returncode}: '
                                      f'{_tail(p)}')
            left = deadline - time.monotonic()
            if left <= 0:
                raise DemoFailure(f'timed out after {timeout:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def wait_for_calibrator(self, timeout: float = 10.0) -> None:
        """
        Wait until the calibrator's status counts every capture acknowledged so far.

        A capture's pose and event reach the calibrator on their own topics, after the
        recorder's reply: a calibrate call made at once could miss the last capture (or
        its role, and fit a verify capture).
        """
        n = self.captured
        self.spin_until(lambda: _status_poses(self.status) >= n, timeout,
                        f'the calibrator status with {n} poses')

    def call(self, client, name: str, timeout: float):
        self.spin_until(client.service_is_ready, 20.0, f'service {name}')
        future = client.call_async(self.Trigger.Request())
        self.spin_until(future.done, timeout, f'a reply from {name}')
        return future.result()


# ===================================================================== the demo
def instrument_variant(model, kind: str):
    """
    Return ``model`` measured by an instrument of type ``kind`` instead of a bar.

    The robot (joints, tool) as it is, its free robot parameters kept, the type's default
    topic; a type with a sensor frame (``point``, ``pose``): no pivot or bar, the frame
    estimated (``frame: auto``); with stations (``distance``): the pivot as the one
    station (free as before), an absolute reading (length0 0, held). For the
    paper's robot these are config/rv3aj_paper_point.yaml and rv3aj_paper_distance.yaml.
    """
    from ..model.robot import model_from_dict
    d = model.to_dict()
    own = ('joint', 'tool')
    robot = [n for n in model.free if model.layout.param(n).group in own]
    d['uncertainty'] = {k: v for k, v in (d.get('uncertainty') or {}).items()
                        if k in model.layout and model.layout.param(k).group in own}
    for key in ('bar_length', 'bars', 'setups', 'cups'):
        d.pop(key, None)
    t = TYPES[kind]
    d['measurement'] = {'type': kind, 'sigma_mm': INSTRUMENT_SIGMA_MM,
                        'topic': t.default_topic}
    d['measurement'].update({key: INSTRUMENT_SIGMA_MM for _, key, _ in t.import_options
                             if key.startswith('sigma_')})
    if t.keys.slots == 'frame':
        d.pop('pivot', None)
        d['measurement']['frame'] = 'auto'
        station = []
        # the estimated frame's rotation takes up a rotation about the first axis (the
        # base z): its offset stays nominal, so the set is identifiable as it stands
        robot = [n for n in robot if n != f'{model.joint_names[0]}.theta_offset']
    else:
        station = [n for n in model.free if n.startswith('pivot.')]
    d['free'] = 'auto' if model.free_auto else robot + station
    return model_from_dict(d, f'{model.name}_{kind}')


def _capture_holds(c: _Client, n_poses: int, model=None, per_setup: int = 0,
                   first: int = 0, used: int = -1) -> int:
    """
    Capture ``n_poses`` holds.

    With a model of several setups ``n_poses`` per setup, the sim arm playing
    ``per_setup`` holds of each in turn: the recorder's setup parameter follows the arm's
    placement. ``used``: a hold already captured (skipped); returns the last one captured.
    ``first``: poses captured before (for the numbering).
    """
    settle = STILL_WINDOW_S * 1.2 + 0.05        # s of joint states after the hold began
    names = model.setup_names if model is not None and model.n_setups > 1 else []
    counts = dict.fromkeys(names, 0)
    current = names[0] if names else None
    total = n_poses * max(len(names), 1)
    k = 0
    while k < total:
        c.spin_until(lambda: c.hold[0] >= 0 and c.hold[0] != used, HOLD_TIMEOUT_S,
                     f'hold {k + 1} of the simulated arm')
        hold, start = c.hold
        used = hold
        if names:
            setup = names[(hold // per_setup) % len(names)]   # the arm plays them in turn
            if counts[setup] >= n_poses:
                continue
            if setup != current:
                p = model.pivot_of(model.setup_index(setup))
                print(f'placement {setup}: the pivot moved to ({p[0]:.0f}, {p[1]:.0f}, '
                      f'{p[2]:.0f}) mm; the recorder\'s setup parameter := {setup}',
                      flush=True)
                c.set_recorder_setup(setup)
                current = setup
        c.spin_until(lambda: c.stamp >= start + settle or c.hold[0] != hold,
                     HOLD_TIMEOUT_S, 'joint states during the hold')
        for attempt in range(CAPTURE_TRIES):
            if c.hold[0] != hold:
                break
            r = c.call(c.capture, '/rvcal/capture', 15.0)
            if r.success:
                k += 1
                c.captured += 1
                if names:
                    counts[current] += 1
                print(capture_line(r.message, first + k, first + total), flush=True)
                if k % GUIDANCE_EVERY == 0:
                    c.wait_for_calibrator()
                    print(_guidance(c.status), flush=True)
                break
            print(f'  capture refused ({r.message}); retrying', flush=True)
            more = c.samples + int(0.1 * RATE_HZ)
            c.spin_until(lambda: c.samples >= more or c.hold[0] != hold, 5.0, 'samples')
        else:
            print(f'  hold {hold} skipped', flush=True)
    return used


def capture_line(message: str, n: int, total: int) -> str:
    """
    Return the demo's line for a capture: numbered from 1 for a person, all through.

    The recorder's reply numbers poses from 0 ("pose 0 captured: ...", the pose list's
    index, as the result file does); the line says "pose 1/50 captured: ...", and any
    other pose it names ("same as pose 3") is numbered from 1 too.
    """
    rest = re.sub(r'^pose \d+ captured', '', message)
    rest = re.sub(r'\bpose (\d+)\b', lambda m: f'pose {int(m.group(1)) + 1}', rest)
    return f'pose {n}/{total} captured{rest}'


def _status_poses(status) -> int:
    """Return the captures the calibrator's status counts: all of the session's (verify too)."""
    if status is None:
        return -1
    kv = {v.key: v.value for v in status.values}
    return int(kv.get('session_size') or kv.get('poses') or -1)


def _guidance(status) -> str:
    """Return the calibrator's live picture in two lines: verdict, worst std, next target."""
    kv = {v.key: v.value for v in status.values}
    stds = {k[4:]: v for k, v in kv.items() if k.startswith('std.') and v[:1].isdigit()}
    worst = max(stds.items(), key=lambda kv_: float(kv_[1].split()[0])) if stds else None
    line = f'  calibrator: {status.message}'
    if worst:
        line += f'; largest predicted std {worst[0]} {worst[1]}'
    key = next((k for k in ('next_target_deg', 'next_target_mm', 'next_target') if k in kv),
               None)
    if key is not None:
        unit = {'next_target_deg': ' (deg)', 'next_target_mm': ' (mm)'}.get(key, '')
        line += f'\n  calibrator: next target{unit} {kv[key]}'
    return line


def _offline_check(session: Path, model, result: dict) -> float:
    """
    Return what ``rvcal calibrate SESSION`` gives, against the live result (file units).

    The session read and calibrated as ``rvcal calibrate`` does (:mod:`rvcal_ros.pipeline`:
    the captured poses, their measurements, the verify captures kept out).
    """
    from ..output.result import result_to_dict
    from ..pipeline import CalibrationOptions, calibrate_session, load_sessions
    poses, model = load_sessions([session], model)
    report = calibrate_session(poses, model, CalibrationOptions(advice=False))
    offline = result_to_dict(report.fit, accuracy=False)['parameters']   # same rounding
    return max(abs(offline[n]['calibrated'] - e['calibrated'])
               for n, e in result['parameters'].items())


def _find_model(path: Path) -> Path:
    """
    Find a model path: as given, else relative to this checkout, else installed.

    Installed: in the installed package's share folder (a colcon install:
    share/rvcal_ros/config/...).
    """
    if path.exists() or path.is_absolute():
        return path
    if (PACKAGE_ROOT / path).exists():
        return PACKAGE_ROOT / path
    try:
        from ament_index_python.packages import get_package_share_directory
        shared = Path(get_package_share_directory('rvcal_ros')) / path
    except (ImportError, LookupError, OSError, ValueError):
        return path
    return shared if shared.exists() else path


def cmd_demo(args) -> int:
    from ..model import load_model
    from ..output.result import format_result
    setups = getattr(args, 'setups', 0) or 0
    poses = args.poses if args.poses is not None else (SETUP_POSES if setups else 50)
    if poses < 1:
        raise UsageError(f'--poses must be at least 1, got {poses}')
    default = CELLS_MODEL if setups else ROBOTS[getattr(args, 'robot', 'paper')]
    model_path = _find_model(Path(args.model or default))
    model = load_model(model_path)
    measure = getattr(args, 'measure', DEFAULT_INSTRUMENT) or DEFAULT_INSTRUMENT
    measures = bool(TYPES[measure].value_names)
    if measures:
        if setups or model.n_setups > 1:
            raise UsageError(f'--measure {measure} takes a model of one placement (not '
                             '--setups)')
        model_path = Path(args.out).resolve() / f'model_{measure}.yaml'
        model_path.parent.mkdir(parents=True, exist_ok=True)
        model = instrument_variant(model, measure)
        model_path.write_text(model.to_yaml(), encoding='utf-8')
        model = load_model(model_path)
    if setups and model.n_setups != setups:
        raise UsageError(f'--setups {setups}: model {model.name} has {model.n_setups} '
                         f'setup{"s" if model.n_setups != 1 else ""} (the shipped example '
                         f'{CELLS_MODEL} has 3; give --model with {setups})')
    if not setups and model.n_setups > 1:
        setups = model.n_setups
    domain = args.domain_id if args.domain_id is not None else 60 + os.getpid() % 40
    if not 0 <= domain <= 101:
        raise UsageError(f'--domain-id must be in 0..101, got {domain}')
    out = Path(args.out).resolve()
    for sub in ('logs', 'ros_log', 'sessions'):
        (out / sub).mkdir(parents=True, exist_ok=True)
    sessions = out / 'sessions'
    before = set(sessions.iterdir())
    truth_file = out / 'truth.yaml'
    truth_file.unlink(missing_ok=True)
    env = _env(out, domain)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                      ROS_LOG_DIR=env['ROS_LOG_DIR'])
    t0 = time.monotonic()
    mp = str(model_path.resolve())
    print(f'demo: {model.name}, {poses} poses'
          + (f' at each of {setups} placements' if setups else '')
          + f', domain {domain}, output {out}', flush=True)
    verify = VERIFY_POSES if measures else 0
    per_setup = poses + verify + max(3, poses // 10)
    rec = {'setup': model.setup_names[0]} if setups else {}
    procs = [
        _start('sim_arm', {'model_file': mp, 'rate_hz': RATE_HZ, 'seed': args.seed,
                           'n_poses': per_setup,
                           'hold_s': HOLD_S, 'speed_deg_s': SPEED_DEG_S_URDF
                           if model.convention == 'urdf' else SPEED_DEG_S,
                           'truth_out': str(truth_file)}, out, env),
        _start('recorder', {'model_file': mp, 'log_dir': str(sessions),
                            'still_window_s': STILL_WINDOW_S, **rec}, out, env),
        _start('calibrator', {'model_file': mp, 'log_dir': str(out)}, out, env),
    ]
    client = None
    try:
        client = _Client(domain, procs)
        last = _capture_holds(client, poses, model, per_setup)
        if verify:
            print(f'the recorder\'s role := verify: {verify} captures the calibration keeps '
                  'out of its fit and reports', flush=True)
            client.set_recorder_setup('verify', 'role')
            _capture_holds(client, verify, model, per_setup, first=poses, used=last)
        client.wait_for_calibrator(30.0)
        r = client.call(client.calibrate, '/rvcal/calibrate', 120.0)
        if not r.success:
            raise DemoFailure(f'/rvcal/calibrate refused: {r.message}')
        client.spin_until(lambda: client.result is not None, 10.0, '/rvcal/calibration')
        client.spin_until(lambda: client.status is not None, 5.0, '/rvcal/status')
        status, text = client.status, client.result
        if not measures and not setups and getattr(args, 'verify_pivot', True):
            moved = _verify_at_new_pivot(client, procs, model, out, env, args, truth_file)
            if moved is not None:
                r, status, text = moved
    finally:
        if client is not None:
            client.close()
        problems = _stop(procs)
    result = load_yaml(text)
    truth = load_model(truth_file) if truth_file.exists() else None
    print(f'\ncalibrator: {r.message}')
    print(f'status: {status.message}')
    # a urdf truth errs in every origin, held ones too: judge it by distances, not by
    # parameter (see _urdf_check)
    print('\n' + format_result(result, truth if model.convention != 'urdf' else None)
          + '\n')
    new = sorted(p for p in set(sessions.iterdir()) - before if p.is_dir())
    if not new:
        raise DemoFailure(f'the recorder wrote no session folder into {sessions}')
    session = new[-1]
    print(f'session log: {session}')
    diff = _offline_check(session, model, result)
    print(f'offline calibration of the session log: max difference {diff:.2e} '
          f'from the live result')
    if measures:
        ver = result.get('verify') or {}
        print(f'verify captures: {ver.get("poses", 0)} poses, realised '
              f'{ver.get("rms_mm")} mm RMS, predicted {ver.get("predicted_rms_mm")} mm, '
              f'nominal robot {ver.get("nominal_rms_mm")} mm')
        if ver.get('poses') != verify:
            raise DemoFailure(f'the calibration reported {ver.get("poses")} verify poses, '
                              f'{verify} were captured')
    _verify_proposal(result)
    urdf_ok = True
    if model.convention == 'urdf':
        urdf_ok = _urdf_check(model, result, session, out, truth)
    if setups and truth is not None:
        _placements_check(model, session, truth)
    for p in problems:
        print(f'warning: {p}', file=sys.stderr)
    print(f'demo finished in {time.monotonic() - t0:.0f} s')
    if diff > SAME_TOLERANCE:
        print(f'rvcal demo: error: offline and live results differ by {diff:.3g}',
              file=sys.stderr)
        return 1
    return 1 if problems or not urdf_ok else 0


def _verify_at_new_pivot(c: _Client, procs: list, model, out: Path, env: dict, args,
                         truth_file: Path):     # noqa: CFQ002 (the demo's run state)
    """
    Verify a single ball-bar placement live at the pivot the calibrator's status proposes.

    One placement cannot see along its sphere: the calibrator's status then proposes a
    verify pivot (``verify_pivot_mm``, setup ``verify_setup``). The bar moves there (the
    sim arm restarted with the same seed: the same true robot, its pivot where proposed);
    with the recorder's role verify its setup names the new pivot, the first
    ``register_captures`` captures register the pivot alone, the next are judged; the
    calibrator's answer, result and status once more. None when nothing was proposed.
    """
    from ..poses.setups import default_register
    verdict = (load_yaml(c.result) or {}).get('verdict') or {}
    if not verdict.get('blind') or verdict.get('evidence') == 'verified' or (
            'pivot' not in model.to_dict()):
        return None

    def keys():
        return {v.key: v.value for v in c.status.values}
    c.spin_until(lambda: 'verify_pivot_mm' in keys(), 30.0,
                 'the calibrator status proposing a verify pivot')
    kv = keys()
    pivot = [float(x) for x in kv['verify_pivot_mm'].split()]
    name = kv.get('verify_setup') or 'verify'
    n_reg = default_register(model)
    n_judged = VERIFY_POSES * 4
    print(f'\nverify at a new pivot: the calibrator proposes ({pivot[0]:.0f}, '
          f'{pivot[1]:.0f}, {pivot[2]:.0f}) mm; the bar moves there (the sim arm restarted, '
          f'the same true robot); the recorder\'s role := verify, setup := {name}: '
          f'{n_reg} captures register the pivot, {n_judged} are judged', flush=True)
    problems = _stop([procs[0]])
    if problems:
        raise DemoFailure(problems[0])
    d = model.to_dict()
    d['pivot'] = dict(zip('xyz', pivot))
    moved = out / 'model_at_verify_pivot.yaml'
    moved.write_text(dump_yaml(d, sort_keys=False), encoding='utf-8')
    c.hold = (-1, 0.0)
    procs[0] = _start('sim_arm', {'model_file': str(moved), 'rate_hz': RATE_HZ,
                                  'seed': args.seed, 'n_poses': n_reg + n_judged + 4,
                                  'hold_s': HOLD_S, 'speed_deg_s': SPEED_DEG_S_URDF
                                  if model.convention == 'urdf' else SPEED_DEG_S,
                                  'truth_out': str(truth_file.with_name(
                                      'truth_at_verify_pivot.yaml'))}, out, env)
    c.set_recorder_setup('verify', 'role')
    c.set_recorder_setup(name)
    first = c.captured
    _capture_holds(c, n_reg + n_judged, first=first)
    c.wait_for_calibrator(30.0)
    c.result = None
    r = c.call(c.calibrate, '/rvcal/calibrate', 120.0)
    if not r.success:
        raise DemoFailure(f'/rvcal/calibrate refused: {r.message}')
    c.spin_until(lambda: c.result is not None, 10.0, '/rvcal/calibration')
    c.spin_until(lambda: any(v.key == 'verified' and v.value == 'true'
                             for v in c.status.values) or 'verify_pivot_mm' not in
                 {v.key for v in c.status.values}, 10.0, 'the status after the verify')
    return r, c.status, c.result


def _verify_proposal(result: dict) -> None:
    """
    Say where to verify a single ball-bar placement (what ``rvcal plan --verify`` proposes).

    Its verify captures at its own placement could refute its forecast, never prove it:
    the verdict stays "predicted to meet, not verified" until poses at another placement
    (re-registered to its pivot) or another instrument judge it.
    """
    verdict = result.get('verdict') or {}
    blind = verdict.get('blind')
    if not isinstance(blind, dict) or not blind.get('directions') or (
            verdict.get('evidence') == 'verified'):       # verified at a placement of its own
        return
    import numpy as np
    from ..output.result import result_models
    from ..planning.verify import verify_placement
    cal, _ = result_models(result)
    try:
        plan = verify_placement(cal, blind['directions'], VERIFY_POSES * 4,
                                np.random.default_rng(0))
    except ValueError as e:
        print(f'verify: {e}')
        return
    p = plan.pivot
    print(f'verify: one ball-bar placement cannot see along its sphere; verify captures at '
          f'the pivot ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) mm see {100 * plan.seen:.0f} % of '
          f'it (rvcal plan --model RESULT.yaml --verify --out POSES.yaml writes '
          f'{len(plan.q)} poses there)')


def _placements_check(model, session: Path, truth) -> None:
    """
    Check one placement against all of them.

    The predicted distance error (the calibrator's own prediction, over the ball
    positions of every placement) and the realised one against the simulated truth.
    """
    import numpy as np

    from ..bag import open_session
    from ..estimation.accuracy import predict_accuracy, realised_errors
    from ..estimation.calibrate import calibrate
    from ..errors import CalibrationError
    from ..poses.setups import recorded_setups, setup_indices, without_setups
    from ..poses.session import load_poses
    opened = open_session(session)
    poses = load_poses(opened, model)
    S = setup_indices(model, recorded_setups(opened, poses))
    q = poses.q
    first = model.setup_names[0]
    one = without_setups(model, model.setup_names[1:])
    rows = []
    for label, m, sel, setup in (
            (f'one placement ({first}, {int(np.sum(S == 0))} poses)', one, S == 0, None),
            (f'{model.n_setups} placements ({len(q)} poses)', model, np.ones(len(q), bool),
             S)):
        try:
            res = calibrate(m, q[sel], setup=setup)
        except CalibrationError as e:           # one placement may not see enough at all
            rows.append((label, None, str(e), None))
            continue
        acc = predict_accuracy(res, q_eval=q, rng=np.random.default_rng(0))
        real = realised_errors(res.calibrated, truth, q)
        rows.append((label, acc.distance_rms_mm, acc.method,
                     float(np.sqrt(np.mean(real ** 2)))))
    print(f'\ndistance error between the ball centres of all {len(q)} captured poses '
          f'(every placement), mm RMS:')
    print(f'  {"calibrated from":<34}{"predicted":>10}  {"(method)":<12}{"realised":>9}')
    for label, pred, how, real in rows:
        if pred is None:
            print(f'  {label:<34}  refused: {how}')
        else:
            print(f'  {label:<34}{pred:>10.3f}  {"(" + how + ")":<12}{real:>9.3f}')


URDF_TOLERANCE_MM = 1e-6


def _urdf_check(model, result: dict, session: Path, out: Path, truth=None) -> bool:
    """
    Write the calibrated URDF from the published result and check it.

    The ball frame's position computed by pytransform3d's URDF forward kinematics must
    equal the calibrated model's ball centre at every captured pose.
    """
    import numpy as np

    from ..model import model_from_dict
    from ..model.kinematics import forward
    from ..model.urdf import DEFAULT_BALL_FRAME, export_urdf, template_path
    from ..poses.session import load_poses
    calibrated = model_from_dict(result['model'], 'published result')
    tpath = template_path(calibrated)
    text = export_urdf(calibrated, tpath.read_bytes(), template_source=str(tpath))
    path = out / f'{model.name}_calibrated.urdf'
    path.write_text(text, encoding='utf-8')
    print(f'calibrated URDF: {path} (template {tpath}, ball frame {DEFAULT_BALL_FRAME})')
    try:
        from pytransform3d.urdf import UrdfTransformManager
    except ImportError:
        print('rvcal demo: error: the URDF check needs pytransform3d '
              '(pip install pytransform3d==3.17.0)', file=sys.stderr)
        return False
    q = load_poses(session, model).q
    tm = UrdfTransformManager(check=False)
    tm.load_urdf(text)
    E_urdf = []
    for row in q:
        for name, v in zip(model.joint_names, row):
            tm.set_joint(name, float(v))
        E_urdf.append(tm.get_transform(DEFAULT_BALL_FRAME, model.urdf['base'])[:3, 3] * 1000)
    E_urdf = np.array(E_urdf)
    if truth is not None:
        iu = np.triu_indices(len(q), 1)

        def dist(E):
            return np.linalg.norm(E[:, None] - E[None], axis=2)[iu]
        d_true = dist(forward(truth, q, False).E)
        rms = [float(np.sqrt(np.mean((dist(E) - d_true) ** 2)))
               for E in (forward(model, q, False).E, E_urdf)]
        print(f'ball-centre distances between the captured poses against the true arm: '
              f'nominal URDF {rms[0]:.3f} mm RMS, calibrated URDF {rms[1]:.4f} mm RMS')
    diff = float(np.max(np.abs(E_urdf - forward(calibrated, q, False).E)))
    print(f'URDF check: ball frame by pytransform3d vs the calibrated model at the '
          f'{len(q)} captured poses: max difference {diff:.2e} mm')
    if not diff < URDF_TOLERANCE_MM:
        print(f'rvcal demo: error: the calibrated URDF differs from the calibrated model by '
              f'{diff:.3g} mm', file=sys.stderr)
        return False
    return True


def run_demo(args) -> int:
    """cmd_demo with DemoFailure turned into one line and exit 1 (for direct callers)."""
    try:
        return cmd_demo(args)
    except DemoFailure as e:
        print(f'rvcal demo: failed: {e}', file=sys.stderr)
        return 1
