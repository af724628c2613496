"""
The live capture, ROS-free: the JointState intake, its ring, the pose list, the replies.

More in docs/modules.md, ``rvcal_ros/poses/capture.py``.
"""
from __future__ import annotations

import struct
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from ..bag.cdr import CdrError, encode_joint_state
from ..bag.joint_states import MessageLayout, learn_layout, match_layout
from ..bag.session_log import SessionLogDown
from ..errors import CaptureRefusal as Refusal    # the capture's refusal
from ..joint_check import REASONS as JOINT_STATE_REASONS, check_values
from ..bag.book import same_as
from .window import StillWindow, WindowRefusal, judge_window

MAX_RATE_HZ = 2000.0          # ring capacity = ring_s * this
MALFORMED_KINDS = JOINT_STATE_REASONS   # the session readers' and calibrator's reasons
# kinds that refuse captures while fresh (a message naming no model joint, e.g. a
# gripper's, is only logged)
REFUSING_KINDS = tuple(k for k in MALFORMED_KINDS if k != 'unknown_names_only')
BATCH_N = 100                 # JointStates taken in one go (see JointIntake.drain) ...
BATCH_NS = 20_000_000         # ... or after this long
TAIL_NS = 1_000_000_000     # receive time beyond two windows searched for a window's samples
MAX_LAYOUTS = 8               # name layouts remembered (arm, gripper, ...)
_STAMP = struct.Struct('<iI')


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


