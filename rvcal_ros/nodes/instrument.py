"""
The recorder's instrument input: the model's ``measurement.topic``, logged and averaged.

More in docs/modules.md, ``rvcal_ros/nodes/instrument.py``.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..measurement import measurement_of
from ..poses.instrument import (DEFAULT_STILL_MM, MEASUREMENTS_TOPIC, InstrumentSamples,
                                InstrumentWindow, pair_by_stamp, wrong_type_problem)
from ..errors import CdrError, InstrumentRefusal
from .common import QOS_LATCHED, Spec, message_class

# the instrument's stream: best effort matches reliable and best-effort publishers
QOS_INSTRUMENT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                            reliability=ReliabilityPolicy.BEST_EFFORT)
GRAPH_CACHE_S = 0.2


def measurement_still_spec() -> Spec:
    """Return the recorder's ``measurement_still_mm`` parameter."""
    return Spec('measurement_still_mm', DEFAULT_STILL_MM,
                'capture: the instrument is still when its samples over the window spread '
                'less than this about their mean (RMS) and the means of the two halves of '
                'the window differ by less (mm)', low=1e-6, high=1000.0)


def role_spec() -> Spec:
    """Return the recorder's ``role`` parameter."""
    return Spec('role', 'calibrate', "what the next captures are for: 'calibrate' (used "
                "in the fit) or 'verify' (kept out of it; the calibrator reports their "
                'realised error); recorded with each capture (event)',
                lambda v: v in ('calibrate', 'verify'), "'calibrate' or 'verify'",
                constraints="'calibrate' or 'verify'")


class InstrumentInput:
    """The instrument stream of one recorder (see docs/modules.md)."""

    def __init__(self, node, stream_node, model, still_mm: float, log):
        self.node = node
        self.kind = measurement_of(model)
        self.k = self.kind.width
        self.type_name = self.kind.message_type
        self.cls = message_class(self.type_name)
        self.still_mm = still_mm           # a function: the parameter's current value
        self._log = log                    # log(topic, bytes, log time, publish time)
        self._pending: deque = deque()
        self._lock = threading.Lock()
        self.samples = InstrumentSamples(self.k, kind=self.kind)   # poses/instrument.py
        self.received = 0
        self.wrong_type = 0
        self._wrong_seen: set = set()
        self._wrong_text = ''
        self._wrong_at = -math.inf
        self.topic = node.resolve_topic_name(model.measurement.topic)
        self.sub = stream_node.create_subscription(self.cls, self.topic, self._on_message,
                                                   QOS_INSTRUMENT, raw=True)
        self.pub = node.create_publisher(self.cls, MEASUREMENTS_TOPIC, QOS_LATCHED)
        self.out_topic = self.pub.topic_name
        self.check_graph(force=True)

    def topics(self) -> list[tuple[str, str, str, int]]:
        """Return the session log's topics of the instrument: (name, type, QoS, depth)."""
        # the stream as reliable: a replay's publisher then matches any subscriber
        return [(self.topic, self.type_name, 'reliable_volatile', QOS_INSTRUMENT.depth),
                (self.out_topic, self.type_name, 'reliable_transient_local',
                 QOS_LATCHED.depth)]

    # ------------------------------------------------------------------ stream
    def _on_message(self, data: bytes) -> None:
        self._pending.append((data, time.time_ns(), time.monotonic_ns()))
        if len(self._pending) >= 50:
            self.drain()

    def drain(self) -> None:
        """Log and take in every queued message (any thread)."""
        with self._lock:
            while self._pending:
                data, now, mono = self._pending.popleft()
                self.received += 1
                try:
                    msg = self.kind.read(bytes(data))
                except CdrError:
                    self._bad('undecodable', mono, 'undecodable bytes')
                    self._log(self.topic, data, now, now)
                    continue
                stamp = msg.stamp_ns
                zero = stamp == 0
                if zero:                    # unstamped: its receive time stands in
                    stamp = now
                self._log(self.topic, data, now, stamp if stamp >= 0 else now)
                v = self.kind.values_of(msg.value)
                why = self.kind.problem(v)
                if why:
                    self._bad('nan', mono, why)
                    continue
                self.samples.push(stamp, mono, zero, v, msg.frame_id, msg.value)

    def _bad(self, kind: str, mono: int, why: str) -> None:
        if self.samples.count_bad(kind, mono):
            self.node.get_logger().warning(
                f'malformed measurement on {self.topic} ({kind}): {why}; counting further '
                'ones silently')

    # ------------------------------------------------------------------ graph
    def check_graph(self, force: bool = False) -> str:
        """Return '' or why the topic has a publisher of another type (logged, counted)."""
        t = time.monotonic()
        if not force and t - self._wrong_at < GRAPH_CACHE_S:
            return self._wrong_text
        infos = self.node.get_publishers_info_by_topic(self.topic)
        # each publisher once, by its endpoint id (its node's name may be discovered late)
        wrong = {bytes(i.endpoint_gid): (f'{i.node_namespace.rstrip("/")}/{i.node_name}',
                                         i.topic_type)
                 for i in infos if i.topic_type != self.type_name}
        text = wrong_type_problem(self.topic, {ty for _, ty in wrong.values()}, self.kind)
        if text:
            text += f' (from {", ".join(sorted({n for n, _ in wrong.values()}))})'
        for gid in wrong.keys() - self._wrong_seen:
            name, type_name = wrong[gid]
            self.wrong_type += 1
            self.node.get_logger().error(
                f'{wrong_type_problem(self.topic, [type_name], self.kind)} (from {name}): '
                'its messages are not read, and captures are refused while it publishes '
                'there')
        self._wrong_seen |= wrong.keys()
        self._wrong_text, self._wrong_at = text, t
        return text

    # ------------------------------------------------------------------ capture
    def judge(self, stamp_ns: int, window_ns: int, stale_ns: int,
              expect_frame: str | None = None) -> InstrumentWindow:
        """
        Return the instrument over the pose's window; InstrumentRefusal when unusable.

        ``expect_frame``: the instrument frame of the session's captures so far (None: no
        capture yet); a window in another frame is refused.
        """
        wrong = self.check_graph()
        if wrong:
            raise InstrumentRefusal(f'{wrong}: captures are refused while it publishes there',
                                    reason='type')
        self.drain()
        mono = time.monotonic_ns()
        with self._lock:
            return self.samples.judge(mono, stamp_ns, window_ns, stale_ns, self.still_mm(),
                                      self.topic, expect_frame)

    def message(self, w: InstrumentWindow, stamp_ns: int, setup: str) -> bytes:
        """Return the serialized ``/rvcal/measurements`` message of a capture."""
        with self._lock:
            msgs = self.samples.messages
            last = msgs[-1] if msgs else None      # its other fields go with the mean
        return self.kind.encode(stamp_ns, w.mean, setup, like=last)

    def publish(self, data: bytes) -> None:
        """Publish a capture's measurement (after it is on disk)."""
        self.pub.publish(data)

    def status(self) -> dict:
        """Return the instrument's entries of the recorder's status."""
        self.drain()
        with self._lock:
            last = self.samples.last_received()
            age = (time.monotonic_ns() - last) / 1e9 if last is not None else None
        return {'measurement.topic': self.topic, 'measurement.type': self.type_name,
                'measurement.received': str(self.received),
                'measurement.age_s': f'{age:.2f}' if age is not None else 'none',
                'measurement.wrong_type': str(self.wrong_type),
                'measurement.wrong_type_now': self.check_graph(force=True) or 'ok',
                **{f'measurement.malformed.{k}': str(n) for k, n in self.samples.bad.items()}}


