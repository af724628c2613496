"""
Captured poses: /rvcal/poses minus what /rvcal/events undid.

The pose list is the one :mod:`rvcal_ros.bag.book` builds (the live calibrator's rule).
A pose message that cannot be used (does not decode, lacks a requested joint, names a
joint twice, arrays of different lengths, NaN/inf) keeps its slot in the list, so every
pose keeps the index the recorder gave it ("pose 5 captured"); it is skipped and
reported with its reason.

More in docs/modules.md, ``rvcal_ros/bag/captured.py``.
"""
from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from .cdr import decode_joint_state, decode_string
from ..errors import CdrError, SessionError
from .book import PoseBook
from ..joint_check import joint_values
from .common import EVENTS_TOPIC, POSES_TOPIC, missing_joints_note
from .sessions import topic_types, iter_messages, open_session


# ============================================================================ captured poses
class CapturedPoses(NamedTuple):
    positions: np.ndarray  # (N, J) radians, columns in the order of joint_names
    indices: list          # 0-based position of each kept pose among /rvcal/poses messages
    joint_names: list
    t: np.ndarray          # (N,) log time of each kept pose, seconds
    list_indices: list = []  # position of each kept pose in the session's pose list
    skipped: list = []     # (pose-list position, reason) of each pose that cannot be used
    damaged: list = []     # (file, byte offset, reason) of damaged chunks met
    session: str | None = None  # the recorder session id its events name, if any
    setups: list = []      # header.frame_id of each kept pose: the setup it was captured in
    stamps: list = []      # header.stamp (ns) of each kept pose: what its measurement carries
    roles: list = []       # the capture event's role of each kept pose (calibrate | verify)
    instrument_frames: list = []  # the capture event's measurement.frame_id (None: none)

    @property
    def total(self) -> int:
        """Length of the session's pose list (kept and skipped)."""
        return len(self.list_indices) + len(self.skipped)


class _Pose(NamedTuple):
    q: np.ndarray | None
    reason: str            # '' when usable
    stamp: int | None      # header stamp, ns
    log: int               # log time, ns
    frame: str = ''        # header.frame_id: the setup of the capture


def _pose(data, joints, log: int) -> tuple[_Pose, list | None, list]:
    """Return (the pose, the joints asked for, the names it has)."""
    try:
        msg = decode_joint_state(data)
    except CdrError:
        return _Pose(None, 'undecodable', None, log), joints, []
    names = list(msg.names)
    if joints is None:
        joints = names
    q, check = joint_values(names, msg.position, joints)     # the live calibrator's rule
    if q is None:
        return _Pose(None, check.reason, msg.stamp_ns, log), joints, names
    return _Pose(q, '', msg.stamp_ns, log, msg.frame_id), joints, names


