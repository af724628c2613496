"""
Simulated arm: a stand-in robot for the demo and the tests.

More in docs/modules.md, ``rvcal_ros/nodes/sim_arm.py``.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Int32, String

from ..bag.cdr import encode_joint_state
from ..measurement import measurement_of
from ..model import load_model
from ..simulate import Unmodelled, parse_bent_link, simulate_session
from ..errors import ParameterError, SimulationError
from .common import (NAMESPACE, QOS_STREAM, RCLError, Spec, declare, declare_spec,
                     message_class, model_file_problem, run, validate_parameters)

QOS_STATE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _bent_problem(value: str) -> str:
    """Return why a bent_link parameter cannot be read ('' when it can)."""
    try:
        parse_bent_link(value)
    except SimulationError as exc:
        return str(exc)
    return ''


class SimArm(Node):
    def __init__(self):
        super().__init__('sim_arm', namespace=NAMESPACE)
        ro = {'read_only': True}
        model_file = declare(self, 'model_file', '', 'path of the robot model YAML (required)',
                             lambda v: not model_file_problem(v), model_file_problem,
                             **ro)
        rate = declare(self, 'rate_hz', 250.0, 'JointState publish rate (Hz)',
                       lambda v: v > 0, 'a positive rate', high=5000.0, **ro)
        n_poses = declare(self, 'n_poses', 50, 'number of still holds', low=1, high=100000,
                          **ro)
        seed = declare(self, 'seed', 0, 'random seed of the true robot and the path', **ro)
        hold_s = declare(self, 'hold_s', 2.0, 'seconds of each still hold',
                         lambda v: v > 0, 'a positive duration', high=3600.0, **ro)
        speed = declare(self, 'speed_deg_s', 60.0, 'joint speed of the moves (deg/s)',
                        lambda v: v > 0, 'a positive speed', high=3600.0, **ro)
        truth_out = declare(self, 'truth_out', '', "write the true model YAML here ('': no)",
                            **ro)
        self.loop = declare(self, 'loop', True, 'start over at the end of the session', **ro)
        backlash = declare(self, 'backlash_deg', 0.0,
                           'gear backlash of every revolute joint (deg): the link lags its '
                           'encoder by half of it in the direction the joint last moved',
                           lambda v: v >= 0, 'a backlash >= 0', high=10.0, **ro)
        compliance = declare(self, 'compliance', 0.0,
                             'compliance under gravity of every revolute joint, deg/(N m)',
                             lambda v: v >= 0, 'a compliance >= 0', high=10.0, **ro)
        bent_deg = declare(self, 'bent_link_deg', 0.0,
                           'a bent link the model has no parameter for: a twist (deg) of the '
                           'middle joint about its y axis (dh/mdh beta, when not free)',
                           low=-10.0, high=10.0, **ro)
        bent = declare(self, 'bent_link', '',
                       "bent links as NAME=VALUE[,NAME=VALUE]: added to parameters that are "
                       "not free ('': none)", lambda v: not _bent_problem(v), _bent_problem,
                       **ro)

        model = load_model(model_file)
        deg, named = parse_bent_link(bent)
        un = Unmodelled(float(backlash), float(compliance), float(bent_deg) + deg, named)
        try:
            sim = simulate_session(model, int(n_poses), int(seed), rate_hz=float(rate),
                                   hold_s=float(hold_s), speed_deg_s=float(speed),
                                   return_to_start=bool(self.loop), unmodelled=un)
        except SimulationError as exc:
            raise ParameterError(f'parameter bent_link: {exc}') from None
        if truth_out:
            Path(truth_out).parent.mkdir(parents=True, exist_ok=True)
            Path(truth_out).write_text(sim.truth.to_yaml(), encoding='utf-8')
        self.names = list(model.joint_names)
        self.q = sim.q
        self.rate = float(rate)
        self.hold_of = np.full(len(sim.q), -1, dtype=np.int32)
        self.setup_of = np.zeros(len(sim.q), dtype=np.int32)      # this hold's or the next
        hold_setup = sim.hold_setup
        start = 0
        for h, (a, b) in enumerate(sim.holds):
            self.hold_of[a:b] = h
            self.setup_of[start:b] = hold_setup[h]
            start = b
        self.setup_of[start:] = hold_setup[0] if self.loop else hold_setup[-1]
        self.setup_names = list(model.setup_names)
        self.pub = self.create_publisher(JointState, '/joint_states', QOS_STREAM)
        self.holding_pub = self.create_publisher(Bool, 'holding', QOS_STATE)
        self.hold_pub = self.create_publisher(Int32, 'hold_index', QOS_STATE)
        self.setup_pub = self.create_publisher(String, 'hold_setup', QOS_STATE)
        self.hold = None
        self.setup = None
        self.published = 0
        self.measured = 0
        self._instrument(model, sim, int(seed))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name='sim_arm', daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'{len(sim.holds)} holds, {sim.t[-1]:.0f} s per session at {self.rate:g} Hz'
            + (f'; errors the model does not have: {un.describe()}' if un.any else '')
            + (f'; truth written to {truth_out}' if truth_out else ''))

    def _publish_loop(self) -> None:
        """Publish sample k at t0 + k / rate (wall clock); a late loop skips samples."""
        n, period = len(self.q), 1.0 / self.rate
        t0 = time.monotonic()
        while not self._stop.is_set():
            k = int((time.monotonic() - t0) * self.rate)
            i = k % n if self.loop else min(k, n - 1)
            try:
                stamp = self.get_clock().now().nanoseconds
                self.pub.publish(encode_joint_state(stamp, self.names, self.q[i]))
                self.published += 1
                hold = int(self.hold_of[i])
                setup = self.setup_names[int(self.setup_of[i])]
                if setup != self.setup:
                    self.setup = setup
                    self.setup_pub.publish(String(data=setup))
                if hold != self.hold:
                    self.hold = hold
                    self.hold_pub.publish(Int32(data=hold))
                    self.holding_pub.publish(Bool(data=hold >= 0))
                if self.meas_pub is not None and self.measure_on and \
                        k >= self._next_meas:
                    self._next_meas = k + self.meas_every
                    self._publish_measurement(i, stamp)
            except RCLError:
                if self.context.ok():
                    raise
                return                   # shutting down (signal)
            self._stop.wait(max(t0 + (k + 1) * period - time.monotonic(), 0.0))

    # ------------------------------------------------------------------ instrument
    def _instrument(self, model, sim, seed: int) -> None:
        """Plan the instrument's stream (none for a fixed ball-bar)."""
        kind = measurement_of(model)
        self.kind = kind
        self.truth = sim.truth
        self.meas_pub = None
        self.measure_on = False
        self.jitter_mm = 0.0
        self._next_meas = 0
        if not kind.value_names:
            return
        specs = {s.name: s for s in (
            Spec('measurement_publish', True, 'publish the simulated instrument (false: it '
                 'stops, as a tracker that lost its target)'),
            Spec('measurement_jitter_mm', 0.0, 'make the instrument jitter: each sample off '
                 'by a uniform draw of up to this much per component (mm)', low=0.0,
                 high=1000.0),
            Spec('measurement_frame', kind.sim_frame,
                 "the instrument's frame_id (settable: a tracker re-referenced)"),
            *((Spec('tracker_moved_x_mm', 0.0, 'move the simulated tracker: its readings '
                    'shifted by this much along its x (mm)', low=-1e5, high=1e5),
               Spec('tracker_moved_yaw_deg', 0.0, 'move the simulated tracker: its readings '
                    'turned by this much about its z (deg)', low=-180.0, high=180.0))
              if kind.keys.slots == 'frame' else ()))}
        self._specs = specs
        self.measure_on = declare_spec(self, specs['measurement_publish'])
        self.jitter_mm = declare_spec(self, specs['measurement_jitter_mm'])
        ro = {'read_only': True}
        topic = declare(self, 'measurement_topic', model.measurement.topic or 'instrument',
                        "the instrument's topic (default the model's measurement.topic)",
                        lambda v: bool(v), 'a topic name', **ro)
        self.meas_frame = declare_spec(self, specs['measurement_frame'])
        self.moved = ([declare_spec(self, specs['tracker_moved_x_mm']),
                       declare_spec(self, specs['tracker_moved_yaw_deg'])]
                      if kind.keys.slots == 'frame' else [0.0, 0.0])
        noise = declare(self, 'measurement_noise_mm', float(model.measurement.sigma_mm),
                        'instrument noise of one sample, 1-sigma per component (mm)',
                        low=0.0, high=1000.0, **ro)
        rate = declare(self, 'measurement_rate_hz', min(100.0, self.rate),
                       'instrument publish rate (Hz), at most rate_hz', lambda v: v > 0,
                       'a positive rate', high=5000.0, **ro)
        self.meas_every = max(int(round(self.rate / float(rate))), 1)
        # the truth's value at the true pose of every sample (setup: the one whose loop
        # the sample is on, else the current hold's)
        on = np.asarray(sim.on_loop if sim.on_loop is not None else
                        np.zeros(len(sim.q), dtype=int))
        hold_setup = sim.hold_setup
        setups = np.zeros(len(sim.q), dtype=int)
        start = 0
        for h, (a, b) in enumerate(sim.holds):
            setups[start:b] = hold_setup[h]
            start = b
        setups[start:] = hold_setup[0]
        setups = np.where(on >= 0, on, setups)
        self.meas_values = kind.predict(sim.truth, sim.true_q, setups)       # (S, k) mm
        # a hold reads the hold's measured value (its noise drawn once, sigma_mm), as
        # offline (simulate.instrument_stream): averaging a window of samples must not
        # average the model's noise away
        for h, (a, b) in enumerate(sim.holds):
            self.meas_values[a:b] = sim.values[h]
        self.meas_noise = float(noise)
        self._meas_rng = np.random.default_rng(seed + 104729)
        self.meas_pub = self.create_publisher(message_class(kind.message_type), topic,
                                              QOS_STREAM)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params) -> SetParametersResult:
        values, why = validate_parameters(self._specs, params)
        if why:                     # none of the set applied
            return SetParametersResult(successful=False, reason=why)
        self.measure_on = values.get('measurement_publish', self.measure_on)
        self.jitter_mm = values.get('measurement_jitter_mm', self.jitter_mm)
        self.meas_frame = values.get('measurement_frame', self.meas_frame)
        self.moved = [values.get('tracker_moved_x_mm', self.moved[0]),
                      values.get('tracker_moved_yaw_deg', self.moved[1])]
        return SetParametersResult(successful=True)

    def _publish_measurement(self, i: int, stamp: int) -> None:
        """Publish the instrument's reading at sample ``i`` (noise and jitter added)."""
        rng = self._meas_rng
        v = self.kind.sample_noise(self.truth, self.meas_values[i][None], rng,
                                   self.meas_noise)[0]
        if self.jitter_mm > 0:
            v = self.kind.sample_noise(self.truth, v[None], rng, self.jitter_mm, uniform=True)[0]
        if self.moved[0] or self.moved[1]:           # the tracker moved: p' = Rz p + x
            v = self.kind.frame_moved(v, *self.moved)
        self.meas_pub.publish(self.kind.encode(int(stamp), v, self.meas_frame))
        self.measured += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def main(args=None) -> int:
    return run(SimArm, args, threads=2, name='rvcal_sim_arm')


if __name__ == '__main__':
    raise SystemExit(main())
