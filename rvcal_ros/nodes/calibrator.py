"""Calibrator node /rvcal/calibrator: captured poses in, calibrated parameters out.

A thin adapter over :func:`rvcal_ros.estimation.calibrate.calibrate`:

- the pose list is built from ``poses`` (JointState, radians) and ``events`` (JSON
  capture / discard / reset), both latched, so a calibrator started late still gets the
  whole session; pose index = position in that list;
- ``calibrate`` (Trigger) runs the engine in its own callback group (the multi-threaded
  executor keeps taking poses meanwhile); on success it publishes the result file's YAML
  on ``calibration`` (latched), sets ``calibrated.<name>`` parameters and writes
  ``<YYYYmmdd-HHMMSS>_<robot>_result.yaml`` into ``log_dir``;
- ``status`` (DiagnosticArray): poses, coverage, predicted std of every free parameter
  (Cramér-Rao at the nominal model), ``ready`` once each is below its ``target_std``, and
  the planner's next target and the joint ranges still uncovered (:mod:`rvcal_ros.planning.plan`).

Run: ``rvcal_calibrator --ros-args -p model_file:=config/rv3aj_paper.yaml``.
"""
from __future__ import annotations

import json
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml
from rclpy._rclpy_pybind11 import RCLError
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..estimation.calibrate import CalibrationError, calibrate, cramer_rao_std
from ..estimation.identifiability import analyse
from ..planning import plan as planner
from ..model import Model, load_model
from ..posebook import PoseBook
from ..planning.reachable import sample_reachable
from ..result import result_yaml
from .common import (NAMESPACE, QOS_LATCHED, QOS_RESULT, QOS_STATUS, ParameterError,
                     declare, run)

DEFAULT_TARGET_STD = 0.05          # deg or mm, per free parameter
STATUS_NAME = 'rvcal calibrator'
STATUS_PERIOD_S = 1.0


# ===================================================================== parameters
def parse_target_std(value, free: list[str]) -> dict[str, float]:
    """One number for every free parameter, or a YAML/JSON map name -> value."""
    if isinstance(value, bool):
        raise ParameterError('target_std must be a number or a map name: value')
    if isinstance(value, (int, float)):
        table = {'default': value}
    elif isinstance(value, str):
        try:
            table = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ParameterError(f'target_std {value!r} is neither a number nor a '
                                 f'YAML/JSON map name: value') from None
        if isinstance(table, (int, float)) and not isinstance(table, bool):
            table = {'default': table}
        if not isinstance(table, dict):
            raise ParameterError(f'target_std {value!r} must be a number or a map '
                                 f'name: value')
    else:
        raise ParameterError(f'target_std must be a number or a map name: value, '
                             f'got {value!r}')
    unknown = [k for k in table if k != 'default' and k not in free]
    if unknown:
        raise ParameterError(f'target_std names {unknown[0]!r}, which is not a free '
                             f'parameter of the model')
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) \
                or not math.isfinite(v) or v <= 0:
            raise ParameterError(f'target_std for {k} must be a positive number, '
                                 f'got {v!r}')
    default = float(table.get('default', DEFAULT_TARGET_STD))
    return {n: float(table.get(n, default)) for n in free}


# ===================================================================== status
def status_values(model: Model, q: np.ndarray, estimated: list[str],
                  targets: dict[str, float], min_poses: int,
                  reachable: np.ndarray | None = None, plan=None,
                  candidates=None) -> dict:
    """The live picture as a dict (the status message is built from it)."""
    n = len(q)
    out = {'poses': n, 'min_poses': min_poses, 'ranges': {}, 'std': {}, 'ready': False,
           'next_target': None, 'uncovered': None}
    for j, name in enumerate(model.joint_names):
        out['ranges'][name] = ((float(np.degrees(q[:, j].min())),
                                float(np.degrees(q[:, j].max()))) if n else None)
    std = {}
    if n >= min_poses and estimated:
        ident = analyse(model, q)
        if ident.estimated == estimated:
            std = cramer_rao_std(model, q, estimated)
    out['std'] = {k: std.get(k) for k in model.free}
    out['ready'] = bool(std) and all(std[k] < targets[k] for k in estimated)
    if plan is not None:
        out['next_target'], out['uncovered'] = _plan_values(model, q, reachable, plan,
                                                            candidates)
    return out


def _plan_values(model, q, reachable, plan, candidates):
    """Best next target (deg) and per-joint uncovered ranges, from the planner."""
    t = plan.next_targets(model, q, 1, np.random.default_rng(len(q)),
                          candidates=candidates if candidates is not None else reachable)
    t = np.asarray(t, dtype=float).reshape(-1, model.n_joints)
    target = [float(x) for x in np.degrees(t[0])] if len(t) else None
    uncovered = plan.uncovered_ranges(model, q, reachable) if reachable is not None else None
    return target, uncovered