def read_captured_poses(path, joints=None) -> CapturedPoses | None:
    """
    Poses of ``/rvcal/poses`` minus those undone on ``/rvcal/events``; None without poses.

    Events (JSON) apply as :mod:`rvcal_ros.bag.book` says: the same rule as the live
    calibrator's. ``joints`` None: the names of the first pose that decodes.
    """
    session = open_session(path)
    types = topic_types(session)
    if POSES_TOPIC not in types:
        return None
    book = PoseBook(recorded=True)     # one file, one session: its ending reset keeps it
    poses: list[_Pose] = []
    event_logs: list[int] = []
    names_seen: set = set()
    asked = joints is not None
    seen: dict = {}
    for topic, _, log, _, data in _in_log_order(session, [POSES_TOPIC, EVENTS_TOPIC]):
        key = (topic, log, bytes(data))
        if key in seen:           # one message twice: files that overlap (a copied file)
            raise SessionError(f'{session}: the same {topic} message (log time {log} ns) is '
                               'in the session twice (bag files that overlap: one copied '
                               'over another?); refusing a doubled pose list')
        seen[key] = True
        if topic == POSES_TOPIC:
            pose, joints, names = _pose(data, joints, log)
            names_seen.update(names)
            poses.append(pose)
            book.add_pose(pose)            # never None: an unusable pose keeps its slot
            continue
        event = decode_event(data)
        if event is not None:
            book.add_event(event)
            event_logs.append(log)
    joints = list(joints or [])
    if asked and poses and names_seen:
        absent = [j for j in joints if j not in names_seen]
        if absent:
            raise SessionError(f'joint {", ".join(absent)} is in no pose message on '
                               f'{POSES_TOPIC}' + missing_joints_note(absent, names_seen))
    sessions = list(dict.fromkeys(e['session'] for e in book.events
                                  if isinstance(e.get('session'), str)))
    if len(sessions) > 1:
        raise SessionError(f'{session}: events of {len(sessions)} recorder sessions '
                           f'({", ".join(sessions[:4])}{", ..." if len(sessions) > 4 else ""}) '
                           'in one session log; refusing to mix their pose lists')
    damaged = session.damaged()
    _check_damage(session, book, poses, event_logs)
    _check_stamps(book, poses)
    order = book.order()
    kept = [(k, i) for k, i in enumerate(order) if poses[i].q is not None]
    skipped = [(k, poses[i].reason) for k, i in enumerate(order) if poses[i].q is None]
    positions = np.array([poses[i].q for _, i in kept],
                         dtype=np.float64).reshape(len(kept), len(joints))
    # the recorder's role parameter at each capture (its event's "role"; older sessions
    # have none: calibrate), matched by stamp as the live calibrator matches it
    roles = {int(e['stamp_ns']): e.get('role', 'calibrate') for e in book.events
             if e.get('event') == 'capture' and isinstance(e.get('stamp_ns'), int)}
    # the instrument's frame_id at each capture (recorders since it was recorded)
    inst = {int(e['stamp_ns']): (e.get('measurement') or {}).get('frame_id')
            for e in book.events if e.get('event') == 'capture' and
            isinstance(e.get('stamp_ns'), int) and isinstance(e.get('measurement'), dict)}
    return CapturedPoses(positions, [i for _, i in kept], joints,
                         np.array([poses[i].log for _, i in kept], dtype=np.float64) / 1e9,
                         [k for k, _ in kept], skipped, damaged,
                         sessions[0] if sessions else None,
                         [poses[i].frame for _, i in kept],
                         [poses[i].stamp for _, i in kept],
                         [roles.get(poses[i].stamp, 'calibrate') for _, i in kept],
                         [inst.get(poses[i].stamp) for _, i in kept])


def _in_log_order(session, topics) -> list[tuple]:
    """
    Return the messages of ``topics`` as iter_messages orders them, whatever chunk headers say.

    iter_messages schedules chunks by the time range in their headers, which no CRC covers
    (an unfinished file has no chunk index to check them against); these topics are few
    messages, so they are gathered in file order and sorted by log time here (among equal
    log times, file order: iter_messages' own rule).
    """
    from .sessions import block_rows
    rows = []
    for fi, scan in enumerate(session):
        chans = {cid: c for cid, c in scan.channels.items() if c.topic in topics}
        if not chans:
            continue
        for region in scan.regions(scan.blocks_for(chans)):
            rows += block_rows(scan, region, chans, fi)
    rows.sort(key=lambda r: r[:4])
    return [(c.topic, c.type_name, log, pub, data) for log, _, _, _, c, pub, data in rows]


def _captures(book: PoseBook) -> list[dict]:
    return [e for e in book.events if e.get('event') == 'capture']


def _check_stamps(book: PoseBook, poses: list[_Pose]) -> None:
    """Prove, with stamps, that the n-th capture takes the n-th pose message (posebook)."""
    for n, e in enumerate(_captures(book)):
        stamp = e.get('stamp_ns')
        if n >= len(poses) or not isinstance(stamp, int) or poses[n].stamp is None:
            continue
        if poses[n].stamp != stamp:
            raise SessionError(
                f'capture event {n} (index {e.get("index")}) names stamp {stamp} but pose '
                f'message {n} has stamp {poses[n].stamp}: a pose message is missing or out '
                'of order; refusing a possibly shifted pose list')


