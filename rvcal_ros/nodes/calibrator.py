"""
Calibrator node /rvcal/calibrator: captured poses in, calibrated parameters out.

A thin adapter over :func:`rvcal_ros.pipeline.calibrate_session`, the calibration ``rvcal
calibrate`` runs. Its names, topics, services and parameters are in
docs/ros-interface.md; how it works (the pose list, the queued calls, status, instruments
and verify captures, parameters) in docs/nodes.md.
"""
from __future__ import annotations

import json
import threading
import time
import traceback
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import (InvalidParameterTypeException,
                              InvalidParameterValueException)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from ..errors import CalibrationError, ParameterError, RvcalError
from ..joint_check import joint_values
from ..measurement import measurement_of
from ..estimation.accuracy import DEFAULT_TARGET_MM
from ..estimation.identifiability import analyse
from ..output.markers import base_frame as default_base_frame
from ..output.markers import markers as marker_data
from ..model import Model, load_model
from ..model.urdf import model_from_urdf
from ..planning import plan as planner
from ..pipeline import CallQueue, calibrate_live, check_live_poses, live_answer, \
    live_parts, live_setups_of, live_verdict, write_result
from ..planning.reachable import sample_reachable
from ..bag.book import PoseList
from ..output.status import StatusText, calibrator_status, status_values
from ..poses.live_book import LiveBook, snapshot_key
from ..poses.live_params import (DEFAULT_TARGET_STD, MAX_MIN_POSES, MAX_TARGET_ACCURACY,
                                 MAX_TARGET_STD, check_min_poses, check_target_accuracy,
                                 check_target_names, check_urdf_inputs, resolve_targets)
from ..poses.live_params import parse_target_std  # noqa: F401 - tests import it from here
from .common import (NAMESPACE, QOS_LATCHED, QOS_RESULT, QOS_SERVICE, Diagnostics,
                     helper_node, model_file_problem, publishers_note, run)
from .instrument import MeasurementInbox

STATUS_NAME = 'rvcal calibrator'
STATUS_PERIOD_S = 1.0              # republished this often
STATUS_MIN_GAP_S = 0.02            # a new computation at most this often ...
STATUS_GAP_FACTOR = 3.0            # ... and at most this many times its own cost
# A capture event may come before its pose message (two topics: DDS does not order them):
# a calibration waits this long for the message before it refuses
POSE_WAIT_S = 3.0


# ===================================================================== pure checks
def pose_from_message(names, positions, joints) -> tuple[np.ndarray | None, str]:
    """
    Model joint angles (rad, model order) of a JointState, or None and why not.

    Judged by :func:`rvcal_ros.joint_check.joint_values`, as the session reader judges
    the same message: the reason is its kind and the joints it concerns
    (``missing_joint J5``).
    """
    q, check = joint_values(names, positions, joints)
    return q, check.reason


# ===================================================================== status
def status_message(model: Model, said: StatusText) -> DiagnosticArray:
    """Build the status message (diagnostic_msgs/DiagnosticArray) of what is said."""
    st = DiagnosticStatus(name=STATUS_NAME, hardware_id=model.name, message=said.message,
                          level=DiagnosticStatus.OK if said.ready else DiagnosticStatus.WARN)
    st.values = [KeyValue(key=k, value=v) for k, v in said.values]
    return DiagnosticArray(status=[st])


# ===================================================================== node
def marker_message(d: dict, stamp) -> Marker:
    """
    Make a visualization_msgs/Marker from plain data.

    The data is what :func:`rvcal_ros.output.markers.markers` gives.
    """
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
    from std_msgs.msg import ColorRGBA, Header
    m = Marker(header=Header(frame_id=d['header']['frame_id'], stamp=stamp), ns=d['ns'],
               id=int(d['id']), type=int(d['type']), action=int(d['action']))
    pose = d['pose']
    m.pose = Pose(position=Point(**pose['position']), orientation=Quaternion(
        **pose['orientation']))
    m.scale = Vector3(**d['scale'])
    m.color = ColorRGBA(**d['color'])
    m.points = [Point(**pt) for pt in d.get('points', [])]
    m.colors = [ColorRGBA(**c) for c in d.get('colors', [])]
    m.text = d.get('text', '')
    m.lifetime = Duration(sec=0, nanosec=0)
    m.frame_locked = bool(d.get('frame_locked', False))
    return m


