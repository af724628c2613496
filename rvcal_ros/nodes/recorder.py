"""
Recorder node: captures still poses of a hand-guided arm and logs the session (MCAP).

Node ``/rvcal/recorder``. Its names, topics, services and parameters are in
docs/ros-interface.md; how it works (sessions, the log, refusals, the still window, the
instrument, threads, names under launch_ros) in docs/nodes.md.
"""
from __future__ import annotations

import functools
import math
import re
import struct
import sys
import threading
import time
import traceback
from collections import deque
from pathlib import Path
from typing import NamedTuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..bag import JOINT_STATE, STRING
from ..bag.cdr import decode_joint_state, decode_joint_state_names, encode_joint_state
from ..errors import CdrError, InstrumentRefusal, ParameterError, WindowRefusal
from ..bag.session_log import SessionLog, SessionLogDown
from ..joint_check import REASONS as JOINT_STATE_REASONS, check_names, check_values
from ..measurement import measurement_of
from ..model import load_model
from ..bag.book import same_as
from ..poses.window import describe_stamps, judge_window
from .common import (LATCHED_DEPTH, NAMESPACE, QOS_LATCHED, QOS_RESULT, QOS_SERVICE,
                     QOS_STREAM, QOS_STREAM_IN, Diagnostics, MatchedSubscription, Spec,
                     declare_spec, diagnostic_status, helper_node, model_file_problem,
                     publishers_note, run, validate_parameters)
from .instrument import InstrumentInput, measurement_still_spec, role_spec

# the calibrator's latched outputs the session log keeps: topic key -> message type
LOGGED_TYPES = {'calibration': STRING, 'markers': 'visualization_msgs/msg/MarkerArray',
                'robot_description': STRING}
MAX_RATE_HZ = 2000.0          # ring capacity = ring_s * this
MALFORMED_KINDS = JOINT_STATE_REASONS   # the session readers' and calibrator's reasons
# kinds that refuse captures while fresh (a message naming no model joint, e.g. a
# gripper's, is only logged)
REFUSING_KINDS = tuple(k for k in MALFORMED_KINDS if k != 'unknown_names_only')
SETUP_NAME = re.compile(r'[A-Za-z0-9_-]*')
NOTIFY_NS = 10_000_000        # the stream wakes the settle watcher at most this often
BATCH_N = 100                 # JointStates taken in one go (see Recorder._drain) ...
BATCH_NS = 20_000_000         # ... or after this long
STAMPS_SEEN_NS = 2_000_000_000   # the status says what the stamps did this long
TAIL_NS = 1_000_000_000     # receive time beyond two windows searched for a window's samples
GRAPH_CACHE_S = 0.2           # graph answers reused this long by captures
MAX_LAYOUTS = 8               # name layouts remembered (arm, gripper, ...)
_STAMP = struct.Struct('<iI')
_U32 = struct.Struct('<I')