def _check_damage(session, book: PoseBook, poses: list[_Pose], event_logs: list[int]) -> None:
    """
    Refuse when a damaged chunk may have held pose or event records.

    A file that proves the pose list complete is not refused.
    """
    suspect = []
    for scan in session:
        cids = {cid for cid, ch in scan.channels.items()
                if ch.topic in (POSES_TOPIC, EVENTS_TOPIC)}
        blocks = {b.offset: b for b in scan.blocks}
        for off, why in sorted(scan.bad.items()):
            if off in scan.lossless:
                continue                    # a summary or an index: the data was read
            b = blocks.get(off)
            if b is not None:               # a chunk: its message index (empty: unknown)
                chans, end = (b.channels or None), b.end_ns
            else:                           # a broken record: what the chunk index says
                chans, end = scan.lost.get(off, (None, None))
            if chans is not None and not chans & cids:
                continue                    # no pose, no event in it
            suspect.append((scan, off, why, end))
    if not suspect:
        return
    why_not = _proof(session, book, poses, event_logs, suspect)
    if why_not:
        scan, off, why, _ = suspect[0]
        more = f' (and {len(suspect) - 1} more)' if len(suspect) > 1 else ''
        raise SessionError(f'{scan.path}: damaged chunk at byte {off} ({why}){more} may have '
                           f'held {POSES_TOPIC} or {EVENTS_TOPIC} records, and {why_not}; '
                           'refusing a possibly wrong pose list')


def _proof(session, book, poses, event_logs, suspect) -> str:
    """
    '' when the surviving records prove the pose list complete, else why they do not.

    Proof one: every damaged file's statistics record counts as many pose and event
    messages as were read. Proof two: every capture event carries the stamp of its pose
    and the index the list had then (so no capture, pose or discard before it is
    missing), as many poses as captures, and every damaged chunk ends before the last
    capture event (so none can have held a later discard).
    """
    read = {POSES_TOPIC: len(poses), EVENTS_TOPIC: len(book.events)}
    if all(scan.statistics is not None for scan in session):
        stated = dict.fromkeys(read, 0)
        for scan in session:
            for cid, ch in scan.channels.items():
                if ch.topic in stated:
                    stated[ch.topic] += scan.statistics.get(cid, 0)
        if stated == read:
            return ''
    captures = _captures(book)
    if not captures:
        return 'the events hold no capture to check the list against'
    if len(captures) != len(poses):
        return f'{len(captures)} capture events against {len(poses)} pose messages'
    size = 0
    for n, e in enumerate(book.events):
        kind = e.get('event')
        if kind == 'capture':
            if e.get('index') != size:
                return f'capture event {n} has index {e.get("index")}, the list had {size}'
            size += 1
        elif kind == 'discard':
            i = e.get('index')
            if isinstance(i, int) and 0 <= i < size or i is None and size:
                size -= 1
        elif kind == 'reset':
            size = 0
    for n, e in enumerate(captures):
        if not isinstance(e.get('stamp_ns'), int) or poses[n].stamp != e['stamp_ns']:
            return f'capture event {n} is not matched by the stamp of its pose'
    last = max(log for log, e in zip(event_logs, book.events) if e.get('event') == 'capture')
    for scan, off, why, end in suspect:
        if end is None:
            return 'the rest of that file could not be read'
        if not end < last:
            return 'it may hold records after the last capture event'
    return ''


def recorded_session(path) -> str | None:
    """Return the recorder session id the events of a session name (the first), or None."""
    session = open_session(path)
    if EVENTS_TOPIC not in topic_types(session):
        return None
    for event in session_events(session):
        if isinstance(event.get('session'), str):
            return event['session']
    return None


def decode_event(data) -> dict | None:
    """Return an /rvcal/events message's JSON object, or None when it holds none."""
    try:
        event = json.loads(decode_string(data))
    except (CdrError, ValueError):
        return None
    return event if isinstance(event, dict) else None


def session_events(session):
    """Yield the JSON objects of a session's /rvcal/events messages, in order."""
    for *_, data in iter_messages(session, [EVENTS_TOPIC]):
        event = decode_event(data)
        if event is not None:
            yield event
