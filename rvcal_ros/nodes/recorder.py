"""
Recorder node: captures still poses of a hand-guided arm and logs the session (MCAP).

Node ``/rvcal/recorder``. Its names, topics, services and parameters are in
docs/ros-interface.md; how it works (sessions, the log, refusals, the still window, the
instrument, threads, names under launch_ros) in docs/nodes.md.
"""
from __future__ import annotations

import functools
import math
import sys
import threading
import time
import traceback
from pathlib import Path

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
from ..bag.session_log import SessionLog
from ..errors import CaptureRefusal as Refusal
from ..errors import InstrumentRefusal, ParameterError
from ..measurement import measurement_of, placement_word
from ..model import load_model
from ..output.status import recorder_status
from ..poses.capture import MAX_RATE_HZ, JointIntake, LiveSession, rivals_text
from ..poses.setups import (default_register, min_register, register_problem,
                            setup_constraints, station_problem, station_role, station_text)
from ..poses.window import describe_stamps
from .common import (LATCHED_DEPTH, NAMESPACE, QOS_LATCHED, QOS_RESULT, QOS_SERVICE,
                     QOS_STREAM, QOS_STREAM_IN, Diagnostics, MatchedSubscription, Spec,
                     declare_spec, diagnostic_status, helper_node, model_file_problem,
                     publishers_note, run, service_servers, topic_publishers,
                     validate_parameters)
from .instrument import InstrumentInput, measurement_still_spec, role_spec

# the calibrator's latched outputs the session log keeps: topic key -> message type
LOGGED_TYPES = {'calibration': STRING, 'markers': 'visualization_msgs/msg/MarkerArray',
                'robot_description': STRING}
NOTIFY_NS = 10_000_000        # the stream wakes the settle watcher at most this often
STAMPS_SEEN_NS = 2_000_000_000   # the status says what the stamps did this long
GRAPH_CACHE_S = 0.2           # graph answers reused this long by captures
LEVELS = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


