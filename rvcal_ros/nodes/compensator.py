"""
Compensator node /rvcal/compensator: trajectories planned with the nominal model, corrected.

More in docs/modules.md, ``rvcal_ros/nodes/compensator.py``.
"""
from __future__ import annotations

import math

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..compensation.solve import (MAX_CORRECTION_DEG, MAX_RATE_GAIN, TOLERANCE_DEG,
                                  TOLERANCE_MM, compensate_path)
from ..errors import CompensationError, ParameterError, RvcalError
from ..output.result import result_models
from ..yamlfile import load_yaml
from .common import (NAMESPACE, QOS_RESULT, Diagnostics, declare, diagnostic_status,
                     publishers_note, run)

QOS_TRAJECTORY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
STATUS_PERIOD_S = 1.0
OK, WARN, ERROR = b'\x00', b'\x01', b'\x02'


def trajectory_arrays(msg, joint_names: list[str]):
    """
    Return (columns of the model's joints in msg, q, velocities, accelerations).

    q etc. are (N, J) in the model's joint order; velocities/accelerations None when no
    point has them. Refuses a malformed trajectory, naming what is wrong.
    """
    names = list(msg.joint_names)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise CompensationError(f'joint {dup!r} is named twice')
    missing = [j for j in joint_names if j not in names]
    if missing:
        near = next((n for n in names if n.strip() == missing[0]), None)
        raise CompensationError(f'model joint {missing[0]!r} is not in the trajectory '
                                f'(joints: {", ".join(names) or "none"})'
                                + (f'; {near!r} has spaces' if near is not None else ''))
    cols = [names.index(j) for j in joint_names]
    rows = {'positions': [], 'velocities': [], 'accelerations': []}
    for i, p in enumerate(msg.points):
        for field, out in rows.items():
            values = list(getattr(p, field))
            if field != 'positions' and not values:
                out.append(None)
                continue
            if len(values) != len(names):
                raise CompensationError(f'point {i}: {len(values)} {field} for {len(names)} '
                                        f'joints')
            picked = [values[c] for c in cols]
            if not all(math.isfinite(v) for v in picked):
                raise CompensationError(f'point {i}: a {field[:-1]} of a model joint is not '
                                        f'finite')
            out.append(picked)

    def stacked(field):
        vals = rows[field]
        if all(v is None for v in vals):
            return None
        if any(v is None for v in vals):
            raise CompensationError(f'some points have {field} and others not')
        return np.array(vals, dtype=float)
    return cols, np.array(rows['positions'], dtype=float), stacked('velocities'), \
        stacked('accelerations')


def corrected_message(msg, cols, path) -> JointTrajectory:
    """Return msg with the model joints' positions (and rates) replaced by the path's."""
    out = JointTrajectory(header=msg.header, joint_names=list(msg.joint_names))
    for i, p in enumerate(msg.points):
        q = list(p.positions)
        v, a = list(p.velocities), list(p.accelerations)
        for k, c in enumerate(cols):
            q[c] = float(path.comp.q[i, k])
            if v and path.velocities is not None:
                v[c] = float(path.velocities[i, k])
            if a and path.accelerations is not None:
                a[c] = float(path.accelerations[i, k])
        out.points.append(JointTrajectoryPoint(positions=q, velocities=v, accelerations=a,
                                               effort=list(p.effort),
                                               time_from_start=p.time_from_start))
    return out