# ============================================================================ calibrator
MEASUREMENT_WAIT_S = 3.0       # a pose waits this long for its measurement, then refuses


class MeasurementInbox:
    """
    The calibrator's side: ``/rvcal/measurements``, paired with the poses by stamp.

    Subscribed latched (reliable + transient_local, as published) on the calibrator's
    inputs helper node; every message kept with its stamp, value (mm), frame_id and
    receive time. :meth:`values_for` pairs a calibration's poses with them
    (:func:`rvcal_ros.poses.instrument.pair_by_stamp`). ``changed`` is called after each
    new measurement (the calibrator's wake-up: its poses' values may have come).
    """

    def __init__(self, owner, inputs, model, changed):
        self.kind = measurement_of(model)
        self.k = self.kind.width
        self.cls = message_class(self.kind.message_type)
        self._lock = threading.Lock()
        self.stamps: list[int] = []
        self.values: list[np.ndarray] = []
        self.bad = 0
        self.topic = owner.resolve_topic_name(MEASUREMENTS_TOPIC)
        self._changed = changed             # the owner's wake-up
        inputs.create_subscription(self.cls, self.topic, self._on_message, QOS_LATCHED,
                                   raw=True)

    def _on_message(self, data: bytes) -> None:
        try:
            msg = self.kind.decode(bytes(data))
        except CdrError:
            msg = None
        with self._lock:
            if msg is None or self.kind.problem(msg.value):
                self.bad += 1
                return
            stamp, v = msg.stamp_ns, msg.value
            self.stamps.append(stamp)
            self.values.append(v)
        self._changed()

    def count(self) -> int:
        with self._lock:
            return len(self.stamps)

    def values_for(self, stamps, received, positions, quit_event, wait_s=MEASUREMENT_WAIT_S):
        """
        Return (values (N, k) mm, duplicate rows) of poses with these stamps.

        ``received`` the monotonic receive time of each pose, ``positions`` its index in
        the session's pose list (for the refusal). A pose without its measurement waits
        up to ``wait_s`` after its receipt, then the calibration is refused
        (CalibrationError) as for a pose whose message has not arrived; a pose with two
        or more measurements of its stamp is a duplicate (its row NaN: the caller skips
        it, as the session reader does).
        """
        from ..errors import CalibrationError
        while True:
            with self._lock:
                ms, mv = list(self.stamps), list(self.values)
            p = pair_by_stamp(stamps, received, ms, time.monotonic(), wait_s)
            if not p.waiting or quit_event.wait(0.05):
                break
        if p.missing:
            more = f' (and {len(p.missing) - 1} more)' if len(p.missing) > 1 else ''
            raise CalibrationError(
                f'the measurement of pose {positions[p.missing[0]]}{more} has not arrived on '
                f'{self.topic} in {wait_s:g} s, though its pose has: nothing calibrated '
                '(call again; a pose whose measurement never comes was captured by a '
                'recorder without the instrument)')
        out = np.full((len(stamps), self.k), np.nan)
        for i, j in p.pairs:
            out[i] = mv[j]
        return out, list(p.duplicate)