def markers_array(model: Model, q: np.ndarray, S: np.ndarray, values: dict, frame_id: str,
                  stamp) -> MarkerArray:
    """
    Return the live picture in ``frame_id``: pivots, bar spheres, ball centres, next target.

    The captured ball centres coloured by residual; ``values`` the status values (its
    ``next_target``).
    """
    nxt = values.get('next_target')
    data = marker_data(model, q, S, next_q=None if nxt is None else model.q_from_file(nxt),
                       next_setup=int(S[-1]) if len(S) else 0, frame_id=frame_id)
    return MarkerArray(markers=[marker_message(d, stamp) for d in data])


def inputs_node(owner: Node, on_pose, on_event) -> Node:
    """
    Return the calibrator's subscriptions, a helper node for an executor of their own.

    ``<owner>_inputs``, free of the global --ros-args (launch_ros's ``-r __node:=`` would
    give it the owner's name); the owner resolves the topics, its remaps included.
    """
    node = helper_node(owner, 'inputs')
    node.create_subscription(JointState, owner.resolve_topic_name('poses'), on_pose,
                             QOS_LATCHED)
    node.create_subscription(String, owner.resolve_topic_name('events'), on_event,
                             QOS_LATCHED)
    return node


# ===================================================================== parameters
def _declare(node: Node, name: str, default, description: str, **descriptor):
    """Declare one parameter (ParameterError if its value is invalid); its value."""
    try:
        node.declare_parameter(name, default, ParameterDescriptor(
            description=description, **descriptor))
    except InvalidParameterValueException as e:
        why = str(e.args[0] if e.args else e).split('Reason: ', 1)[-1]
        why = why.removesuffix(f': {name}')
        raise ParameterError(f'parameter {name} is invalid: {why}') from None
    except InvalidParameterTypeException as e:
        raise ParameterError(f'parameter {name}: wrong type ({e})') from None
    return node.get_parameter(name).value


def declare_parameters(node: Node) -> None:
    """
    Declare the calibrator's parameters (validated) and set what they give the node.

    ``model``, ``urdf_template``, ``log_dir``, ``units``, ``target_accuracy``,
    ``base_frame``, ``targets``, ``min_poses_param``.
    """
    model_file = _declare(node, 'model_file', '', 'path of the robot model YAML '
                          '(read at start); empty: build the model from the '
                          'latched /robot_description (urdf_base, urdf_tip, ball, '
                          'pivot, bar_length)', read_only=True)
    urdf = {k: _declare(node, k, default, text, read_only=True, dynamic_typing=True)
            for k, default, text in (
                ('urdf_base', '', 'base link of the chain in /robot_description'),
                ('urdf_tip', '', 'tip link of the chain in /robot_description'),
                ('ball', [0.0, 0.0, 0.0], 'ball centre E in the tip link frame [mm]'),
                ('pivot', [0.0, 0.0, 0.0], 'ball centre D in the base link frame [mm]'),
                ('bar_length', 0.0, 'bar length centre to centre [mm]'),
                ('robot_description_timeout_s', 30.0,
                 'seconds to wait for /robot_description at start'))}
    node.urdf_template = None      # the URDF the calibrated one is written into
    if isinstance(model_file, str) and model_file:
        if model_file_problem(model_file):
            raise ParameterError(f'parameter model_file={model_file!r} is invalid: '
                                 f'{model_file_problem(model_file)}')
        node.model = load_model(model_file)
    elif urdf['urdf_base'] and urdf['urdf_tip']:
        node.model, node.urdf_template = model_from_description(node, urdf)
    else:
        raise ParameterError('model_file is required (-p model_file:=MODEL.yaml), or '
                             'urdf_base and urdf_tip to build the model from '
                             '/robot_description')
    if not node.model.free:
        raise ParameterError(f'model {node.model.name} frees no parameter')
    log_dir = _declare(node, 'log_dir', 'sessions', 'folder the result YAML files are '
                       'written into (read at start)', read_only=True)
    if not isinstance(log_dir, str) or not log_dir or Path(log_dir).is_file():
        raise ParameterError(f'parameter log_dir={log_dir!r} is invalid: a folder path')
    node.log_dir = Path(log_dir)
    node.units = {n: 'deg' if node.model.is_angle(n) else 'mm' for n in node.model.free}
    _declare(node, 'target_std', DEFAULT_TARGET_STD,
             'target 1-sigma (deg or mm) of every free parameter without a '
             'target_std.<name> of its own; status says ready once every '
             'predicted std is below its target',
             dynamic_typing=True, floating_point_range=[FloatingPointRange(
                 from_value=1e-9, to_value=MAX_TARGET_STD, step=0.0)])
    for name in node.model.free:
        _declare(node, f'target_std.{name}', 0.0,
                 f'target 1-sigma of {name} [{node.units[name]}] (0: target_std)',
                 dynamic_typing=True, floating_point_range=[FloatingPointRange(
                     from_value=0.0, to_value=MAX_TARGET_STD, step=0.0)])
    overrides = getattr(node, '_parameter_overrides', {})   # rclpy keeps them here
    check_target_names(overrides, node.model.free, node.model.name)
    _declare(node, 'min_poses', 0, 'poses before the std is predicted (0: number of '
             'identifiable parameters + 1)', integer_range=[IntegerRange(
                 from_value=0, to_value=MAX_MIN_POSES, step=1)])
    node.target_accuracy = float(_declare(
        node, 'target_accuracy', DEFAULT_TARGET_MM, 'target predicted distance error [mm] '
        '(1 sigma between two ball centres, RMS over the captured poses): status is '
        'not ready until the calibration meets it', dynamic_typing=True,
        floating_point_range=[FloatingPointRange(from_value=1e-6,
                                                 to_value=MAX_TARGET_ACCURACY,
                                                 step=0.0)]))
    node.base_frame = _declare(node, 'base_frame', default_base_frame(node.model),
                               'frame of /rvcal/markers: the model\'s base frame',
                               read_only=True)
    if not isinstance(node.base_frame, str) or not node.base_frame:
        raise ParameterError('parameter base_frame must be a frame name')
    node.targets = targets_of(node, {})
    node.min_poses_param = min_poses_of(node, {})