class Compensator(Node):
    # its private names (``~/...``): a remap of them that a shell expanded is given back
    PRIVATE_NAMES = ('trajectory_in', 'trajectory_out')

    def __init__(self):
        super().__init__('compensator', namespace=NAMESPACE)
        ro = {'read_only': True}
        self.tcp = self._declare_tcp()
        self.position_only = declare(self, 'position_only', False,
                                     'match the tool point only, not the tip orientation',
                                     **ro)
        positive = {'check': lambda v: v > 0, 'why': 'a positive number', **ro}
        self.options = {
            'tolerance_mm': declare(self, 'tolerance_mm', TOLERANCE_MM,
                                    'position error allowed after compensation [mm]',
                                    **positive),
            'tolerance_deg': declare(self, 'tolerance_deg', TOLERANCE_DEG,
                                     'orientation error allowed after compensation, arms of '
                                     'six or more joints [deg]', **positive),
            'max_correction_deg': declare(self, 'max_correction_deg', MAX_CORRECTION_DEG,
                                          'refuse a point whose correction is larger [deg; '
                                          'mm for a prismatic joint]', **positive),
        }
        self.max_rate_gain = declare(self, 'max_rate_gain', MAX_RATE_GAIN,
                                     'refuse a point where the correction changes faster '
                                     'than this many times the planned joints (near a '
                                     'singularity)', **positive)
        self.models = None               # (calibrated, nominal) of the latest calibration
        self.calibration_error = ''      # why the latest calibration cannot be used
        self.counts = {'received': 0, 'published': 0, 'withheld': 0}
        self.last = ''                   # what happened to the last trajectory
        self.current = ''                # the same, until the calibration changes
        self.last_level = WARN
        self.pub = self.create_publisher(JointTrajectory, '~/trajectory_out', QOS_TRAJECTORY)
        self.create_subscription(String, 'calibration', self._on_calibration, QOS_RESULT)
        self.create_subscription(JointTrajectory, '~/trajectory_in', self._on_trajectory,
                                 QOS_TRAJECTORY)
        self.diagnostics = Diagnostics(self)
        self.create_timer(STATUS_PERIOD_S, self._publish_status)
        self._publish_status()
        self.get_logger().info(
            f'compensating {self.resolve_topic_name("~/trajectory_in")} -> '
            f'{self.resolve_topic_name("~/trajectory_out")} with the calibration on '
            f'{self.resolve_topic_name("calibration")}')

    def _declare_tcp(self):
        desc = ParameterDescriptor(
            description="tool point in the tip frame [mm] as [x, y, z]; '' (default): the "
                        "calibration's ball centre", read_only=True, dynamic_typing=True)
        try:
            value = self.declare_parameter('tcp', '', desc).value
        except InvalidParameterTypeException as e:
            raise ParameterError(f'parameter tcp: wrong type ({e})') from None
        if value in ('', None):
            return None
        try:
            vals = [float(x) for x in value]
        except (TypeError, ValueError):
            vals = []
        if isinstance(value, str) or len(vals) != 3 or not all(map(math.isfinite, vals)):
            raise ParameterError(f'parameter tcp={value!r} is invalid: three numbers '
                                 f'[x, y, z] (mm), or \'\' for the ball centre')
        return vals

    # ----- inputs ---------------------------------------------------------------------
    def _on_calibration(self, msg) -> None:
        try:
            data = load_yaml(msg.data)
            if not isinstance(data, dict) or 'rvcal_result' not in data:
                raise RvcalError('not a calibration result (no rvcal_result)')
            self.models = result_models(data, 'calibration')
            self.calibration_error = ''
            cal = self.models[0]
            self.get_logger().info(f'calibration of {cal.name} received '
                                   f'({len(data.get("parameters") or {})} free parameters)')
        except Exception as e:           # noqa: BLE001 - any bad message is refused
            self.models = None
            self.calibration_error = str(e).splitlines()[0] if str(e) else type(e).__name__
            self.get_logger().error(f'calibration refused: {self.calibration_error}; '
                                    f'trajectories are withheld until a usable one arrives')
        self.current = ''                # a new calibration: the state starts over
        self._publish_status()

    def _on_trajectory(self, msg) -> None:
        self.counts['received'] += 1
        n = len(msg.points)
        try:
            if n == 0:
                self.pub.publish(msg)
                self._done(OK, 'an empty trajectory (stop) passed on as it came')
                return
            if self.models is None:
                raise CompensationError(
                    f'the latest calibration on {self.resolve_topic_name("calibration")} '
                    f'cannot be used ({self.calibration_error})' if self.calibration_error
                    else f'no calibration on {self.resolve_topic_name("calibration")} yet')
            calibrated, nominal = self.models
            cols, q, v, a = trajectory_arrays(msg, calibrated.joint_names)
            path = compensate_path(calibrated, nominal, q, v, a, tcp=self.tcp,
                                   orientation=not self.position_only,
                                   max_rate_gain=self.max_rate_gain, **self.options)
            if path.comp.failed:
                raise CompensationError(path.comp.refusal(what='point'))
            self.pub.publish(corrected_message(msg, cols, path))
            worst = float(np.max(path.comp.error_mm))
            before = float(np.max(path.comp.nominal_error_mm))
            self._done(OK, f'trajectory of {n} points compensated (tool error up to '
                           f'{before:.3g} mm uncompensated, {worst:.2g} mm after)')
        except RvcalError as e:
            self.counts['withheld'] += 1
            self._done(ERROR, f'trajectory of {n} points withheld: {e}')

    def _done(self, level: bytes, text: str) -> None:
        if level == OK:
            self.counts['published'] += 1
            self.get_logger().info(text)
        else:
            self.get_logger().error(text)
        self.last = self.current = text
        self.last_level = level
        self._publish_status()

    # ----- status ---------------------------------------------------------------------
    def _publish_status(self) -> None:
        if self.current:
            level, message = self.last_level, self.current
        elif self.models is None:
            level = ERROR if self.calibration_error else WARN
            message = (f'the latest calibration cannot be used ({self.calibration_error}): '
                       f'trajectories will be withheld' if self.calibration_error else
                       'no calibration yet: trajectories will be withheld')
        else:
            level, message = OK, 'calibration received, waiting for a trajectory'
        if self.models is None and not self.calibration_error:
            # a publisher DDS does not match (a volatile one) would otherwise go unsaid
            seen = publishers_note(self, self.resolve_topic_name('calibration'),
                                   'std_msgs/msg/String', QOS_RESULT, none_ok=True)
            message += f' ({seen})' if seen else ''
        inputs = publishers_note(self, self.resolve_topic_name('~/trajectory_in'),
                                 'trajectory_msgs/msg/JointTrajectory', QOS_TRAJECTORY,
                                 none_ok=True)
        cal = self.models[0].name if self.models else 'none'
        values = {'calibration': cal, 'calibration_error': self.calibration_error or '-',
                  'tcp': 'ball centre' if self.tcp is None else ','.join(map(str, self.tcp)),
                  'orientation': 'no' if self.position_only else 'yes', **self.counts,
                  'last_trajectory': self.last or '-', 'trajectory_in': inputs or 'ok'}
        self.diagnostics.publish([diagnostic_status(self.get_fully_qualified_name(), level,
                                                    message, values, cal)])


def main(args: list[str] | None = None) -> int:
    return run(Compensator, args, threads=1, name='rvcal_compensator')


if __name__ == '__main__':
    raise SystemExit(main())