class Ring:
    """
    Fixed-size ring of samples in arrival order.

    Per sample: header stamp ns (the receive time, wall clock, for a message stamped
    zero), receive time ns (monotonic), whether it was stamped zero, and the model joint
    positions (rad).
    """

    def __init__(self, capacity: int, n_joints: int):
        self.t = np.zeros(capacity, dtype=np.int64)
        self.r = np.zeros(capacity, dtype=np.int64)
        self.zero = np.zeros(capacity, dtype=bool)
        self.q = np.zeros((capacity, n_joints), dtype=np.float64)
        self.next = 0
        self.size = 0

    def push(self, t_ns: int, r_ns: int, zero: bool, q: np.ndarray) -> None:
        k = self.next
        self.t[k] = t_ns
        self.r[k] = r_ns
        self.zero[k] = zero
        self.q[k] = q
        self.next = (k + 1) % len(self.t)
        if self.size < len(self.t):
            self.size += 1

    def samples(self, since_r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return copies of (stamps, receive times, stamped zero, positions), oldest first.

        The samples received at or after ``since_r`` (monotonic ns). The receive times
        are sorted in arrival order: a binary search in each of the ring's two sorted
        runs, and only the tail is copied.
        """
        cap = len(self.t)
        start = (self.next - self.size) % cap
        runs = [(start, start + self.size)] if start + self.size <= cap \
            else [(start, cap), (0, self.next)]
        parts = []
        for a, b in runs:
            k = a + int(np.searchsorted(self.r[a:b], since_r, side='left'))
            if k < b:
                parts.append(np.arange(k, b))
        order = np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)
        return self.t[order], self.r[order], self.zero[order], self.q[order]


class Refusal(Exception):
    """A capture that cannot be made; ``wait`` when waiting may help (arm moving)."""

    def __init__(self, message: str, wait: bool = False):
        super().__init__(message)
        self.wait = wait


# ============================================================================ layouts
class Layout(NamedTuple):
    """
    What the bytes of one JointState name layout say, learnt once per layout.

    ``prefix``: the message bytes from offset 12 (after the header stamp) to the end of
    the position count (frame_id, names, count): a message starting with them has the
    same names and the positions at ``offset``. ``kind``/``why``: None, or the
    malformed kind it is. ``index``: message position of each model joint.
    """

    prefix: bytes
    kind: str | None
    why: str
    offset: int
    end: int
    n: int
    index: np.ndarray


def learn_layout(data: bytes, model_names: list[str]) -> Layout:
    """Learn the layout of one JointState (CdrError when its bytes are not one)."""
    _, _, names, pos = decode_joint_state_names(data)
    count_at = pos + (-(pos - 4) % 4)
    if count_at + 4 > len(data):
        raise CdrError(f'JointState: truncated at byte {count_at} (need 4 more)')
    (m,) = _U32.unpack_from(data, count_at)
    count_end = count_at + 4
    offset = count_end + (-(count_end - 4) % 8) if m else count_end
    decode_joint_state(data)                      # the rest must decode too
    check = check_names(names, model_names, m)    # the calibrator's and readers' rule
    index = check.columns if check.columns is not None else [-1] * len(model_names)
    return Layout(bytes(data[12:count_end]), check.kind, check.why, offset, offset + 8 * m,
                  len(names), np.array(index, dtype=np.intp))


def tail_fits(data: bytes, at: int) -> bool:
    """Check that the velocity and effort sequences after the positions (ending at ``at``) fit."""
    size = len(data)
    for _ in (0, 1):
        at += -(at - 4) % 4
        if at + 4 > size:
            return False
        (n,) = _U32.unpack_from(data, at)
        at += 4
        if n:
            at += -(at - 4) % 8 + 8 * n
            if at > size:
                return False
    return True


def model_setup_names(model) -> list[str]:
    """
    Return the names of the placements a model has ('' alone for one unnamed placement).

    ``model.setups``: a list of names, of mappings or of objects with a ``name``; a model
    without any has one unnamed placement (``pivot`` and ``bar_length``).
    """
    names = []
    for s in getattr(model, 'setups', None) or ():
        if isinstance(s, str):
            name = s
        elif isinstance(s, dict):
            name = s.get('name')
        else:
            name = getattr(s, 'name', None)
        names.append(str(name or ''))
    return names or ['']


def setup_problem(model, name) -> str:
    """
    Say why ``name`` is not a valid setup for ``model`` ('' when it is).

    The setup a capture is recorded with must be one of the model's, as the session
    reader requires (a model with one placement takes '' only).
    """
    if not isinstance(name, str) or not SETUP_NAME.fullmatch(name):
        return ("a setup name has letters, digits, '_' and '-' only (no dots, spaces or "
                "slashes), or is '' for a single placement")
    names = model_setup_names(model)
    if name in names:
        return ''
    which = repr(getattr(model, 'name', None) or 'the model')
    if names == ['']:
        return f'setup {name!r} is not in model {which} (it has one unnamed placement)'
    return (f'setup {name!r} is not in model {which} (setups: '
            f'{", ".join(n for n in names if n)})')


def setup_constraints(model) -> str:
    """Return what the ``setup`` parameter takes, for its descriptor."""
    names = model_setup_names(model)
    if names == ['']:
        return "'' only: the model has one unnamed placement"
    return f'one of the model\'s setups: {", ".join(n for n in names if n)}'


# ============================================================================ node
class Recorder(Node):
    def __init__(self):
        super().__init__('recorder', namespace=NAMESPACE)
        self.specs: dict[str, Spec] = {}
        model_file = self._declare(Spec(
            'model_file', '', 'path of the robot model YAML (required)',
            lambda v: not model_file_problem(v), model_file_problem,
            read_only=True))
        self.log_dir = self._declare(Spec('log_dir', 'sessions', 'folder for session logs',
                                          lambda v: bool(v), 'a non-empty path',
                                          read_only=True))
        self.window_s = self._declare(Spec(
            'still_window_s', 0.5, 'capture: seconds the arm must have been still',
            low=0.01, high=60.0))
        self.tol_deg = self._declare(Spec(
            'still_tolerance_deg', 0.1,
            'capture: max peak-to-peak of every revolute joint over the window (deg)',
            low=1e-6, high=180.0))
        self.tol_mm = self._declare(Spec(
            'still_tolerance_mm', 0.1,
            'capture: max peak-to-peak of every prismatic joint over the window (mm)',
            low=1e-6, high=1000.0))
        self.timeout_s = self._declare(Spec(
            'still_timeout_s', 0.0,
            'capture: seconds to wait for the arm to settle (0: refuse at once)',
            low=0.0, high=600.0))
        self.stale_s = self._declare(Spec(
            'stale_s', 0.5, 'capture: refuse when the last JointState carrying the model '
            'joints is older (seconds)', low=0.01, high=3600.0))
        ring_s = self._declare(Spec('ring_s', 10.0, 'seconds of samples kept in memory',
                                    lambda v: v > self.window_s, 'more than still_window_s',
                                    read_only=True, low=0.1, high=600.0))
        self.side_executor = self._declare(Spec(
            'stream_executor', 'events', 'executor of the JointState stream: events '
            '(rclpy EventsExecutor) or single (SingleThreadedExecutor)',
            lambda v: v in ('events', 'single'), 'events or single', read_only=True))
        self.model = load_model(model_file)
        self.model_yaml = Path(model_file).read_text(encoding='utf-8')
        self.names = list(self.model.joint_names)
        self.setup = self._declare(Spec(
            'setup', '', "placement of the pivot and bar for the next captures ('' for a "
            'single placement); recorded with each capture (event, pose frame_id)',
            lambda v: not setup_problem(self.model, v),
            lambda v: setup_problem(self.model, v), constraints=setup_constraints(self.model)))
        self.role = self._declare(role_spec())
        self.meas_still_mm = (self._declare(measurement_still_spec())
                              if measurement_of(self.model).value_names else None)
        if self.meas_still_mm is not None and not self.model.measurement.topic:
            raise ParameterError(f'model {self.model.name!r}: a {self.model.measurement.type} '
                                 'instrument needs measurement.topic (the topic it publishes '
                                 'on) for a live capture')
        self.ring_s = ring_s
        self.ring = Ring(max(int(ring_s * MAX_RATE_HZ), 100), len(self.names))

        self._lock = threading.Lock()          # ring, counters (held briefly)
        self._layouts: list[Layout] = []
        self._pending: deque = deque()        # (bytes, wall ns, monotonic ns) not taken yet
        self._logged: list = []               # the records of the batch being taken
        self._drain_at = 0
        self.malformed = dict.fromkeys(MALFORMED_KINDS, 0)
        self._bad_t = dict.fromkeys(MALFORMED_KINDS, 0)   # last time (monotonic ns)
        self._bad_why = dict.fromkeys(MALFORMED_KINDS, '')
        self._last_msg_ns = 0         # monotonic ns of the last JointState of any kind
        self._last_arm_ns = 0         # ... of the last one carrying the model's joints
        self._received = 0
        self._arm_received = 0
        self._since_arm = 0           # other JointStates since the last arm sample
        self._other_why = ''
        self._unlogged = 0
        self._stream_bug = False
        self._rate_mark = (time.monotonic(), 0, 0)
        self.rate_hz = self.arm_rate_hz = 0.0
        self.poses: list[np.ndarray] = []
        self.pose_setups: list[str] = []        # the setup of each
        self.repeats: dict[int, int] = {}       # pose index -> the earlier pose it repeats
        self.last_refusal = ''
        self._rivals = ''
        self._rivals_at = -math.inf
        # captures waiting for the arm to settle: (deadline, future), watched by a thread
        self._cond = threading.Condition()
        self._waiters: list[tuple[float, Future]] = []
        self._waiting = False
        self._notify_at = 0
        self._stopping = False

        # the kHz stream: a helper node in this process with its own executor
        # (common.run spins side_nodes); the services must not wait behind it. It ignores
        # the global --ros-args (launch_ros's -r __node:= would give it this node's name):
        # this node resolves the topic, remaps included
        self.stream_node = helper_node(self, 'stream')
        self.side_nodes = [self.stream_node]
        self.stream = MatchedSubscription(
            self.stream_node, JointState, self.resolve_topic_name('/joint_states'),
            self._on_joint_state, QOS_STREAM, QOS_STREAM_IN, self.get_logger().info, raw=True)
        # the calibrator's latched outputs, logged only (a playback shows them)
        self.logged = {key: self.create_subscription(
            cls, key, functools.partial(self._on_logged, key), QOS_RESULT, raw=True)
            for key, cls in (('calibration', String), ('markers', MarkerArray),
                             ('robot_description', String))}
        self.cal_sub = self.logged['calibration']
        # the instrument, when the model's measures (nodes/instrument.py)
        self.instrument = None if self.meas_still_mm is None else InstrumentInput(
            self, self.stream_node, self.model, lambda: self.meas_still_mm,
            self._log_instrument)
        self._meas_frame = None     # (session, the instrument frame_id of its captures)
        self.pose_pub = self.create_publisher(JointState, 'poses', QOS_LATCHED)
        self.event_pub = self.create_publisher(String, 'events', QOS_LATCHED)
        self.diagnostics = Diagnostics(self, also='status')
        self.topics = {'joint_states': self.stream.topic_name, 'poses': self.pose_pub.topic_name,
                       'events': self.event_pub.topic_name,
                       **{k: sub.topic_name for k, sub in self.logged.items()}}
        self._joint_topic = self.topics['joint_states']
        # the session log (bag/session_log.py): folder, writer, disk-full handling
        self.log = SessionLog(self.log_dir, self.model.name, self._log_topics(),
                              metadata={'rvcal_model': {'yaml': self.model_yaml}},
                              report=self.get_logger().error)
        try:
            self._open_session()
        except OSError as exc:
            raise ParameterError(f'log_dir {self.log_dir!r}: cannot start a session: '
                                 f'{exc}') from None
        # a waiting capture holds its callback group until it answers: the captures get a
        # reentrant one of their own, so that they neither wait behind each other nor keep
        # discard_last, reset and the parameter services (the default group) waiting
        captures = ReentrantCallbackGroup()
        self._srvs = {}
        for name, cb, group in (('capture', self._srv_capture, captures),
                                ('discard_last', self._srv_discard, None),
                                ('reset', self._srv_reset, None)):
            self._srvs[name] = self.create_service(Trigger, name, cb, qos_profile=QOS_SERVICE,
                                                   callback_group=group)
        self.create_timer(1.0, self._publish_status)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._watcher = threading.Thread(target=self._watch, name='settle watcher',
                                         daemon=True)
        self._watcher.start()
        self.get_logger().info(
            f'recording {self.topics["joint_states"]} for {self.model.name} '
            f'({", ".join(self.names)}) into {self.session_path}; still: '
            f'{self.tol_deg:g} deg' + (f' ({self.tol_mm:g} mm prismatic)'
                                       if self.model.prismatic.any() else '')
            + f' over {self.window_s:g} s, wait {self.timeout_s:g} s, '
            f'stale {self.stale_s:g} s' + (f'; setup {self.setup}' if self.setup else ''))

    def _declare(self, spec: Spec):
        self.specs[spec.name] = spec
        return declare_spec(self, spec)

    def _now_ns(self) -> int:
        """Node clock (ROS time: follows /clock with use_sim_time)."""
        return self.get_clock().now().nanoseconds

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a run-time set (read-only ones rclpy refuses before this)."""
        values, why = validate_parameters(self.specs, params)
        if why:
            return SetParametersResult(successful=False, reason=why)
        window = values.get('still_window_s', self.window_s)
        if window >= self.ring_s:
            return SetParametersResult(successful=False, reason=(
                f'parameter still_window_s={window:g} is invalid: must be less than ring_s '
                f'({self.ring_s:g})'))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params) -> None:
        attrs = {'still_window_s': 'window_s', 'still_tolerance_deg': 'tol_deg',
                 'still_tolerance_mm': 'tol_mm',
                 'still_timeout_s': 'timeout_s', 'stale_s': 'stale_s', 'setup': 'setup',
                 'role': 'role', 'measurement_still_mm': 'meas_still_mm'}
        for p in params:
            if p.name in attrs:
                value, _ = self.specs[p.name].validate(p.value)
                setattr(self, attrs[p.name], value)
                self.get_logger().info(f'{p.name} set to {value!r}')
        with self._cond:
            self._cond.notify()             # waiting captures: judge with the new values

    # ------------------------------------------------------------------ session log
    @property
    def session(self) -> str:
        """Return the session id (the log folder's name) events carry."""
        return self.log.session

    @property
    def session_path(self) -> Path | None:
        """Return the current (or last) session folder."""
        return self.log.path

    def _log_topics(self) -> list[tuple[str, str, str, int]]:
        """Return the topics of the session log: (name, type, QoS, depth), as recorded."""
        t = self.topics
        return [(t['joint_states'], JOINT_STATE, 'reliable_volatile', QOS_STREAM.depth),
                (t['poses'], JOINT_STATE, 'reliable_transient_local', LATCHED_DEPTH),
                (t['events'], STRING, 'reliable_transient_local', LATCHED_DEPTH),
                *[(t[key], type_name, 'reliable_transient_local', 1)
                  for key, type_name in LOGGED_TYPES.items()],
                *(self.instrument.topics() if self.instrument is not None else ())]

    def _open_session(self) -> None:
        """Start a new session file and announce it (OSError when it cannot start)."""
        self.log.open()
        try:
            self._log_and_publish(None, self._event(
                'session_start', recorder=self.get_fully_qualified_name(),
                model=self.model.name, setup=self.setup))
        except Refusal:
            pass                                # logged by the session log; captures refused

    def _drain_all(self) -> None:
        """Take in (and log) every queued message: the stream's and the instrument's."""
        self._drain()
        if self.instrument is not None:
            self.instrument.drain()

    def close(self) -> None:
        """Finish the session file (called on shutdown, after the executors stopped)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._watcher.join(2.0)
        self._drain_all()
        line = self.log.close()
        if line:
            # the node's logger may be gone with the context: stderr
            print(f'[rvcal.recorder] {line}', file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ hot path
    def _on_joint_state(self, data: bytes) -> None:
        """
        Queue the bytes of a JointState with their receive times (stream callback).

        Every BATCH_N messages or BATCH_NS the queue is taken in one go (see _drain).
        """
        mono = time.monotonic_ns()
        pending = self._pending
        pending.append((data, time.time_ns(), mono))
        if len(pending) >= BATCH_N or mono >= self._drain_at:
            self._drain_at = mono + BATCH_NS
            self._drain()
            if self._waiting and mono >= self._notify_at:
                self._notify_at = mono + NOTIFY_NS
                with self._cond:
                    self._cond.notify()

    def _drain(self) -> None:
        """
        Log and take in every queued JointState.

        Any thread; readers of the ring call it first, so that they see every message
        received.

        Batches, because Python code run once a millisecond costs several times what
        the same code costs run over a batch (warm caches): measured in the recorder
        process at 1 kHz, 70 us per message one by one, 35 in batches of 10, 26 in
        batches of 50 (of which the MCAP write 22, 12 and 9 us).
        """
        pending, logged = self._pending, self._logged
        with self._lock:
            try:
                while pending:
                    self._take(*pending.popleft())
            except Exception:  # noqa: BLE001 - a bug: say it once, keep the stream alive
                if not self._stream_bug:
                    self._stream_bug = True
                    self.get_logger().error('JointState handling failed (a bug; further '
                                            f'ones silent):\n{traceback.format_exc()}')
            if logged:                  # the batch's records in one go, in arrival order
                self._unlogged += self.log.write_all(logged, 'logging a JointState')
                logged.clear()

    def _take(self, data: bytes, now: int, mono: int) -> None:
        """One JointState (``self._lock`` held): queue its record, map it, push it to the ring."""
        layout = None
        for lay in self._layouts:
            if data.startswith(lay.prefix, 12):
                if tail_fits(data, lay.end):
                    layout = lay
                break
        kind = why = None
        if layout is None:
            try:
                layout = learn_layout(data, self.names)
            except CdrError as exc:
                kind, why = 'undecodable', str(exc)
            else:
                self._layouts = [layout] + self._layouts[:MAX_LAYOUTS - 1]
        q = None
        stamp, zero = now, True
        if layout is not None:
            sec, nsec = _STAMP.unpack_from(data, 4)
            stamp = sec * 1_000_000_000 + nsec
            zero = stamp == 0
            if zero:                    # unstamped: its receive time stands in
                stamp = now
            if layout.kind is None:
                q = np.frombuffer(data, '<f8', layout.n, layout.offset)[layout.index]
                check = check_values(q, self.names)
                if check.kind is not None:
                    kind, why, q = check.kind, check.why, None
            else:
                kind, why = layout.kind, layout.why
        if kind is not None:
            self._malformed(kind, mono, why)
        # logged at the end of the batch (_drain). MCAP times are unsigned: a stamp
        # before 1970 (sec < 0) is logged with its receive time (the bytes keep the stamp)
        self._logged.append((self._joint_topic, data, now, stamp if stamp >= 0 else now))
        self._received += 1
        self._last_msg_ns = mono
        if q is not None:
            # stamps that go back or jump are kept: the window judges them (poses.window)
            self.ring.push(stamp, mono, zero, q)
            self._last_arm_ns = mono
            self._arm_received += 1
            self._since_arm = 0
        else:
            self._since_arm += 1
            self._other_why = why or ''

    def _malformed(self, kind: str, mono: int, why: str) -> None:
        self.malformed[kind] += 1
        self._bad_t[kind] = mono
        self._bad_why[kind] = why
        if self.malformed[kind] == 1:
            self.get_logger().warning(f'malformed JointState on {self.topics["joint_states"]}'
                                      f' ({kind}): {why}; counting further ones silently')

    def _on_logged(self, key: str, data: bytes) -> None:
        """Log a latched output of the calibrator (result, markers, URDF)."""
        now = time.time_ns()
        what = f'logging {self.topics[key]}'
        if self.log.write(self.topics[key], data, now, now, what):
            self.log.flush(what)

    # ------------------------------------------------------------------ graph
    def _graph_check(self, force: bool = False) -> str:
        """'' or what else on the graph answers our captures or publishes our topics."""
        t = time.monotonic()
        if not force and t - self._rivals_at < GRAPH_CACHE_S:
            return self._rivals
        me = self.get_fully_qualified_name()
        parts = []
        capture = self._srvs['capture'].service_name if hasattr(self, '_srvs') \
            else None
        if capture and self.count_services(capture) > 1:
            servers = []
            for name, ns in self.get_node_names_and_namespaces():
                try:
                    offered = self.get_service_names_and_types_by_node(name, ns)
                except Exception:  # noqa: BLE001 - the node left meanwhile
                    continue
                if any(s == capture for s, _ in offered):
                    servers.append(f'{ns.rstrip("/")}/{name}')
            if me in servers:
                servers.remove(me)
            parts.append(f'another recorder answers {capture}'
                         + (f' (node {", ".join(sorted(servers))})' if servers else ''))
        for key in ('events', 'poses'):
            topic = self.topics[key]
            pubs = [f'{e.node_namespace.rstrip("/")}/{e.node_name}'
                    for e in self.get_publishers_info_by_topic(topic)]
            if len(pubs) > 1:
                if me in pubs:
                    pubs.remove(me)
                parts.append(f'{len(pubs)} other publisher{"s" if len(pubs) > 1 else ""} on '
                             f'{topic} ({", ".join(sorted(set(pubs)))})')
        text = '; '.join(parts)
        if text != self._rivals:
            if text:
                self.get_logger().error(f'{text}: captures are refused while it lasts (a pose '
                                        'list split over two logs is a wrong calibration)')
            else:
                self.get_logger().info('no other recorder on the graph any more: captures '
                                       'are accepted again')
        self._rivals, self._rivals_at = text, t
        return text

    # ------------------------------------------------------------------ capture
    def _check(self, graph: bool = True) -> tuple:
        """
        Return (mean positions rad, samples, newest header stamp ns, instrument) of a window.

        ``instrument``: the instrument's InstrumentWindow over it (None for a fixed bar).

        Raise Refusal when there is none.
        """
        if not self.log.up:
            raise Refusal(self.log.error or 'the recorder is shutting down')
        rivals = self._graph_check() if graph else self._rivals
        if rivals:
            raise Refusal(f'{rivals}: captures are refused while two recorders answer (stop '
                          'one of them)')
        window_s, stale_s = self.window_s, self.stale_s
        tol = self.model.joint_tolerance(self.tol_deg, self.tol_mm)    # deg; mm: prismatic
        self._drain()
        mono = time.monotonic_ns()
        window_ns = int(window_s * 1e9)
        with self._lock:
            # the samples that can time the window and tell what its stamps do
            t, r, zero, q = self.ring.samples(self._last_arm_ns - 2 * window_ns - TAIL_NS)
            last_arm, received, arm = self._last_arm_ns, self._received, self._arm_received
            since_arm, other_why = self._since_arm, self._other_why
            bad = {k: (self._bad_t[k], self._bad_why[k]) for k in MALFORMED_KINDS}
        topic = self.topics['joint_states']
        if received == 0:
            why = publishers_note(self, topic, JOINT_STATE, QOS_STREAM_IN)
            raise Refusal(f'no data yet: no JointState received on {topic}'
                          + (f' ({why})' if why else ''))
        for kind in REFUSING_KINDS:
            t_bad, why = bad[kind]
            if t_bad and t_bad >= mono - window_ns:
                raise Refusal(f'JointState on {topic} {why} (within the last '
                              f'{window_s:g} s)')
        others = (f'; {since_arm} other JointState{"s" if since_arm != 1 else ""} since'
                  + (f' ({other_why})' if other_why else '')) if since_arm else ''
        if arm == 0:
            raise Refusal(f'no data yet: no JointState with the model joints '
                          f'({", ".join(self.names)}) on {topic}{others}')
        age = (mono - last_arm) / 1e9
        if age > stale_s:
            raise Refusal(f'arm data is stale: the last JointState with the model joints on '
                          f'{topic} arrived {age:.2f} s ago (stale_s {stale_s:g}){others}')
        # timed by the header stamps (immune to delivery jitter), when they can time it;
        # the same motion test as offline extraction
        try:
            w = judge_window(t, r, q, zero, window_ns, tol, self.names, topic,
                             self.model.joint_units, self.model.q_to_file)
        except WindowRefusal as exc:
            raise Refusal(str(exc), wait=exc.wait) from None
        measured = None
        if self.instrument is not None:
            try:
                measured = self.instrument.judge(w.stamp_ns, window_ns, int(stale_s * 1e9),
                                                 self._instrument_frame())
            except InstrumentRefusal as exc:
                raise Refusal(str(exc), wait=exc.wait) from None
        return w.mean, w.samples, w.stamp_ns, measured

    def _instrument_frame(self) -> str | None:
        """Return the instrument frame of this session's captures (None: none held)."""
        frame = self._meas_frame
        if not self.poses or frame is None or frame[0] != self.session:
            return None                   # the first capture (or all discarded) sets it
        return frame[1]

    async def _srv_capture(self, request, response):
        try:
            return await self._capture(response)
        except Exception as exc:  # noqa: BLE001 - a bug: answer, log, keep serving
            return self._bug(response, 'capture', exc)

    async def _capture(self, response):
        deadline = time.monotonic() + self.timeout_s
        session = self.session
        while True:
            try:
                mean, k, stamp, measured = self._check()
                break
            except Refusal as r:
                if r.wait and time.monotonic() < deadline:
                    await self._settled(deadline)
                    continue
                return self._refuse(response, str(r))
        if self.session != session:             # a reset while it waited for the arm
            return self._refuse(response, f'session {session} was reset while this capture '
                                          'waited for the arm: nothing captured (capture '
                                          'again)')
        index = len(self.poses)
        setup, role = self.setup, self.role
        pose = encode_joint_state(stamp, self.names, mean, frame_id=setup)
        extra, meas, said = {}, None, ''
        if measured is not None:
            meas = self.instrument.message(measured, stamp, setup)
            extra = {'measurement': {
                'topic': self.instrument.out_topic, 'stream': self.instrument.topic,
                'values_mm': [round(float(x), 6) for x in measured.mean],
                'samples': measured.samples, 'spread_mm': round(measured.spread_mm, 6),
                'drift_mm': round(measured.drift_mm, 6), 'frame_id': measured.frame_id}}
            said = (', measured ' + ' '.join(f'{x:.3f}' for x in measured.mean) +
                    f' mm ({measured.samples} samples)')
        event = self._event('capture', index=index, setup=setup, stamp_ns=stamp,
                            **self.model.positions_by_unit(mean), samples=k, role=role,
                            **extra)
        try:
            self._log_and_publish(pose, event, meas)
        except Refusal as r:                   # the disk said no: nothing captured
            return self._refuse(response, str(r))
        if measured is not None and self._instrument_frame() is None:
            self._meas_frame = (session, measured.frame_id)     # the session's frame
        # the same hold twice: the same joints at the same placement (another setup's
        # pivot makes it another pose)
        tol = self.model.joint_tolerance(self.tol_deg, self.tol_mm)
        here = [i for i, s in enumerate(self.pose_setups) if s == setup]
        same = same_as([self.poses[i] for i in here], mean, tol, self.model.q_to_file)
        same = None if same is None else here[same]
        self.poses.append(mean)
        self.pose_setups.append(setup)
        warn = ''
        if same is not None:                    # kept: a warning, not a refusal
            self.repeats[index] = same
            warn = (f'; warning: same as pose {same} (every joint within the still '
                    'tolerance: the same hold captured twice? discard_last drops it)')
        response.success = True
        response.message = (f'pose {index} captured: {self.model.joints_text(mean)} '
                            f'({k} samples)' + said
                            + (f', setup {setup}' if setup else '')
                            + (', role verify' if role == 'verify' else '') + warn)
        return response

    async def _settled(self, deadline: float) -> None:
        """Wait (without a thread) until the watcher says the arm may be judged again."""
        future = Future(executor=self.executor)
        with self._cond:
            self._waiters.append((deadline, future))
            self._waiting = True
            self._cond.notify()
        await future

    def _watch(self) -> None:
        """
        Judge the arm for waiting captures (a thread).

        Complete their futures when the verdict no longer says wait, or at their deadline.
        """
        while True:
            with self._cond:
                while not self._waiters and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
            try:
                self._check(graph=False)
                decided = True
            except Refusal as r:
                decided = not r.wait
            except Exception:  # noqa: BLE001 - the capture itself will report it
                decided = True
            now = time.monotonic()
            with self._cond:
                done = [w for w in self._waiters if decided or w[0] <= now]
                if done:
                    self._waiters = [w for w in self._waiters
                                     if not (decided or w[0] <= now)]
                self._waiting = bool(self._waiters)
            for _, future in done:
                future.set_result(None)
            if done and self.executor is not None:
                self.executor.wake()
            with self._cond:
                if self._waiters and not self._stopping:
                    nxt = min(w[0] for w in self._waiters)
                    # woken by new samples (the stream), a new waiter, a parameter change
                    self._cond.wait(timeout=max(0.0, min(nxt - time.monotonic(), 0.25)))

    def _refuse(self, response, message: str):
        response.success, response.message = False, message
        self.last_refusal = message
        return response

    def _bug(self, response, what: str, exc: Exception):
        self.get_logger().error(f'{what} failed (a bug):\n{traceback.format_exc()}')
        return self._refuse(response, f'{what} failed: internal error {type(exc).__name__}: '
                                      f'{exc}')

    def _event(self, kind: str, **fields) -> bytes:
        # time_ns: the node clock (follows /clock under use_sim_time, which may go back)
        return self.log.event(kind, self._now_ns(), **fields)

    def _log_instrument(self, topic: str, data: bytes, now: int, stamp: int) -> None:
        """Log one message of the instrument's stream (its bytes unchanged)."""
        with self._lock:
            if not self.log.write(topic, data, now, stamp, f'logging {topic}'):
                self._unlogged += 1

    def _log_and_publish(self, pose: bytes | None, event: bytes,
                         measurement: bytes | None = None) -> None:
        """
        Write pose/measurement/event to the log, on the disk (fsync), then publish them.

        Refusal (nothing published) when the log cannot take them.
        """
        records = [(self.topics['poses'], pose)] if pose is not None else []
        if measurement is not None:
            records.append((self.instrument.out_topic, measurement))
        records.append((self.topics['events'], event))
        try:
            self.log.commit(records)
        except SessionLogDown as exc:
            raise Refusal(exc.error or 'the recorder is shutting down') from None
        if pose is not None:
            self.pose_pub.publish(pose)
        if measurement is not None:
            self.instrument.publish(measurement)
        self.event_pub.publish(event)

    def _srv_discard(self, request, response):
        try:
            if not self.poses:
                return self._refuse(response, 'no pose to discard')
            index = len(self.poses) - 1
            try:
                self._log_and_publish(None, self._event('discard', index=index))
            except Refusal as r:
                return self._refuse(response, f'pose {index} kept: {r}')
            self.poses.pop()
            self.pose_setups.pop()
            self.repeats.pop(index, None)
            response.success = True
            response.message = f'pose {index} discarded; {len(self.poses)} poses left'
            return response
        except Exception as exc:  # noqa: BLE001 - a bug: answer, log, keep serving
            return self._bug(response, 'discard_last', exc)

    def _srv_reset(self, request, response):
        try:
            return self._reset(response)
        except Exception as exc:  # noqa: BLE001 - a bug: answer, log, keep serving
            return self._bug(response, 'reset', exc)

    def _reset(self, response):
        # the finished session keeps its poses: its log reads back with them (rvcal
        # calibrate OLD gives what the live calibrator gave); the reply names what was kept
        n = len(self.poses)
        old, log_dir = self.session, self.log.log_dir
        event = self._event('reset', poses=n)
        self._drain_all()
        was_down = self.log.end((self.topics['events'], event, time.time_ns()))
        kept = f'{n} pose{"" if n == 1 else "s"}'
        ended = ('no session was open' if not old else
                 f'session {old} finished with {kept}' if not was_down else
                 f'session {old} left unfinished with {kept} ({was_down}; `rvcal repair` '
                 'completes it)')
        self.event_pub.publish(event)
        self.poses.clear()
        self.pose_setups.clear()
        self.repeats.clear()
        self.last_refusal = ''
        try:
            self._open_session()
        except OSError:
            self.get_logger().error(f'{self.log.error}; captures are refused until a reset '
                                    'succeeds')
            return self._refuse(response, f'{ended}; no new session: {self.log.error}')
        if not self.log.up:                     # started, but its first event failed
            return self._refuse(response, f'{ended}; new session {self.session}: '
                                          f'{self.log.error}')
        response.success = True
        response.message = f'{ended}; new session {self.session} (session folders in {log_dir})'
        return response

    # ------------------------------------------------------------------ status
    def _publish_status(self) -> None:
        try:
            self._status()
        except Exception:  # noqa: BLE001 - a bug: log it, keep serving
            # a SIGTERM shuts the context down while this timer runs: not a bug
            if self.context.ok():
                self.get_logger().error(f'status failed (a bug):\n{traceback.format_exc()}')

    def _status(self) -> None:
        self.stream.follow()            # a best-effort driver appeared, or went
        self._drain()
        t, received, arm = time.monotonic(), self._received, self._arm_received
        t0, n0, a0 = self._rate_mark
        self.rate_hz = (received - n0) / max(t - t0, 1e-9)
        self.arm_rate_hz = (arm - a0) / max(t - t0, 1e-9)
        self._rate_mark = (t, received, arm)
        self.log.flush('flushing the session log')     # a killed session keeps all but 1 s
        with self._lock:
            last_arm, unlogged = self._last_arm_ns, self._unlogged
            st, sr, sz, _ = self.ring.samples(last_arm - STAMPS_SEEN_NS)
        stamps = describe_stamps(st, sr, sz, self.topics['joint_states'])
        rivals = self._graph_check(force=True)
        n_bad = sum(self.malformed.values())
        age = (time.monotonic_ns() - last_arm) / 1e9 if arm else math.inf
        problems = []
        level = DiagnosticStatus.OK
        if not self.log.up:
            problems.append(self.log.error or 'no session log')
            level = DiagnosticStatus.ERROR
        if rivals:
            problems.append(rivals)
            level = DiagnosticStatus.ERROR
        if stamps:
            problems.append(stamps)
        wrong = self.instrument.check_graph() if self.instrument is not None else ''
        if wrong:
            problems.append(wrong)
        if level == DiagnosticStatus.OK and (self.arm_rate_hz <= 0 or n_bad or stamps or
                                             wrong):
            level = DiagnosticStatus.WARN
        values = {'sample_rate_hz': f'{self.rate_hz:.1f}',
                  'arm_rate_hz': f'{self.arm_rate_hz:.1f}', 'poses': str(len(self.poses)),
                  'messages_received': str(received), 'arm_messages': str(arm),
                  'arm_data_age_s': f'{age:.2f}' if arm else 'none',
                  'last_refusal': self.last_refusal,
                  'log_path': str(self.session_path), 'session': self.session,
                  'setup': self.setup, 'log': self.log.error or 'ok',
                  'unlogged_messages': str(unlogged), 'other_recorders': rivals,
                  'stamps': stamps or 'ok', 'role': self.role,
                  **(self.instrument.status() if self.instrument is not None else {}),
                  **{f'malformed.{k}': str(v) for k, v in self.malformed.items()}}
        repeats = '; '.join(f'pose {i} same as pose {k}' for i, k in self.repeats.items())
        values['repeated_poses'] = repeats
        message = (f'{len(self.poses)} poses, {self.rate_hz:.0f} Hz'
                   + (f', {n_bad} malformed' if n_bad else '')
                   + (f', setup {self.setup}' if self.setup else '')
                   + (f'; warning: {repeats}' if repeats else '')
                   + ''.join(f'; {p}' for p in problems))
        self.diagnostics.publish([diagnostic_status(
            self.get_fully_qualified_name(), level, message, values, self.model.name)])


def main(args=None) -> int:
    return run(Recorder, args, threads=1, name='rvcal_recorder')


if __name__ == '__main__':
    raise SystemExit(main())