def status_message(model: Model, values: dict, held: list[str],
                   targets: dict[str, float]) -> DiagnosticArray:
    st = DiagnosticStatus(name=STATUS_NAME, hardware_id=model.name)
    n, ready = values['poses'], values['ready']
    st.level = DiagnosticStatus.OK if ready else DiagnosticStatus.WARN
    if ready:
        st.message = f'ready: {n} poses, every predicted std below its target'
    elif n < values['min_poses']:
        st.message = f'collecting: {n} poses, at least {values["min_poses"]} needed'
    else:
        st.message = f'collecting: {n} poses, predicted std not yet below target'
    kv = [('poses', str(n)), ('min_poses', str(values['min_poses'])),
          ('ready', 'true' if ready else 'false')]
    for j, r in values['ranges'].items():
        kv.append((f'range_deg.{j}', 'n/a' if r is None else f'{r[0]:.2f} .. {r[1]:.2f}'))
    for name, s in values['std'].items():
        unit = 'deg' if model.is_angle(name) else 'mm'
        if name in held:
            text = 'held'
        elif s is None:
            text = 'n/a'
        else:
            text = f'{s:.4g} {unit} (target {targets[name]:g})'
        kv.append((f'std.{name}', text))
    if values['next_target'] is not None:
        kv.append(('next_target_deg', ' '.join(
            f'{j}={a:.1f}' for j, a in zip(model.joint_names, values['next_target']))))
    if values['uncovered'] is not None:
        for j, ranges in _as_dict(model, values['uncovered']).items():
            kv.append((f'uncovered_deg.{j}', _ranges_text(ranges)))
    st.values = [KeyValue(key=k, value=v) for k, v in kv]
    return DiagnosticArray(status=[st])


def _as_dict(model: Model, uncovered) -> dict:
    if isinstance(uncovered, dict):
        return uncovered
    return dict(zip(model.joint_names, uncovered))


def _ranges_text(ranges) -> str:
    try:
        parts = [f'{float(a):.1f} .. {float(b):.1f}' for a, b in ranges]
    except (TypeError, ValueError):
        return str(ranges)
    return ', '.join(parts) or 'none'


# ===================================================================== node
def result_path(log_dir: Path, robot: str) -> Path:
    stamp = time.strftime('%Y%m%d-%H%M%S')
    path = log_dir / f'{stamp}_{robot}_result.yaml'
    k = 1
    while path.exists():
        path = log_dir / f'{stamp}_{robot}_result_{k}.yaml'
        k += 1
    return path