def model_from_description(node: Node, p: dict) -> tuple[Model, str]:
    """
    Return the model of the latched /robot_description's chain.

    The topic is robot_state_publisher's: remap ``-r /robot_description:=...``.
    """
    from rclpy.wait_for_message import wait_for_message
    check_urdf_inputs(p)
    bar, timeout = p['bar_length'], p['robot_description_timeout_s']
    topic = node.resolve_topic_name('/robot_description')
    ok, msg = wait_for_message(String, node, topic, qos_profile=QOS_RESULT,
                               time_to_wait=float(timeout))
    if not ok:
        seen = publishers_note(node, topic, 'std_msgs/msg/String', QOS_RESULT)
        raise ParameterError(f'no URDF on {topic} within {float(timeout):g} s ('
                             + (seen or 'is robot_state_publisher running?') + ')')
    model = model_from_urdf(msg.data, p['urdf_base'], p['urdf_tip'],
                            [float(x) for x in p['ball']], [float(x) for x in p['pivot']],
                            float(bar), source=topic)
    node.get_logger().info(f'model {model.name} built from {topic}: chain '
                           f'{p["urdf_base"]} -> {p["urdf_tip"]}, '
                           f'{len(model.free)} free parameters')
    return model, msg.data


def _values(node: Node, changes: dict) -> dict:
    """Return the target and min_poses values, ``changes`` applied."""
    keys = ['target_std', 'min_poses'] + [f'target_std.{n}' for n in node.model.free]
    out = {k: node.get_parameter(k).value for k in keys}
    out.update(changes)
    return out


def targets_of(node: Node, changes: dict) -> dict[str, float]:
    """Return the targets the parameters give, ``changes`` applied."""
    v = _values(node, changes)
    default = v['target_std']
    per_name = {n: v[f'target_std.{n}'] for n in node.model.free}
    targets = resolve_targets(default, per_name, node.model.free)
    if isinstance(default, str):
        node.get_logger().warning(
            'target_std as a YAML map in a string is deprecated and will be dropped: '
            'give target_std one number and each parameter its own double, e.g. '
            '-p target_std.J2.a:=0.02')
    return targets


def min_poses_of(node: Node, changes: dict) -> int:
    """Return the min_poses the parameters give, ``changes`` applied."""
    return check_min_poses(_values(node, changes)['min_poses'])


