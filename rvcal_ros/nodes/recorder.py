"""Recorder node: captures still poses of a hand-guided arm and logs the session (MCAP).

Node ``/rvcal/recorder`` (``Node('recorder', namespace='rvcal')``). Names:

- subscribes ``/joint_states`` (absolute, as robot drivers publish it; remap with
  ``--ros-args -r /joint_states:=/my_arm/joint_states``) and ``calibration``
  (-> ``/rvcal/calibration``, the calibrator's latched result, logged only);
- offers services ``capture``, ``discard_last``, ``reset`` (std_srvs/Trigger) and
  publishes ``poses`` (JointState, rad, model joint order, reliable + transient_local),
  ``events`` (String JSON, reliable + transient_local) and ``status``
  (DiagnosticArray, 1 Hz). These are relative: ``-r __ns:=/cell2`` moves them to
  ``/cell2/capture`` ... while ``/joint_states`` stays put.

Every received JointState is logged with its exact wire bytes (raw subscription) into
``log_dir/<YYYYmmdd-HHMMSS>_<robot>/`` (a rosbag2 bag folder, never overwritten); the
topics are recorded under their resolved names. A capture reply is sent only after its
pose and event are flushed to disk (fsync). ``reset`` ends the session file and starts a
new one. The JointState callback only decodes, maps by name into a fixed-size numpy ring
and appends to the log: memory does not grow with session length.

The JointState subscription belongs to a helper node in the same process,
``/rvcal/recorder_stream``, spun by its own single-threaded executor: rclpy's
MultiThreadedExecutor (which the services need, so that a capture can wait while samples
keep arriving) costs about 1 ms of CPU per message and loses half of a 1 kHz stream.
Global remaps (``-r /joint_states:=...``, ``-r __ns:=...``) apply to both nodes; don't
use ``-r __node:=`` (it would give both the same name).
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..bag import JOINT_STATE, STRING, SessionWriter
from ..cdr import CdrError, decode_joint_state, encode_joint_state, encode_string
from ..model import load_model
from ..poses import window_motion
from .common import (LATCHED_DEPTH, NAMESPACE, QOS_LATCHED, QOS_RESULT, QOS_STATUS,
                     QOS_STREAM, ParameterError, declare, run)

DEG = math.pi / 180.0
MAX_RATE_HZ = 2000.0          # ring capacity = ring_s * this
# the default service queue (depth 10) drops requests of a burst while captures wait
QOS_SERVICE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
MALFORMED_KINDS = ('undecodable', 'length_mismatch', 'nan', 'unknown_names_only',
                   'missing_joint')


class Ring:
    """Fixed-size ring of (header stamp ns, model joint positions rad)."""

    def __init__(self, capacity: int, n_joints: int):
        self.t = np.zeros(capacity, dtype=np.int64)
        self.q = np.zeros((capacity, n_joints), dtype=np.float64)
        self.next = 0
        self.size = 0

    def push(self, t_ns: int, q: np.ndarray) -> None:
        k = self.next
        self.t[k] = t_ns
        self.q[k] = q
        self.next = (k + 1) % len(self.t)
        if self.size < len(self.t):
            self.size += 1

    def window(self, since_ns: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Samples with t >= since_ns (oldest first) and the oldest time held."""
        if self.size == 0:
            return self.t[:0], self.q[:0], 0
        order = (np.arange(self.size) + (self.next - self.size)) % len(self.t)
        t = self.t[order]
        keep = t >= since_ns
        return t[keep].copy(), self.q[order[keep]], int(t[0])


def session_folder(log_dir: str | Path, robot: str, now: float | None = None) -> Path:
    """``log_dir/<YYYYmmdd-HHMMSS>_<robot>``, with ``_2``, ``_3``... if it exists."""
    stamp = time.strftime('%Y%m%d-%H%M%S', time.localtime(now))
    safe = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in robot) or 'robot'
    base = Path(log_dir) / f'{stamp}_{safe}'
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f'{base.name}_{n}')
    return path


class Refusal(Exception):
    """A capture that cannot be made; ``wait`` when waiting may help (arm moving)."""

    def __init__(self, message: str, wait: bool = False):
        super().__init__(message)
        self.wait = wait