class Calibrator(Node):
    def __init__(self):
        super().__init__('calibrator', namespace=NAMESPACE)
        try:
            self._declare_parameters()
        except InvalidParameterTypeException as e:
            raise ParameterError(str(e).split(':')[0]) from None
        self._setup()

    def _declare_parameters(self) -> None:
        model_file = declare(self, 'model_file', '', 'path of the robot model YAML',
                             lambda v: isinstance(v, str) and v != '',
                             'model_file is required (-p model_file:=MODEL.yaml)')
        self.model = load_model(model_file)
        if not self.model.free:
            raise ParameterError(f'model {model_file} frees no parameter')
        log_dir = declare(self, 'log_dir', 'sessions',
                          'folder the result YAML files are written into',
                          lambda v: isinstance(v, str) and v != '' and not Path(v).is_file(),
                          'log_dir must be a folder path')
        self.log_dir = Path(log_dir)
        self.declare_parameter('target_std', DEFAULT_TARGET_STD, ParameterDescriptor(
            description='target 1-sigma of every free parameter (deg or mm): one value, '
                        'or a YAML/JSON map name: value', dynamic_typing=True))
        self.targets = parse_target_std(self.get_parameter('target_std').value,
                                        self.model.free)
        self.min_poses = declare(self, 'min_poses', 0,
                                 'poses before the std is predicted (0: identifiable + 1)',
                                 lambda v: isinstance(v, int) and not isinstance(v, bool)
                                 and v >= 0, 'min_poses must be an integer >= 0')

    def _setup(self) -> None:
        # the identifiable set on a generic pose set: what the session can reach
        rng = np.random.default_rng(12345)
        self.reachable = sample_reachable(self.model, 200, rng)
        generic = analyse(self.model, self.reachable[:60])
        self.estimated, self.held = generic.estimated, generic.held
        self.min_poses = self.min_poses or len(self.estimated) + 1
        self.plan = planner
        # candidates sampled once: keeps next_targets a millisecond call
        self.candidates = planner.prepare_candidates(self.model, self.reachable)

        self.book = PoseBook()
        self.lock = threading.Lock()
        self.status = None
        self.bad_poses = 0
        topics = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointState, 'poses', self._on_pose, QOS_LATCHED,
                                 callback_group=topics)
        self.create_subscription(String, 'events', self._on_event, QOS_LATCHED,
                                 callback_group=topics)
        self.pub_result = self.create_publisher(String, 'calibration', QOS_RESULT)
        self.pub_status = self.create_publisher(DiagnosticArray, 'status', QOS_STATUS)
        self.create_service(Trigger, 'calibrate', self._on_calibrate,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(STATUS_PERIOD_S, self._on_timer, callback_group=topics)
        self._update_status()
        self.get_logger().info(
            f'model {self.model.name}: {len(self.estimated)} identifiable of '
            f'{len(self.model.free)} free'
            + (f' (held {", ".join(self.held)})' if self.held else '')
            + f'; std predicted from {self.min_poses} poses')

    # ----- inputs -------------------------------------------------------------------
    def _on_pose(self, msg: JointState) -> None:
        names = list(msg.name)
        q = None
        try:
            if len(msg.position) != len(names):
                raise ValueError('names and positions differ in length')
            q = np.array([msg.position[names.index(j)] for j in self.model.joint_names])
            if not np.all(np.isfinite(q)):
                raise ValueError('NaN joint angle')
        except ValueError as e:
            q = None
            self.bad_poses += 1
            self.get_logger().warning(f'pose message ignored: {e} (joints {names})')
        with self.lock:
            self.book.add_pose(q)
        self._update_status()

    def _on_event(self, msg: String) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            event = None
        if not isinstance(event, dict):
            self.get_logger().warning(f'event ignored (not a JSON object): {msg.data!r}')
            return
        with self.lock:
            self.book.add_event(event)
        self._update_status()

    def poses(self) -> np.ndarray:
        with self.lock:
            q = self.book.current()
        return np.array(q, dtype=float).reshape(-1, self.model.n_joints)

    # ----- status -------------------------------------------------------------------
    def _update_status(self) -> None:
        q = self.poses()
        if self.status is not None and len(q) == self.status[0] \
                and np.array_equal(q, self.status[1]):
            self._publish_status()          # same poses: only the message counts moved
            return
        values = status_values(self.model, q, self.estimated, self.targets,
                               self.min_poses, self.reachable, self.plan, self.candidates)
        msg = status_message(self.model, values, self.held, self.targets)
        self.status = (len(q), q, msg)
        self._publish_status()

    def _publish_status(self) -> None:
        msg = self.status[2]
        with self.lock:
            counts = [('pose_messages', len(self.book.poses)),
                      ('event_messages', len(self.book.events)),
                      ('bad_pose_messages', self.bad_poses)]
        st = msg.status[0]
        st.values = [v for v in st.values if not v.key.endswith('_messages')] \
            + [KeyValue(key=k, value=str(v)) for k, v in counts]
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_status.publish(msg)

    def _on_timer(self) -> None:
        if self.status is not None:
            self._publish_status()

    # ----- calibrate ----------------------------------------------------------------
    def _on_calibrate(self, request, response):
        q = self.poses()
        try:
            res = calibrate(self.model, q)
        except CalibrationError as e:
            response.success, response.message = False, str(e)
            self.get_logger().warning(f'calibrate refused: {e}')
            return response
        except Exception as e:      # a bug or a numerical failure: answer, do not die
            response.success = False
            response.message = f'calibration failed: {type(e).__name__}: {e}'
            self.get_logger().error(response.message)
            return response
        text = result_yaml(res, q)
        self.pub_result.publish(String(data=text))
        self._set_parameters(res.calibrated)
        where = ''
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            path = result_path(self.log_dir, self.model.name)
            with open(path, 'x') as f:
                f.write(text)
            where = f'; result {path}'
        except OSError as e:
            where = f'; result NOT written: {e}'
            self.get_logger().error(f'cannot write the result file: {e}')
        response.success = True
        response.message = res.summary_line() + where
        self.get_logger().info(f'calibrated: {response.message}')
        return response

    def _set_parameters(self, calibrated: Model) -> None:
        for name in self.model.free:
            key = f'calibrated.{name}'
            value = float(calibrated.get(name))
            if self.has_parameter(key):
                self.set_parameters([Parameter(key, Parameter.Type.DOUBLE, value)])
            else:
                unit = 'deg' if self.model.is_angle(name) else 'mm'
                self.declare_parameter(key, value, ParameterDescriptor(
                    description=f'calibrated {name} [{unit}] from the last calibration'))


def main(args: list[str] | None = None) -> int:
    try:
        return run(Calibrator, args, threads=3)
    except RCLError as e:          # unparsable --ros-args: one line, exit 2
        print(f'rvcal_calibrator: error: {str(e).split(", at ")[0]}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