class CalibrateCalls:
    """
    The calibrate service's calls, queued and calibrated one at a time by a thread.

    Calls are queued, never refused as busy: one that comes while a calibration runs
    waits for it. If the pose list is then still the one that calibration used, the
    call gets its answer (the reply says so); otherwise one new calibration answers
    every call that waited (:class:`rvcal_ros.pipeline.CallQueue`). ``calibrate(snap)``
    gives (success, the one-line answer) of a snapshot (:meth:`snapshot`).
    """

    def __init__(self, node: Node, live: LiveBook, target, calibrate, quit_event):
        self.node, self.live, self.target, self.calibrate = node, live, target, calibrate
        self.quit = quit_event
        self.calls = CallQueue()
        self.thread = threading.Thread(target=self._loop, daemon=True,
                                       name='calibrator calibrations')

    def start(self) -> None:
        """Start the calibration thread."""
        self.thread.start()

    def stop(self) -> None:
        """Tell the thread to answer the waiting calls (shutting down) and end."""
        self.calls.close()

    def join(self, timeout: float) -> None:
        """Wait for the thread (a calibration in progress finishes)."""
        self.thread.join(timeout)

    async def on_calibrate(self, request, response):
        """Queue the call for the calibration thread and answer with what it says."""
        try:
            future = Future(executor=self.node.executor)
            self.calls.put(future)
            response.success, response.message = await future
        except Exception as e:  # noqa: BLE001 - a bug: answer, log, keep serving
            response.success = False
            response.message = f'internal error: {type(e).__name__}: {e} (see the log)'
            self.node.get_logger().error(
                f'calibrate failed (a bug):\n{traceback.format_exc()}')
        return response

    def _loop(self) -> None:
        """Run the calibrations the calls ask for, one at a time (a thread)."""
        while True:
            batch, closed = self.calls.take()
            if closed or self.quit.is_set():
                break
            try:
                snap = self._snapshot_received()
                during, answer, batch = self.calls.shared(batch, snap[0])
                self._answer(during, answer)
                if batch:
                    self._answer(batch, self.calls.run(snap[0], lambda: self.calibrate(snap)))
            except Exception as e:  # noqa: BLE001 - a bug: answer, log, keep serving
                self.node.get_logger().error(
                    f'calibrate failed (a bug):\n{traceback.format_exc()}')
                self._answer(batch, (False, f'internal error: {type(e).__name__}: {e} (see '
                                            'the log)'))
        self._answer(batch, (False, 'the calibrator is shutting down; nothing calibrated'))

    def _answer(self, calls: list, answer: tuple[bool, str]) -> None:
        for _, future in calls:
            if not future.done():
                future.set_result(answer)
        executor = self.node.executor
        if calls and executor is not None:
            executor.wake()                 # the waiting coroutines resume

    def snapshot(self) -> tuple:
        """Return (key, pose list, usable poses, their setups, target) of the session."""
        poses, q, frames = self.live.current()
        target = self.target()
        return snapshot_key(poses, frames, target), poses, q, frames, target

    def _snapshot_received(self) -> tuple:
        """
        Return a snapshot once the pose messages and capture events agree (POSE_WAIT_S).

        :meth:`rvcal_ros.poses.live_book.LiveBook.awaiting` says what is waited for (a
        pose message no event names after that long is from a publisher without events:
        its poses are used in arrival order).
        """
        called = time.monotonic()
        deadline = called + POSE_WAIT_S
        while True:
            snap = self.snapshot()
            if not self.live.awaiting(snap[1], called - POSE_WAIT_S) \
                    or time.monotonic() > deadline \
                    or self.quit.wait(0.05):
                return snap