class SettleWatcher:
    """
    Captures waiting for the arm to settle: parked futures a thread completes.

    ``settled(deadline)`` parks a future; the watcher thread calls ``decided()`` (False
    while waiting may still help) when woken (``notify``: new samples, a new waiter, a
    parameter change) and completes the futures when it is True or at their deadline.
    No executor thread sleeps, no lock is held while a capture waits.
    """

    def __init__(self, decided, executor):
        self._decided = decided
        self._executor = executor          # a function: the node's executor (or None)
        self._cond = threading.Condition()
        self._waiters: list[tuple[float, Future]] = []
        self.waiting = False
        self._notify_at = 0
        self._stopping = False
        self._thread = threading.Thread(target=self._watch, name='settle watcher',
                                        daemon=True)
        self._thread.start()

    def notify(self, mono: int | None = None) -> None:
        """Wake the watcher (at most every NOTIFY_NS when given the time ``mono``)."""
        if mono is not None:
            if not self.waiting or mono < self._notify_at:
                return
            self._notify_at = mono + NOTIFY_NS
        with self._cond:
            self._cond.notify()

    async def settled(self, deadline: float) -> None:
        """Wait (without a thread) until the watcher says the arm may be judged again."""
        future = Future(executor=self._executor())
        with self._cond:
            self._waiters.append((deadline, future))
            self.waiting = True
            self._cond.notify()
        await future

    def stop(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._thread.join(2.0)

    def _watch(self) -> None:
        while True:
            with self._cond:
                while not self._waiters and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
            try:
                decided = self._decided()
            except Exception:  # noqa: BLE001 - the capture itself will report it
                decided = True
            now = time.monotonic()
            with self._cond:
                done = [w for w in self._waiters if decided or w[0] <= now]
                if done:
                    self._waiters = [w for w in self._waiters
                                     if not (decided or w[0] <= now)]
                self.waiting = bool(self._waiters)
            for _, future in done:
                future.set_result(None)
            executor = self._executor()
            if done and executor is not None:
                executor.wake()
            with self._cond:
                if self._waiters and not self._stopping:
                    nxt = min(w[0] for w in self._waiters)
                    # woken by new samples (the stream), a new waiter, a parameter change
                    self._cond.wait(timeout=max(0.0, min(nxt - time.monotonic(), 0.25)))


# ============================================================================ node
def recorder_specs(node) -> list[tuple[str | None, Spec]]:
    """Return the recorder's fixed parameters: (attribute of the node or None, Spec)."""
    return [
        (None, Spec('model_file', '', 'path of the robot model YAML (required)',
                    lambda v: not model_file_problem(v), model_file_problem,
                    read_only=True)),
        ('log_dir', Spec('log_dir', 'sessions', 'folder for session logs',
                         lambda v: bool(v), 'a non-empty path', read_only=True)),
        ('window_s', Spec('still_window_s', 0.5,
                          'capture: seconds the arm must have been still',
                          low=0.01, high=60.0)),
        ('tol_deg', Spec('still_tolerance_deg', 0.1, 'capture: max peak-to-peak of every '
                         'revolute joint over the window (deg)', low=1e-6, high=180.0)),
        ('tol_mm', Spec('still_tolerance_mm', 0.1, 'capture: max peak-to-peak of every '
                        'prismatic joint over the window (mm)', low=1e-6, high=1000.0)),
        ('timeout_s', Spec('still_timeout_s', 0.0, 'capture: seconds to wait for the arm '
                           'to settle (0: refuse at once)', low=0.0, high=600.0)),
        ('stale_s', Spec('stale_s', 0.5, 'capture: refuse when the last JointState '
                         'carrying the model joints is older (seconds)', low=0.01,
                         high=3600.0)),
        ('ring_s', Spec('ring_s', 10.0, 'seconds of samples kept in memory',
                        lambda v: v > node.window_s, 'more than still_window_s',
                        read_only=True, low=0.1, high=600.0)),
        ('side_executor', Spec('stream_executor', 'events', 'executor of the JointState '
                               'stream: events (rclpy EventsExecutor) or single '
                               '(SingleThreadedExecutor)', lambda v: v in ('events', 'single'),
                               'events or single', read_only=True))]


def log_topics(t: dict, instrument) -> list[tuple[str, str, str, int]]:
    """Return the topics of the session log: (name, type, QoS, depth), as recorded."""
    return [(t['joint_states'], JOINT_STATE, 'reliable_volatile', QOS_STREAM.depth),
            (t['poses'], JOINT_STATE, 'reliable_transient_local', LATCHED_DEPTH),
            (t['events'], STRING, 'reliable_transient_local', LATCHED_DEPTH),
            *[(t[key], type_name, 'reliable_transient_local', 1)
              for key, type_name in LOGGED_TYPES.items()],
            *(instrument.topics() if instrument is not None else ())]


def setup_spec(model, role=lambda: 'calibrate') -> Spec:
    """Return the recorder's ``setup`` parameter: one of the model's placements (or a station)."""
    word = placement_word(model)
    new = (' (moved since calibration)' if word == 'station' else
           ', with role verify (the verify placement: the bar and the robot kept)')
    return Spec('setup', '', "placement of the pivot and bar for the next captures ('' for a "
                'single placement); recorded with each capture (event, pose frame_id); a '
                f'name the model does not list is a new {word} of the instrument{new}: its '
                'first register_captures captures re-register it (role register), the next '
                'are judged (role verify)',
                lambda v: not station_problem(model, v, role()),
                lambda v: station_problem(model, v, role()),
                constraints=setup_constraints(model) + (
                    ', or a new station' if word == 'station' else
                    ', or a new pivot with role verify'))


def register_spec(model) -> Spec:
    """Return the recorder's ``register_captures`` parameter."""
    return Spec('register_captures', default_register(model),
                f'captures at a new {placement_word(model)} (a setup the model does not '
                'list) that re-register the instrument there before the next are judged',
                lambda v: not register_problem(model, v),
                lambda v: register_problem(model, v), low=min_register(model), high=100)


def model_specs(model, role=lambda: 'calibrate') -> list[tuple[str, Spec]]:
    """
    Return the parameters the model decides, (attribute, spec); refuse a topic-less one.

    ``role()`` the recorder's role now: a ball-bar's new pivot needs role verify.
    """
    specs = [('role', role_spec()), ('setup', setup_spec(model, role)),
             ('n_register', register_spec(model))]
    if not measurement_of(model).value_names:
        return specs
    if not model.measurement.topic:
        raise ParameterError(f'model {model.name!r}: a {model.measurement.type} instrument '
                             'needs measurement.topic (the topic it publishes on) for a '
                             'live capture')
    return specs + [('meas_still_mm', measurement_still_spec())]


def window_problem(window_s: float, ring_s: float) -> str:
    """Return why a still window cannot be judged from the ring ('' when it can)."""
    if window_s < ring_s:
        return ''
    return (f'parameter still_window_s={window_s:g} is invalid: must be less than ring_s '
            f'({ring_s:g})')


def start_line(node) -> str:
    """Return the recorder's first line in the log: what it records, how it judges."""
    return (f'recording {node.topics["joint_states"]} for {node.model.name} '
            f'({", ".join(node.names)}) into {node.log.path}; still: {node.tol_deg:g} deg'
            + (f' ({node.tol_mm:g} mm prismatic)' if node.model.prismatic.any() else '')
            + f' over {node.window_s:g} s, wait {node.timeout_s:g} s, '
            f'stale {node.stale_s:g} s' + (f'; setup {node.setup}' if node.setup else ''))


# the parameters settable at run time: name -> attribute
RUN_TIME = {'still_window_s': 'window_s', 'still_tolerance_deg': 'tol_deg',
            'still_tolerance_mm': 'tol_mm', 'still_timeout_s': 'timeout_s',
            'stale_s': 'stale_s', 'setup': 'setup', 'role': 'role',
            'register_captures': 'n_register',
            'measurement_still_mm': 'meas_still_mm'}


class Recorder(Node):
    def __init__(self):
        super().__init__('recorder', namespace=NAMESPACE)
        self.specs: dict[str, Spec] = {}
        for attr, spec in recorder_specs(self):
            value = self._declare(spec)
            if attr is None:
                model_file = value
            else:
                setattr(self, attr, value)
        self.model = load_model(model_file)
        self.model_yaml = Path(model_file).read_text(encoding='utf-8')
        self.names = list(self.model.joint_names)
        self.meas_still_mm = None
        for attr, spec in model_specs(self.model, lambda: self.role):
            setattr(self, attr, self._declare(spec))
        self.last_refusal = ''
        self._rivals, self._rivals_at = '', -math.inf

        # the kHz stream: a helper node in this process with its own executor
        # (common.run spins side_nodes); the services must not wait behind it. It ignores
        # the global --ros-args (launch_ros's -r __node:= would give it this node's name):
        # this node resolves the topic, remaps included
        self.stream_node = helper_node(self, 'stream')
        self.side_nodes = [self.stream_node]
        self.stream = MatchedSubscription(
            self.stream_node, JointState, self.resolve_topic_name('/joint_states'),
            self._on_joint_state, QOS_STREAM, QOS_STREAM_IN, self.get_logger().info, raw=True)
        # the ring, layouts and counters of the stream (ROS-free: poses/capture.py)
        self.intake = JointIntake(
            self.names, max(int(self.ring_s * MAX_RATE_HZ), 100), self.stream.topic_name,
            lambda records: self.log.write_all(records, 'logging a JointState'),
            self.get_logger().warning, lambda: self.get_logger().error(
                'JointState handling failed (a bug; further ones silent):\n'
                f'{traceback.format_exc()}'))
        # the calibrator's latched outputs, logged only (a playback shows them)
        self.logged = {key: self.create_subscription(
            cls, key, functools.partial(self._on_logged, key), QOS_RESULT, raw=True)
            for key, cls in (('calibration', String), ('markers', MarkerArray),
                             ('robot_description', String))}
        # the instrument, when the model's measures (nodes/instrument.py)
        self.instrument = None if self.meas_still_mm is None else InstrumentInput(
            self, self.stream_node, self.model, lambda: self.meas_still_mm,
            self._log_instrument)
        self.pubs = {'poses': self.create_publisher(JointState, 'poses', QOS_LATCHED),
                     'events': self.create_publisher(String, 'events', QOS_LATCHED)}
        self.diagnostics = Diagnostics(self, also='status')
        self.topics = {'joint_states': self.stream.topic_name,
                       **{k: pub.topic_name for k, pub in self.pubs.items()},
                       **{k: sub.topic_name for k, sub in self.logged.items()}}
        # the session log (bag/session_log.py): folder, writer, disk-full handling; the
        # session's poses and events (poses/capture.py)
        self.log = SessionLog(self.log_dir, self.model.name,
                              log_topics(self.topics, self.instrument),
                              metadata={'rvcal_model': {'yaml': self.model_yaml}},
                              report=self.get_logger().error)
        self.rec = LiveSession(self.log, self.model, self.topics,
                               lambda key, data: self.pubs[key].publish(data),
                               lambda: self.get_clock().now().nanoseconds,
                               self.instrument, self.get_logger().error)
        try:
            self.rec.open(self.get_fully_qualified_name(), self.setup)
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
        self.watcher = SettleWatcher(self._decided, lambda: self.executor)
        self.get_logger().info(start_line(self))

    def _declare(self, spec: Spec):
        self.specs[spec.name] = spec
        return declare_spec(self, spec)

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a run-time set (read-only ones rclpy refuses before this)."""
        values, why = validate_parameters(self.specs, params)
        why = why or window_problem(values.get('still_window_s', self.window_s), self.ring_s)
        return SetParametersResult(successful=not why, reason=why)

    def _after_set_parameters(self, params) -> None:
        for p in params:
            if p.name in RUN_TIME:
                value, _ = self.specs[p.name].validate(p.value)
                setattr(self, RUN_TIME[p.name], value)
                self.get_logger().info(f'{p.name} set to {value!r}')
        self.watcher.notify()               # waiting captures: judge with the new values

    # ------------------------------------------------------------------ session log
    def _drain_all(self) -> None:
        """Take in (and log) every queued message: the stream's and the instrument's."""
        self.intake.drain()
        if self.instrument is not None:
            self.instrument.drain()

    def close(self) -> None:
        """Finish the session file (called on shutdown, after the executors stopped)."""
        self.watcher.stop()
        self._drain_all()
        line = self.log.close()
        if line:
            # the node's logger may be gone with the context: stderr
            print(f'[rvcal.recorder] {line}', file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ inputs
    def _on_joint_state(self, data: bytes) -> None:
        """Queue the bytes of a JointState with their receive times (stream callback)."""
        mono = time.monotonic_ns()
        if self.intake.queue(data, time.time_ns(), mono):
            self.watcher.notify(mono)

    def _on_logged(self, key: str, data: bytes) -> None:
        """Log a latched output of the calibrator (result, markers, URDF)."""
        now = time.time_ns()
        what = f'logging {self.topics[key]}'
        if self.log.write(self.topics[key], data, now, now, what):
            self.log.flush(what)

    def _log_instrument(self, topic: str, data: bytes, now: int, stamp: int) -> None:
        """Log one message of the instrument's stream (its bytes unchanged)."""
        with self.intake.lock:
            if not self.log.write(topic, data, now, stamp, f'logging {topic}'):
                self.intake.unlogged += 1

    # ------------------------------------------------------------------ graph
    def _graph_check(self, force: bool = False) -> str:
        """'' or what else on the graph answers our captures or publishes our topics."""
        t = time.monotonic()
        if not force and t - self._rivals_at < GRAPH_CACHE_S:
            return self._rivals
        capture = self._srvs['capture'].service_name if hasattr(self, '_srvs') else None
        count, servers = service_servers(self, capture) if capture else (0, [])
        publishers = {self.topics[k]: topic_publishers(self, self.topics[k])
                      for k in ('events', 'poses')}
        text = rivals_text(self.get_fully_qualified_name(), capture, count, servers,
                           publishers)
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
        Return (still window, instrument) of the arm now (Refusal when there is none).

        ``instrument``: the instrument's InstrumentWindow over it (None for a fixed bar).
        """
        if not self.log.up:
            raise Refusal(self.log.error or 'the recorder is shutting down')
        rivals = self._graph_check() if graph else self._rivals
        if rivals:
            raise Refusal(f'{rivals}: captures are refused while two recorders answer (stop '
                          'one of them)')
        window_s, stale_s = self.window_s, self.stale_s
        tol = self.model.joint_tolerance(self.tol_deg, self.tol_mm)    # deg; mm: prismatic
        self.intake.drain()
        topic = self.topics['joint_states']
        w = self.intake.window(time.monotonic_ns(), window_s, stale_s, tol,
                               self.model.joint_units, self.model.q_to_file,
                               lambda: publishers_note(self, topic, JOINT_STATE,
                                                       QOS_STREAM_IN))
        measured = None
        if self.instrument is not None:
            try:
                measured = self.instrument.judge(w.stamp_ns, int(window_s * 1e9),
                                                 int(stale_s * 1e9),
                                                 self.rec.book.instrument_frame(self.log.session))
            except InstrumentRefusal as exc:
                raise Refusal(str(exc), wait=exc.wait) from None
        return w, measured

    def _decided(self) -> bool:
        """Say whether a waiting capture may be judged again (the watcher thread's test)."""
        try:
            self._check(graph=False)
        except Refusal as r:
            return not r.wait
        return True

    async def _srv_capture(self, request, response):
        try:
            return await self._capture(response)
        except Exception as exc:  # noqa: BLE001 - a bug: answer, log, keep serving
            return self._bug(response, 'capture', exc)

    async def _capture(self, response):
        deadline = time.monotonic() + self.timeout_s
        session = self.log.session
        while True:
            try:
                w, measured = self._check()
                break
            except Refusal as r:
                if r.wait and time.monotonic() < deadline:
                    await self.watcher.settled(deadline)
                    continue
                return self._refuse(response, str(r))
        if self.log.session != session:             # a reset while it waited for the arm
            return self._refuse(response, f'session {session} was reset while this capture '
                                          'waited for the arm: nothing captured (capture '
                                          'again)')
        tol = self.model.joint_tolerance(self.tol_deg, self.tol_mm)
        try:
            role = station_role(self.model, self.rec.book.setups, self.setup, self.role,
                                self.n_register)
            response.message = self.rec.capture(w, measured, self.setup, role, tol)
            station = station_text(self.model, self.rec.book.setups, self.setup,
                                   self.n_register)
            if station:
                response.message += f'; {station}'
            response.success = True
            return response
        except Refusal as r:                   # the disk said no: nothing captured
            return self._refuse(response, str(r))

    def _refuse(self, response, message: str):
        response.success, response.message = False, message
        self.last_refusal = message
        return response

    def _bug(self, response, what: str, exc: Exception):
        self.get_logger().error(f'{what} failed (a bug):\n{traceback.format_exc()}')
        return self._refuse(response, f'{what} failed: internal error {type(exc).__name__}: '
                                      f'{exc}')

    def _srv_discard(self, request, response):
        return self._serve(response, 'discard_last', self.rec.discard)

    def _srv_reset(self, request, response):
        self.last_refusal = ''
        return self._serve(response, 'reset', lambda: self.rec.reset(
            self._drain_all, self.get_fully_qualified_name(), self.setup))

    def _serve(self, response, what: str, call):
        """Answer a service with ``call()``'s reply, or its Refusal (a bug: said, logged)."""
        try:
            response.message = call()
            response.success = True
            return response
        except Refusal as r:
            return self._refuse(response, str(r))
        except Exception as exc:  # noqa: BLE001 - a bug: answer, log, keep serving
            return self._bug(response, what, exc)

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
        intake = self.intake
        intake.drain()
        received, arm = intake.received, intake.arm_received
        rate_hz, arm_rate_hz = intake.rates(time.monotonic())
        self.log.flush('flushing the session log')     # a killed session keeps all but 1 s
        (st, sr, sz, _), last_arm, unlogged = intake.recent(STAMPS_SEEN_NS)
        stamps = describe_stamps(st, sr, sz, self.topics['joint_states'])
        rivals = self._graph_check(force=True)
        wrong = self.instrument.check_graph() if self.instrument is not None else ''
        level, message, values = recorder_status(
            poses=len(self.rec.book), rate_hz=rate_hz, arm_rate_hz=arm_rate_hz,
            received=received, arm=arm, age_s=(time.monotonic_ns() - last_arm) / 1e9,
            last_refusal=self.last_refusal, log_path=self.log.path,
            session=self.log.session, setup=self.setup, log_up=self.log.up,
            log_error=self.log.error, unlogged=unlogged,
            rivals=rivals, stamps=stamps, role=self.role, wrong_type=wrong,
            instrument=self.instrument.status() if self.instrument is not None else None,
            malformed=intake.malformed, repeats=self.rec.book.repeats_text(),
            station=station_text(self.model, self.rec.book.setups, self.setup,
                                 self.n_register))
        self.diagnostics.publish([diagnostic_status(
            self.get_fully_qualified_name(), LEVELS[level], message, values,
            self.model.name)])


def main(args=None) -> int:
    return run(Recorder, args, threads=1, name='rvcal_recorder')


if __name__ == '__main__':
    raise SystemExit(main())