# ============================================================================ intake
class JointIntake:
    """
    The JointState stream of one recorder: queued bytes, layouts, ring, counters.

    ``queue`` (the stream callback's side) appends bytes with their receive times (wall
    and monotonic ns) and says when a batch is due; ``drain`` (any thread; readers call
    it first, so that they see every message received) takes the queue in one go under
    ``lock``: every message's record ``(topic, bytes, log time, publish time)`` goes to
    ``write_all`` at the end of the batch (it returns how many it could not log), its
    positions into the ring. ``warn`` gets one line for the first message of each
    malformed kind; ``bug`` the first exception of the intake (a bug), once.
    """

    def __init__(self, names: list[str], capacity: int, topic: str,
                 write_all: Callable[[list], int], warn: Callable[[str], None],
                 bug: Callable[[], None]):
        self.names = list(names)
        self.topic = topic
        self.ring = Ring(capacity, len(self.names))
        self.lock = threading.Lock()          # ring, counters (held briefly)
        self._write_all = write_all
        self._warn = warn
        self._bug = bug
        self._layouts: list[MessageLayout] = []
        self._pending: deque = deque()        # (bytes, wall ns, monotonic ns) not taken yet
        self._logged: list = []               # the records of the batch being taken
        self._drain_at = 0
        self.malformed = dict.fromkeys(MALFORMED_KINDS, 0)
        self._bad_t = dict.fromkeys(MALFORMED_KINDS, 0)   # last time (monotonic ns)
        self._bad_why = dict.fromkeys(MALFORMED_KINDS, '')
        self.last_msg_ns = 0          # monotonic ns of the last JointState of any kind
        self.last_arm_ns = 0          # ... of the last one carrying the model's joints
        self.received = 0
        self.arm_received = 0
        self._since_arm = 0           # other JointStates since the last arm sample
        self._other_why = ''
        self.unlogged = 0             # records the log could not take (under ``lock``)
        self._failed = False
        self._rate_mark = (time.monotonic(), 0, 0)

    def queue(self, data: bytes, now: int, mono: int) -> bool:
        """
        Queue one JointState; take the queue when a batch is due (True then).

        Every BATCH_N messages or BATCH_NS the queue is taken in one go.
        """
        pending = self._pending
        pending.append((data, now, mono))
        if len(pending) >= BATCH_N or mono >= self._drain_at:
            self._drain_at = mono + BATCH_NS
            self.drain()
            return True
        return False

    def drain(self) -> None:
        """
        Log and take in every queued JointState (any thread).

        Batches, because Python code run once a millisecond costs several times what
        the same code costs run over a batch (warm caches): measured in the recorder
        process at 1 kHz, 70 us per message one by one, 35 in batches of 10, 26 in
        batches of 50 (of which the MCAP write 22, 12 and 9 us).
        """
        pending, logged = self._pending, self._logged
        with self.lock:
            try:
                while pending:
                    self._take(*pending.popleft())
            except Exception:  # noqa: BLE001 - a bug: say it once, keep the stream alive
                if not self._failed:
                    self._failed = True
                    self._bug()
            if logged:                  # the batch's records in one go, in arrival order
                self.unlogged += self._write_all(logged)
                logged.clear()

    def _take(self, data: bytes, now: int, mono: int) -> None:
        """One JointState (``lock`` held): queue its record, map it, push it to the ring."""
        layout = match_layout(data, self._layouts)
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
        # logged at the end of the batch (drain). MCAP times are unsigned: a stamp
        # before 1970 (sec < 0) is logged with its receive time (the bytes keep the stamp)
        self._logged.append((self.topic, data, now, stamp if stamp >= 0 else now))
        self.received += 1
        self.last_msg_ns = mono
        if q is not None:
            # stamps that go back or jump are kept: the window judges them (poses.window)
            self.ring.push(stamp, mono, zero, q)
            self.last_arm_ns = mono
            self.arm_received += 1
            self._since_arm = 0
        else:
            self._since_arm += 1
            self._other_why = why or ''

    def _malformed(self, kind: str, mono: int, why: str) -> None:
        self.malformed[kind] += 1
        self._bad_t[kind] = mono
        self._bad_why[kind] = why
        if self.malformed[kind] == 1:
            self._warn(f'malformed JointState on {self.topic} ({kind}): {why}; counting '
                       'further ones silently')

    def rates(self, t: float) -> tuple[float, float]:
        """Return the message rates since the last call: all, arm (Hz; ``t`` monotonic s)."""
        received, arm = self.received, self.arm_received
        t0, n0, a0 = self._rate_mark
        self._rate_mark = (t, received, arm)
        return (received - n0) / max(t - t0, 1e-9), (arm - a0) / max(t - t0, 1e-9)

    def recent(self, span_ns: int) -> tuple:
        """Return (ring samples since last arm sample - ``span_ns``, last arm ns, unlogged)."""
        self.drain()
        with self.lock:
            return (self.ring.samples(self.last_arm_ns - span_ns), self.last_arm_ns,
                    self.unlogged)

    def window(self, mono: int, window_s: float, stale_s: float, tol: np.ndarray,
               joint_units, q_to_file, no_data_note: Callable[[], str]) -> StillWindow:
        """
        Return the still window of the arm data at ``mono`` (Refusal when there is none).

        Refused with no data yet (``no_data_note()``: what the graph says about the
        topic), while malformed JointStates are fresh, when the arm data is stale
        (judged from the last message carrying the model's joints), and when the window
        does (:func:`rvcal_ros.poses.window.judge_window`; ``wait``: the arm moves).
        """
        window_ns = int(window_s * 1e9)
        with self.lock:
            # the samples that can time the window and tell what its stamps do
            t, r, zero, q = self.ring.samples(self.last_arm_ns - 2 * window_ns - TAIL_NS)
            last_arm, received, arm = self.last_arm_ns, self.received, self.arm_received
            since_arm, other_why = self._since_arm, self._other_why
            bad = {k: (self._bad_t[k], self._bad_why[k]) for k in MALFORMED_KINDS}
        topic = self.topic
        if received == 0:
            why = no_data_note()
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
            return judge_window(t, r, q, zero, window_ns, tol, self.names, topic,
                                joint_units, q_to_file)
        except WindowRefusal as exc:
            raise Refusal(str(exc), wait=exc.wait) from None