class Calibrator(Node):
    def __init__(self):
        super().__init__('calibrator', namespace=NAMESPACE)
        self.lock = threading.Lock()            # targets, last calibration (held briefly)
        self._wake = threading.Event()          # the poses (or targets) changed
        self._quit = threading.Event()
        self.estimated: list[str] = []
        try:
            declare_parameters(self)
        except InvalidParameterTypeException as e:
            raise ParameterError(str(e).split(':')[0]) from None
        self._own_set = threading.local()      # set while the node publishes a result
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._setup()

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate run-time changes; ``calibrated.*`` only from the node itself."""
        changes = {p.name: p.value for p in params}
        if any(k.startswith('calibrated.') for k in changes) \
                and not getattr(self._own_set, 'active', False):
            return SetParametersResult(successful=False, reason=(
                'calibrated.* are outputs: read-only, set by the calibrator after each '
                'calibration'))
        retarget = any(k == 'min_poses' or k == 'target_std' or k.startswith('target_std.')
                       for k in changes)
        try:                                    # all of them or none
            accuracy = (check_target_accuracy(changes['target_accuracy'])
                        if 'target_accuracy' in changes else None)
            targets, min_poses = ((targets_of(self, changes), min_poses_of(self, changes))
                                  if retarget else (None, None))
        except ParameterError as e:
            return SetParametersResult(successful=False, reason=str(e))
        with self.lock:
            if accuracy is not None:
                self.target_accuracy = accuracy
            if retarget:
                self.targets, self.min_poses_param = targets, min_poses
                self.min_poses = min_poses or len(self.estimated) + 1
        self._wake.set()
        return SetParametersResult(successful=True)

    # ----- setup --------------------------------------------------------------------
    def _setup(self) -> None:
        # the identifiable set on a generic pose set: what the session can reach
        rng = np.random.default_rng(12345)
        self.reachable = sample_reachable(self.model, 200, rng)
        generic = analyse(self.model, self.reachable[:60])
        self.estimated, self.held = generic.estimated, generic.held
        self.min_poses = self.min_poses_param or len(self.estimated) + 1
        self.plan = planner
        # candidates sampled once: keeps next_targets a millisecond call
        self.candidates = planner.prepare_candidates(self.model, self.reachable)

        self.live = LiveBook(self.model.n_joints)   # the pose messages and capture events
        self.inbox = None                       # the measurements (below), if any
        self.last: tuple | None = None          # (pose ordinals, verdict dict)
        # (cache key, values, message): always a complete one, replaced whole (the timer
        # and the status thread read it while a calibration asks for a redraw)
        self.status: tuple | None = None
        self._drawn = 0                         # bumped when the markers must be redrawn
        self.calls = CalibrateCalls(self, self.live, self._target, self._run_calibration,
                                    self._quit)
        self.pub_result = self.create_publisher(String, 'calibration', QOS_RESULT)
        self.pub_urdf = self.create_publisher(String, 'robot_description', QOS_RESULT)
        self.pub_markers = self.create_publisher(MarkerArray, 'markers', QOS_RESULT)
        self.display = self.model               # the model markers draw (last calibrated)
        self.diagnostics = Diagnostics(self, also='status')    # /diagnostics and status
        # a coroutine per call, answered by the calibration thread: no executor thread is
        # held while a call waits, so the status and parameters keep answering
        self.create_service(Trigger, 'calibrate', self.calls.on_calibrate,
                            qos_profile=QOS_SERVICE, callback_group=ReentrantCallbackGroup())
        self._publishing = threading.Lock()
        self._compute_status()
        self._publish_status()
        self.create_timer(STATUS_PERIOD_S, self._on_timer,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.inputs = inputs_node(self, self._on_pose, self._on_event)
        # an instrument that measures: /rvcal/measurements, paired by stamp (instrument.py)
        self.inbox = (MeasurementInbox(self, self.inputs, self.model, self._wake.set)
                      if measurement_of(self.model).value_names else None)
        self.side_nodes = [self.inputs]         # common.run spins it on its own executor
        self.status_thread = threading.Thread(target=self._status_loop, daemon=True,
                                              name='calibrator status')
        self.status_thread.start()
        self.calls.start()
        self.get_logger().info(
            f'model {self.model.name}: {len(self.estimated)} identifiable of '
            f'{len(self.model.free)} free'
            + (f' (held {", ".join(self.held)})' if self.held else '')
            + f'; std predicted from {self.min_poses} poses')

    def close(self) -> None:
        """Stop the status thread; let a calibration in progress finish."""
        self._quit.set()
        self._wake.set()
        self.calls.stop()
        self.status_thread.join(10.0)
        self.calls.join(60.0)

    # ----- inputs -------------------------------------------------------------------
    def _on_pose(self, msg: JointState) -> None:
        # its setup is judged with the pose list's (live_setups), as the session reader does
        q, why = pose_from_message(msg.name, msg.position, self.model.joint_names)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if q is None:
            self.get_logger().warning(f'pose message skipped: {why} (joints '
                                      f'{list(msg.name)})', throttle_duration_sec=5.0)
        self.live.add_pose(q, stamp, why, msg.header.frame_id)
        self._wake.set()

    def _on_event(self, msg: String) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            event = None
        if not isinstance(event, dict):
            self.get_logger().warning(f'event ignored (not a JSON object): {msg.data!r}',
                                      throttle_duration_sec=5.0)
            return
        self.live.add_event(event)
        self._wake.set()

    # ----- status -------------------------------------------------------------------
    def _status_loop(self) -> None:
        """
        Compute and publish the status when the poses change.

        What arrives meanwhile is coalesced: a new computation at most every
        STATUS_GAP_FACTOR times the CPU the last took.
        """
        next_ok = 0.0
        while not self._quit.is_set():
            if not self._wake.wait(STATUS_PERIOD_S):
                continue
            delay = next_ok - time.monotonic()
            if delay > 0 and self._quit.wait(delay):
                return
            if self._quit.is_set():
                return
            self._wake.clear()
            try:
                t0 = time.thread_time()         # its CPU, not its wait for the GIL
                self._compute_status()
                cost = time.thread_time() - t0
                self._publish_status()
            except Exception:  # noqa: BLE001 - a bug: log it, keep the node serving
                if self._quit.is_set() or not self.context.ok():
                    return
                cost = STATUS_PERIOD_S
                self.get_logger().error(f'status failed:\n{traceback.format_exc()}')
            next_ok = time.monotonic() + max(STATUS_MIN_GAP_S, STATUS_GAP_FACTOR * cost)

    def _compute_status(self) -> None:
        """Compute the status message from one consistent snapshot of the book."""
        poses, q, frames, counts = self.live.current_counted()
        held = self.live.held_out(poses)    # a ball-bar's new pivot: its verify captures
        with self.lock:
            targets, min_poses = dict(self.targets), self.min_poses
            target_acc, last, display = self.target_accuracy, self.last, self.display
            drawn = self._drawn
        # the session too: the events that name it may come after the poses, and the
        # setup problem's words name it
        key = (poses.session, tuple(poses.ordinals), tuple(frames), tuple(held),
               tuple(sorted(targets.items())), min_poses, target_acc, drawn)
        status = self.status                    # read once: replaced whole, never None'd
        if status is not None and status[0] == key:
            values, refusal = status[1]         # same poses: only the counts moved
        else:
            q, S, refusal = live_setups_of(self.model, poses.session, q, frames, held)
            values = status_values(self.model, q, self.estimated, targets, min_poses,
                                   self.reachable, self.plan, self.candidates, S,
                                   target_acc)
            if refusal:
                values['ready'] = False
            # the live picture (latched) in base_frame: markers_array
            self.pub_markers.publish(markers_array(display, q, S, values, self.base_frame,
                                                   self.get_clock().now().to_msg()))
        last = last[1] if last is not None and last[0] == tuple(poses.ordinals) else None
        said = calibrator_status(self.model, values, self.held, targets, poses, target_acc,
                                 last, refusal, counts,
                                 None if self.inbox is None else self.inbox.count())
        self.status = (key, (values, refusal), status_message(self.model, said))

    def _publish_status(self) -> None:
        status = self.status
        with self._publishing:
            self.diagnostics.publish(status[2].status)

    def _on_timer(self) -> None:
        """Republish every STATUS_PERIOD_S (and wake the executor: see main)."""
        try:
            self._publish_status()
        except Exception:  # noqa: BLE001 - a bug: log it, never let it stop the executor
            if self.context.ok():
                self.get_logger().error(f'status failed (a bug):\n{traceback.format_exc()}',
                                        throttle_duration_sec=10.0)

    # ----- calibrate ----------------------------------------------------------------
    def _target(self) -> float:
        with self.lock:
            return self.target_accuracy

    def _run_calibration(self, snap: tuple) -> tuple[bool, str]:
        """Calibrate a snapshot: (success, the one-line answer); log it."""
        try:
            message = self._calibrate(*snap[1:])
            self.get_logger().info(f'calibrated: {message}')
            return True, message
        except RvcalError as e:         # bad or degenerate input: its one line
            message = ' '.join(str(e).split())
            self.get_logger().warning(f'calibrate refused: {message}')
            return False, message
        except Exception as e:  # noqa: BLE001 - a bug: answer, log, keep serving
            first = ' '.join(str(e).split())
            self.get_logger().error(f'calibrate failed (a bug):\n{traceback.format_exc()}')
            return False, f'internal error: {type(e).__name__}: {first} (see the log)'

    def _calibrate(self, poses: PoseList, q: np.ndarray, frames: list[str],
                   target: float) -> str:
        """
        Calibrate a pose list; publish, set and write only a sound result.

        :func:`rvcal_ros.pipeline.calibrate_live`: as ``rvcal calibrate
        --allow-missing-setups`` calibrates the session's log.
        """
        check_live_poses(poses, len(q), POSE_WAIT_S, lambda: publishers_note(
            self, self.resolve_topic_name('poses'), 'sensor_msgs/msg/JointState',
            QOS_LATCHED))
        done = calibrate_live(self.model, poses.session, poses.size,
                              self._measured_part(poses, q, frames), target,
                              self.urdf_template, self._advice_failed)
        self._publish_calibration(done, poses)
        return live_answer(done.report, done.skipped, poses.session, self._write(done.text),
                           done.urdf_note)

    def _publish_calibration(self, done, poses: PoseList) -> None:
        """Publish a sound calibration (result, URDF, parameters); remember its verdict."""
        if done.urdf_note:
            self.get_logger().warning(done.urdf_note[2:])
        if self._quit.is_set():
            raise CalibrationError('the calibrator is shutting down; nothing published')
        self.pub_result.publish(String(data=done.text))
        if done.urdf is not None:
            self.pub_urdf.publish(String(data=done.urdf))
        self._set_calibrated(done.calibrated)
        with self.lock:
            self.last = (tuple(poses.ordinals), live_verdict(done.report, done.verify_plan))
            self.display = done.calibrated
            self._drawn += 1                    # redraw the markers with the calibration
        self._wake.set()

    def _write(self, text: str) -> str:
        """Write the result file; return the answer's '; result PATH' (or why not)."""
        try:
            # the wall clock, as the session folders: the node clock follows /clock
            # under use_sim_time (a result of 1970 after a simulation's 10 s)
            path = write_result(self.log_dir, self.model.name, text, time.time())
            return f'; result {path}'
        except OSError as e:
            self.get_logger().error(f'cannot write the result file: {e}')
            return f'; result NOT written: {e}'

    def _measured_part(self, poses: PoseList, q: np.ndarray, frames: list[str]) -> dict:
        """
        Split a pose list into the poses to fit and the ``role: verify`` ones (live_parts).

        With an instrument that measures, each gets its measured values from
        ``/rvcal/measurements`` by stamp (a pose waits for its measurement, then the
        calibration is refused).
        """
        stamps, got, roles = self.live.received(poses)
        positions = list(poses.positions)
        V, twice = None, ()
        if self.inbox is not None:
            V, twice = self.inbox.values_for(stamps, got, positions, self._quit)
        return live_parts(q, frames, positions, poses.skipped, stamps, roles, V, twice)

    def _advice_failed(self) -> None:
        """Log a bug in the planner (planning/placements.py); the node keeps serving."""
        self.get_logger().error(f'advice failed:\n{traceback.format_exc()}')

    def _set_calibrated(self, calibrated: Model) -> None:
        """Declare (first time) or update every ``calibrated.<name>``, all at once."""
        values = {f'calibrated.{n}': float(calibrated.get(n)) for n in self.model.free}
        self._own_set.active = True
        try:
            if self.has_parameter(next(iter(values))):
                result = self.set_parameters_atomically(
                    [Parameter(k, Parameter.Type.DOUBLE, v) for k, v in values.items()])
                if not result.successful:
                    raise RuntimeError(f'calibrated.* not set: {result.reason}')
            else:
                self.declare_parameters('', [
                    (k, v, ParameterDescriptor(
                        description=f'calibrated {n} [{self.units[n]}] from the last '
                                    f'calibration (read-only: set by the calibrator)'))
                    for (k, v), n in zip(values.items(), self.model.free)])
        finally:
            self._own_set.active = False


# ===================================================================== main
def main(args: list[str] | None = None) -> int:
    """
    Spin the node (multi-threaded) and its inputs (single-threaded, own thread).

    :func:`rvcal_ros.nodes.common.run`: on SIGINT/SIGTERM both executors are shut down
    and their threads joined, :meth:`Calibrator.close` stops the status thread and lets
    a calibration in progress finish, then the nodes are destroyed.
    """
    return run(Calibrator, args, threads=3, name='rvcal_calibrator')


if __name__ == '__main__':
    raise SystemExit(main())