class Recorder(Node):
    def __init__(self):
        super().__init__('recorder', namespace=NAMESPACE)
        pos = lambda v: v > 0  # noqa: E731
        model_file = declare(self, 'model_file', '', 'path of the robot model YAML (required)',
                             lambda v: bool(v) and Path(v).is_file(), 'an existing model file')
        self.log_dir = declare(self, 'log_dir', 'sessions', 'folder for session logs',
                               lambda v: bool(v), 'a non-empty path')
        self.window_s = declare(self, 'still_window_s', 0.5,
                                'capture: seconds the arm must have been still', pos)
        self.tol_deg = declare(self, 'still_tolerance_deg', 0.1,
                               'capture: max peak-to-peak of every joint over the window',
                               pos)
        self.timeout_s = declare(self, 'still_timeout_s', 0.0,
                                 'capture: seconds to wait for the arm to settle (0: refuse)',
                                 lambda v: v >= 0)
        self.stale_s = declare(self, 'stale_s', 0.5,
                               'capture: refuse when the newest sample is older', pos)
        ring_s = declare(self, 'ring_s', 10.0, 'seconds of samples kept in memory',
                         lambda v: v > self.window_s, 'more than still_window_s')
        self.model = load_model(model_file)
        self.model_yaml = Path(model_file).read_text(encoding='utf-8')
        self.names = list(self.model.joint_names)
        self.ring = Ring(max(int(ring_s * MAX_RATE_HZ), 100), len(self.names))

        self._lock = threading.Lock()          # ring, writer, counters (held briefly)
        self._capture_lock = threading.Lock()  # serialises capture/discard/reset
        self._layout: tuple | None = None      # (names tuple, index array or None, kind)
        self.malformed = dict.fromkeys(MALFORMED_KINDS, 0)
        self._bad_t = dict.fromkeys(MALFORMED_KINDS, 0)   # last time of each kind
        self._bad_why = dict.fromkeys(MALFORMED_KINDS, '')
        self._last_msg_ns = 0
        self._last_stamp = 0
        self._received = 0
        self._rate_mark = (time.monotonic(), 0)
        self.rate_hz = 0.0
        self.poses: list[np.ndarray] = []
        self.last_refusal = ''
        self.writer: SessionWriter | None = None
        self._sync_fd: int | None = None

        services = ReentrantCallbackGroup()
        # the kHz stream: a helper node in this process with its own single-threaded
        # executor (common.run spins side_nodes); the services must not wait behind it
        self.stream_node = Node('recorder_stream', namespace=NAMESPACE, context=self.context)
        self.side_nodes = [self.stream_node]
        self.sub = self.stream_node.create_subscription(
            JointState, '/joint_states', self._on_joint_state, QOS_STREAM, raw=True)
        self.cal_sub = self.create_subscription(String, 'calibration', self._on_calibration,
                                                QOS_RESULT, raw=True,
                                                callback_group=MutuallyExclusiveCallbackGroup())
        self.pose_pub = self.create_publisher(JointState, 'poses', QOS_LATCHED)
        self.event_pub = self.create_publisher(String, 'events', QOS_LATCHED)
        self.status_pub = self.create_publisher(DiagnosticArray, 'status', QOS_STATUS)
        self.topics = {'joint_states': self.sub.topic_name, 'poses': self.pose_pub.topic_name,
                       'events': self.event_pub.topic_name,
                       'calibration': self.cal_sub.topic_name}
        self._open_session()
        for name, cb in (('capture', self._srv_capture), ('discard_last', self._srv_discard),
                         ('reset', self._srv_reset)):
            self.create_service(Trigger, name, cb, qos_profile=QOS_SERVICE,
                                callback_group=services)
        self.create_timer(1.0, self._publish_status,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info(
            f'recording {self.topics["joint_states"]} for {self.model.name} '
            f'({", ".join(self.names)}) into {self.session_path}; still: '
            f'{self.tol_deg:g} deg over {self.window_s:g} s, wait {self.timeout_s:g} s, '
            f'stale {self.stale_s:g} s')

    # ------------------------------------------------------------------ session log
    def _open_session(self) -> None:
        path = session_folder(self.log_dir, self.model.name)
        try:
            writer = SessionWriter(path, metadata={'rvcal_model': {'yaml': self.model_yaml}})
        except OSError as exc:
            raise ParameterError(f'log_dir {self.log_dir!r}: cannot start a session: '
                                 f'{exc}') from None
        writer.add_topic(self.topics['joint_states'], JOINT_STATE, 'reliable_volatile',
                         QOS_STREAM.depth)
        writer.add_topic(self.topics['poses'], JOINT_STATE, 'reliable_transient_local',
                         LATCHED_DEPTH)
        writer.add_topic(self.topics['events'], STRING, 'reliable_transient_local',
                         LATCHED_DEPTH)
        writer.add_topic(self.topics['calibration'], STRING, 'reliable_transient_local', 1)
        writer.flush(durable=True)
        self.session_path = path
        self.writer = writer
        if self._sync_fd is not None:
            os.close(self._sync_fd)
        # fsync through our own descriptor, outside the lock the JointState callback takes
        self._sync_fd = os.open(writer.file, os.O_RDONLY)

    def close(self) -> None:
        """Finish the session file (called on shutdown)."""
        with self._lock:
            writer, self.writer = self.writer, None
            if writer is not None:
                writer.close()
                os.close(self._sync_fd)
                self._sync_fd = None
                print(f'[rvcal.recorder] session log finished: {self.session_path}',
                      file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ hot path
    def _on_joint_state(self, data: bytes) -> None:
        now = time.time_ns()
        try:
            msg = decode_joint_state(data)
        except CdrError as exc:
            self._malformed('undecodable', now, str(exc))
            stamp = now
            q = None
        else:
            stamp = msg.stamp_ns or now
            q = self._map(msg, now)
        with self._lock:
            if self.writer is not None:
                self.writer.write(self.topics['joint_states'], data, now, stamp)
            self._received += 1
            self._last_msg_ns = now
            if q is not None:
                if stamp < self._last_stamp:   # time went back (driver restart, replay loop)
                    self.ring.size = 0
                self._last_stamp = stamp
                self.ring.push(stamp, q)

    def _map(self, msg, now: int) -> np.ndarray | None:
        """Model-joint positions of a decoded message, or None (counted as malformed)."""
        layout = self._layout
        if layout is None or layout[0] != msg.names:
            index = [msg.names.index(j) if j in msg.names else -1 for j in self.names]
            missing = [j for j, i in zip(self.names, index) if i < 0]
            if len(missing) == len(self.names):
                kind, why = 'unknown_names_only', f'no model joint among {list(msg.names)}'
            elif missing:
                kind, why = 'missing_joint', f'lacks model joint {", ".join(missing)}'
            else:
                kind, why = None, ''
            layout = self._layout = (msg.names, np.array(index), kind, why)
        _, index, kind, why = layout
        if kind is not None:
            self._malformed(kind, now, why)
            return None
        if len(msg.position) != len(msg.names):
            self._malformed('length_mismatch', now, f'{len(msg.names)} names but '
                            f'{len(msg.position)} positions')
            return None
        q = msg.position[index]
        if not np.isfinite(q).all():
            bad = [j for j, v in zip(self.names, q) if not np.isfinite(v)]
            self._malformed('nan', now, f'non-finite position of {", ".join(bad)}')
            return None
        return q

    def _malformed(self, kind: str, now: int, why: str) -> None:
        self.malformed[kind] += 1
        self._bad_t[kind] = now
        self._bad_why[kind] = why
        if self.malformed[kind] == 1:
            self.get_logger().warning(f'malformed JointState on {self.topics["joint_states"]}'
                                      f' ({kind}): {why}; counting further ones silently')

    def _on_calibration(self, data: bytes) -> None:
        now = time.time_ns()
        with self._lock:
            if self.writer is not None:
                self.writer.write(self.topics['calibration'], data, now, now)
                self.writer.flush()

    # ------------------------------------------------------------------ capture
    def _check(self) -> tuple[np.ndarray, int, int]:
        """(mean positions rad, samples, time ns) of a still window, or raise Refusal."""
        now = time.time_ns()
        window_ns = int(self.window_s * 1e9)
        with self._lock:
            # the window is timed by the header stamps (immune to delivery jitter)
            newest = self._last_stamp
            t, q, oldest = self.ring.window(newest - window_ns)
            last_msg, received = self._last_msg_ns, self._received
            bad = {k: (self._bad_t[k], self._bad_why[k]) for k in MALFORMED_KINDS}
        topic = self.topics['joint_states']
        if received == 0:
            raise Refusal(f'no data yet: no JointState received on {topic}')
        age = (now - last_msg) / 1e9
        if age > self.stale_s:
            raise Refusal(f'data is stale: last JointState on {topic} {age:.2f} s ago '
                          f'(stale_s {self.stale_s:g})')
        # messages naming none of the model joints (a gripper) are ignored here
        for kind in ('missing_joint', 'nan', 'length_mismatch', 'undecodable'):
            t_bad, why = bad[kind]
            if t_bad >= now - window_ns:
                raise Refusal(f'JointState on {topic} {why} (within the last '
                              f'{self.window_s:g} s)')
        if len(t) == 0 and bad['unknown_names_only'][0] >= now - window_ns:
            raise Refusal(f'JointState on {topic} has {bad["unknown_names_only"][1]}')
        if len(t) == 0 or oldest > newest - window_ns:
            have = 0.0 if len(t) == 0 else (newest - oldest) / 1e9
            raise Refusal(f'only {have:.2f} s of data, need {self.window_s:g} s', wait=True)
        ptp = np.degrees(window_motion(q))          # the same test as offline extraction
        j = int(np.argmax(ptp))
        if ptp[j] > self.tol_deg:
            raise Refusal(f'{self.names[j]} moved {ptp[j]:.2f} deg in the last '
                          f'{self.window_s:g} s (tolerance {self.tol_deg:g})', wait=True)
        return q.mean(axis=0), len(t), now

    def _srv_capture(self, request, response):
        with self._capture_lock:
            deadline = time.monotonic() + self.timeout_s
            while True:
                try:
                    mean, k, now = self._check()
                    break
                except Refusal as r:
                    if r.wait and time.monotonic() < deadline:
                        time.sleep(0.02)
                        continue
                    response.success, response.message = False, str(r)
                    self.last_refusal = str(r)
                    return response
            index = len(self.poses)
            deg = {n: round(float(v) / DEG, 6) for n, v in zip(self.names, mean)}
            pose = encode_joint_state(now, self.names, mean)
            event = encode_string(json.dumps({'event': 'capture', 'index': index,
                                              'positions_deg': deg, 'samples': k,
                                              'time_ns': now}))
            try:
                self._log_and_publish(now, pose, event)
            except Exception as exc:  # noqa: BLE001 - the disk said no: nothing captured
                response.success, response.message = False, f'log write failed: {exc}'
                self.last_refusal = response.message
                return response
            self.poses.append(mean)
            angles = ' '.join(f'{n}={v:.3f}' for n, v in deg.items())
            response.success = True
            response.message = f'pose {index} captured: {angles} deg ({k} samples)'
            return response

    def _log_and_publish(self, now: int, pose: bytes | None, event: bytes) -> None:
        """Write pose/event to the log, flush to disk (fsync), then publish them."""
        with self._lock:
            if self.writer is None:
                raise RuntimeError('the recorder is shutting down')
            if pose is not None:
                self.writer.write(self.topics['poses'], pose, now, now)
            self.writer.write(self.topics['events'], event, now, now)
            self.writer.flush()                 # into the OS: survives a SIGKILL
            fd = self._sync_fd
        os.fsync(fd)                            # onto the disk: survives a power loss
        if pose is not None:
            self.pose_pub.publish(pose)
        self.event_pub.publish(event)

    def _srv_discard(self, request, response):
        with self._capture_lock:
            if not self.poses:
                response.success, response.message = False, 'no pose to discard'
                return response
            index = len(self.poses) - 1
            now = time.time_ns()
            self._log_and_publish(now, None, encode_string(
                json.dumps({'event': 'discard', 'index': index, 'time_ns': now})))
            self.poses.pop()
            response.success = True
            response.message = f'pose {index} discarded; {len(self.poses)} poses left'
            return response

    def _srv_reset(self, request, response):
        with self._capture_lock:
            now = time.time_ns()
            n = len(self.poses)
            self._log_and_publish(now, None, encode_string(
                json.dumps({'event': 'reset', 'time_ns': now})))
            old = self.session_path
            with self._lock:
                self.writer.close()
                self.writer = None
                self._open_session()
            self.poses.clear()
            self.last_refusal = ''
            response.success = True
            response.message = (f'session reset: {n} poses dropped; {old} finished, '
                                f'new session {self.session_path}')
            return response

    # ------------------------------------------------------------------ status
    def _publish_status(self) -> None:
        t, received = time.monotonic(), self._received
        t0, n0 = self._rate_mark
        self.rate_hz = (received - n0) / max(t - t0, 1e-9)
        self._rate_mark = (t, received)
        with self._lock:
            if self.writer is not None:
                self.writer.flush()       # a killed session keeps all but the last second
        n_bad = sum(self.malformed.values())
        level = DiagnosticStatus.OK if self.rate_hz > 0 and not n_bad else DiagnosticStatus.WARN
        values = {'sample_rate_hz': f'{self.rate_hz:.1f}', 'poses': str(len(self.poses)),
                  'messages_received': str(received), 'last_refusal': self.last_refusal,
                  'log_path': str(self.session_path),
                  **{f'malformed.{k}': str(v) for k, v in self.malformed.items()}}
        status = DiagnosticStatus(
            level=level, name=self.get_fully_qualified_name(), hardware_id=self.model.name,
            message=(f'{len(self.poses)} poses, {self.rate_hz:.0f} Hz'
                     + (f', {n_bad} malformed' if n_bad else '')),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(msg)


def main(args=None) -> int:
    return run(Recorder, args, threads=4)


if __name__ == '__main__':
    raise SystemExit(main())