# ============================================================================ poses
class CaptureBook:
    """
    The captured poses of the current session: positions, setups, repeats, instrument frame.

    ``frame``: (session, the instrument frame_id of its captures), set by the session's
    first capture with an instrument.
    """

    def __init__(self):
        self.poses: list[np.ndarray] = []
        self.setups: list[str] = []             # the setup of each
        self.repeats: dict[int, int] = {}       # pose index -> the earlier pose it repeats
        self.frame: tuple[str, str] | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def instrument_frame(self, session: str) -> str | None:
        """Return the instrument frame of this session's captures (None: none held)."""
        frame = self.frame
        if not self.poses or frame is None or frame[0] != session:
            return None                   # the first capture (or all discarded) sets it
        return frame[1]

    def add(self, mean: np.ndarray, setup: str, tol, q_to_file) -> str:
        """
        Keep a captured pose; return '' or the warning that it repeats an earlier one.

        The same hold twice: the same joints at the same placement (another setup's
        pivot makes it another pose); kept: a warning, not a refusal.
        """
        index = len(self.poses)
        here = [i for i, s in enumerate(self.setups) if s == setup]
        same = same_as([self.poses[i] for i in here], mean, tol, q_to_file)
        same = None if same is None else here[same]
        self.poses.append(mean)
        self.setups.append(setup)
        if same is None:
            return ''
        self.repeats[index] = same
        return (f'; warning: same as pose {same} (every joint within the still '
                'tolerance: the same hold captured twice? discard_last drops it)')

    def discard(self) -> None:
        """Drop the last pose."""
        self.poses.pop()
        self.setups.pop()
        self.repeats.pop(len(self.poses), None)

    def clear(self) -> None:
        self.poses.clear()
        self.setups.clear()
        self.repeats.clear()

    def repeats_text(self) -> str:
        return '; '.join(f'pose {i} same as pose {k}' for i, k in self.repeats.items())


def measurement_fields(measured, out_topic: str, topic: str) -> tuple[dict, str]:
    """Return a capture's instrument event fields and its reply's words about it."""
    extra = {'measurement': {
        'topic': out_topic, 'stream': topic,
        'values_mm': [round(float(x), 6) for x in measured.mean],
        'samples': measured.samples, 'spread_mm': round(measured.spread_mm, 6),
        'drift_mm': round(measured.drift_mm, 6), 'frame_id': measured.frame_id}}
    said = (', measured ' + ' '.join(f'{x:.3f}' for x in measured.mean) +
            f' mm ({measured.samples} samples)')
    return extra, said


def capture_reply(joints_text: str, index: int, samples: int, said: str, setup: str,
                  role: str, warn: str) -> str:
    """Return the reply to an accepted capture."""
    return (f'pose {index} captured: {joints_text} ({samples} samples)' + said
            + (f', setup {setup}' if setup else '')
            + (f', role {role}' if role in ('verify', 'register') else '') + warn)


# ============================================================================ graph
def rivals_text(me: str, capture: str | None, capture_servers: int, servers: list[str],
                publishers: dict[str, list[str]]) -> str:
    """
    Return '' or what else on the graph answers our captures or publishes our topics.

    ``capture_servers``: how many answer the ``capture`` service, ``servers`` the nodes
    found offering it; ``publishers``: topic -> the nodes publishing it (``me`` among
    them).
    """
    parts = []
    if capture and capture_servers > 1:
        servers = [s for s in servers]
        if me in servers:
            servers.remove(me)
        parts.append(f'another recorder answers {capture}'
                     + (f' (node {", ".join(sorted(servers))})' if servers else ''))
    for topic, pubs in publishers.items():
        if len(pubs) > 1:
            pubs = list(pubs)
            if me in pubs:
                pubs.remove(me)
            parts.append(f'{len(pubs)} other publisher{"s" if len(pubs) > 1 else ""} on '
                         f'{topic} ({", ".join(sorted(set(pubs)))})')
    return '; '.join(parts)


# ============================================================================ session
class LiveSession:
    """
    A recorder's session: its log, its poses, the events; what capture, discard, reset do.

    ``log``: a :class:`rvcal_ros.bag.session_log.SessionLog`; ``topics`` the resolved
    names of ``poses`` and ``events``; ``publish(key, bytes)`` publishes a pose
    (``'poses'``) or an event (``'events'``) once it is on the disk; ``instrument``
    None, or what makes and publishes a capture's measurement (``message``,
    ``publish``, ``topic``, ``out_topic``); ``now_ns()`` the node clock events carry;
    ``report`` gets one line when a new session cannot start. The refusals are
    :class:`Refusal` with the reply's text.
    """

    def __init__(self, log, model, topics: dict, publish: Callable[[str, bytes], None],
                 now_ns: Callable[[], int], instrument=None,
                 report: Callable[[str], None] = print):
        self.log, self.model, self.topics = log, model, topics
        self.publish, self.now_ns, self.instrument = publish, now_ns, instrument
        self.report = report
        self.book = CaptureBook()

    @property
    def session(self) -> str:
        """Return the session id (the log folder's name) events carry."""
        return self.log.session

    def event(self, kind: str, **fields) -> bytes:
        # time_ns: the node clock (follows /clock under use_sim_time, which may go back)
        return self.log.event(kind, self.now_ns(), **fields)

    def commit(self, pose: bytes | None, event: bytes, measurement: bytes | None = None):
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
            self.publish('poses', pose)
        if measurement is not None:
            self.instrument.publish(measurement)
        self.publish('events', event)

    def open(self, recorder: str, setup: str) -> None:
        """Start a new session file and announce it (OSError when it cannot start)."""
        self.log.open()
        try:
            self.commit(None, self.event('session_start', recorder=recorder,
                                         model=self.model.name, setup=setup))
        except Refusal:
            pass                                # logged by the session log; captures refused

    def capture(self, w: StillWindow, measured, setup: str, role: str, tol) -> str:
        """Log, publish and keep a still window's pose; return the reply (or Refusal)."""
        session, index, mean, stamp = self.session, len(self.book), w.mean, w.stamp_ns
        pose = encode_joint_state(stamp, self.model.joint_names, mean, frame_id=setup)
        extra, meas, said = {}, None, ''
        if measured is not None:
            meas = self.instrument.message(measured, stamp, setup)
            extra, said = measurement_fields(measured, self.instrument.out_topic,
                                             self.instrument.topic)
        event = self.event('capture', index=index, setup=setup, stamp_ns=stamp,
                           **self.model.positions_by_unit(mean), samples=w.samples,
                           role=role, **extra)
        self.commit(pose, event, meas)          # the disk said no: nothing captured
        if measured is not None and self.book.instrument_frame(session) is None:
            self.book.frame = (session, measured.frame_id)     # the session's frame
        warn = self.book.add(mean, setup, tol, self.model.q_to_file)
        return capture_reply(self.model.joints_text(mean), index, w.samples, said, setup,
                             role, warn)

    def discard(self) -> str:
        """Drop the last pose (logged first); return the reply (or Refusal)."""
        if not self.book.poses:
            raise Refusal('no pose to discard')
        index = len(self.book) - 1
        try:
            self.commit(None, self.event('discard', index=index))
        except Refusal as r:
            raise Refusal(f'pose {index} kept: {r}') from None
        self.book.discard()
        return f'pose {index} discarded; {len(self.book)} poses left'

    def reset(self, drain: Callable[[], None], recorder: str, setup: str) -> str:
        """
        Finish the session (``drain`` first logs what is queued), start a new one.

        The finished session keeps its poses: its log reads back with them (rvcal
        calibrate OLD gives what the live calibrator gave); the reply names what was kept.
        """
        n = len(self.book)
        old, log_dir = self.session, self.log.log_dir
        event = self.event('reset', poses=n)
        drain()
        was_down = self.log.end((self.topics['events'], event, time.time_ns()))
        kept = f'{n} pose{"" if n == 1 else "s"}'
        ended = ('no session was open' if not old else
                 f'session {old} finished with {kept}' if not was_down else
                 f'session {old} left unfinished with {kept} ({was_down}; `rvcal repair` '
                 'completes it)')
        self.publish('events', event)
        self.book.clear()
        try:
            self.open(recorder, setup)
        except OSError:
            self.report(f'{self.log.error}; captures are refused until a reset succeeds')
            raise Refusal(f'{ended}; no new session: {self.log.error}') from None
        if not self.log.up:                     # started, but its first event failed
            raise Refusal(f'{ended}; new session {self.session}: {self.log.error}')
        return f'{ended}; new session {self.session} (session folders in {log_dir})'
