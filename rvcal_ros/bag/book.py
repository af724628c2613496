"""
The session's pose list from pose messages and capture/discard/reset events.

One rule for the live calibrator (messages on two topics, in whatever order DDS
delivers them) and for a recorded session (messages in log order).

More in docs/modules.md, ``rvcal_ros/bag/book.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

NOT_RECEIVED = 'not_received'              # a capture whose pose message is not here


@dataclass
class _Session:
    name: str
    seq: int                              # arrival order of its first event
    start_ns: int | None = None           # session_start time_ns
    first_ns: int | None = None           # earliest time_ns of any of its events
    start_wall: int | None = None         # session_start wall_ns
    first_wall: int | None = None         # earliest wall_ns of any of its events
    # (stamp_ns or None, capture ordinal, n-th capture event with that stamp)
    slots: list = field(default_factory=list)
    closed: bool = False                  # a reset ended it
    finished: list = field(default_factory=list)   # its slots when the reset ended it

    def key(self) -> tuple:
        wall = self.start_wall if self.start_wall is not None else self.first_wall
        if wall is not None:               # the wall clock orders sessions first
            return (1, wall, self.seq)
        t = self.start_ns if self.start_ns is not None else self.first_ns
        return (0, t if t is not None else -1, self.seq)


@dataclass
class PoseList:
    """The current pose list: what the calibrator and the session reader use."""

    session: str | None                   # None: session-less events (old logs)
    size: int                             # positions in the list (skipped ones too)
    ordinals: list                        # pose message ordinal of each usable pose
    positions: list                       # its position in the list
    skipped: list                         # (position, reason) of the unusable ones
    dropped: int = 0                      # poses still listed in older sessions
    older_sessions: int = 0
    unmatched: int = 0                    # stamped pose messages no capture names (yet)
    ignored_events: int = 0               # session-less events once sessions are in use
    finished: int | None = None           # live, the session a reset finished: its size then

    # the names the session reader's pose lists use (a result's pose indices)
    @property
    def indices(self) -> list:
        return self.positions

    @property
    def total(self) -> int:
        return self.size

    @property
    def skipped_poses(self) -> list:
        return self.skipped

    @property
    def damaged(self) -> list:
        return []


class PoseBook:
    """
    The pose list of pose messages and events, as the module says.

    ``recorded``: the messages of one recorded session (a log file): the reset that ends
    it keeps its list (the session finished with it). Live (default) a reset empties it.
    """

    def __init__(self, recorded: bool = False):
        self.recorded = recorded
        self.poses: list[Any] = []                   # every pose message, in order
        self.reasons: list[str] = []                 # why a pose is None ('' if usable)
        self.stamps: list[int | None] = []
        self.events: list[dict] = []
        self.timeline: list[tuple[str, int]] = []    # ('pose', k) / ('event', k)
        self.sessions: dict[str, _Session] = {}
        self._sessionless = 0                        # events without a session
        self._by_stamp: dict[int, list] = {}         # header stamp -> pose ordinals
        self._capture_stamps: dict[int, int] = {}    # header stamp -> capture events
        self._unmatched = 0                          # stamped poses without capture
        self._captures = 0                           # session capture events seen
        self._legacy_capture = False

    # ----- input ------------------------------------------------------------------
    def add_pose(self, pose: Any, stamp_ns: int | None = None, reason: str = '') -> None:
        """
        Add a pose message; it keeps its slot.

        None: one that could not be used, ``reason`` says why. ``stamp_ns``: its header
        stamp, which ties it to its capture.
        """
        k = len(self.poses)
        self.timeline.append(('pose', k))
        self.poses.append(pose)
        self.reasons.append(reason if pose is None else '')
        self.stamps.append(stamp_ns)
        if stamp_ns is not None:
            same = self._by_stamp.setdefault(stamp_ns, [])
            if len(same) >= self._capture_stamps.get(stamp_ns, 0):
                self._unmatched += 1               # no capture names it (yet)
            same.append(k)

    def add_event(self, event: dict) -> None:
        self.timeline.append(('event', len(self.events)))
        self.events.append(event)
        name = event.get('session')
        if isinstance(name, str) and name:
            self._session_event(name, event)
            return
        self._sessionless += 1
        if event.get('event') == 'capture':
            self._legacy_capture = True

    def unmatched_ordinals(self) -> list[int]:
        """
        Ordinals of the stamped pose messages that no capture event names (yet).

        In either mode: the live calibrator waits for their events, which come on
        another topic and may arrive after the pose (O(messages) when there are any,
        O(1) when there are none).
        """
        if not self._unmatched:
            return []
        out: list[int] = []
        for stamp, same in self._by_stamp.items():
            out += same[self._capture_stamps.get(stamp, 0):]
        return sorted(out)

    @property
    def ignored_events(self) -> int:
        """Session-less events, which do not count once any event carries a session."""
        return self._sessionless if self.sessions else 0

    def _session_event(self, name: str, event: dict) -> None:
        s = self.sessions.get(name)
        if s is None:
            s = self.sessions[name] = _Session(name, len(self.sessions))
        t = _int(event.get('time_ns'))
        if t is not None and (s.first_ns is None or t < s.first_ns):
            s.first_ns = t
        wall = _int(event.get('wall_ns'))
        if wall is not None and (s.first_wall is None or wall < s.first_wall):
            s.first_wall = wall
        kind = event.get('event')
        if kind == 'session_start':
            if t is not None:
                s.start_ns = t
            if wall is not None:
                s.start_wall = wall
        elif kind == 'capture':
            stamp = _int(event.get('stamp_ns'))
            nth = 0
            if stamp is not None:
                nth = self._capture_stamps.get(stamp, 0)
                self._capture_stamps[stamp] = nth + 1
                if len(self._by_stamp.get(stamp, ())) > nth:
                    self._unmatched -= 1           # it names a pose already here
            s.slots.append((stamp, self._captures, nth))
            self._captures += 1
        elif kind == 'reset':
            if not s.closed:
                s.finished = list(s.slots)
            s.slots.clear()
            s.closed = True
        else:
            _undo(s.slots, event)

    # ----- output -----------------------------------------------------------------
    def order(self) -> list[int]:
        """Ordinals (among the pose messages) of the current pose list, in list order."""
        return self.snapshot().ordinals

    def current(self) -> list[Any]:
        return [self.poses[k] for k in self.order()]

    def current_session(self) -> _Session | None:
        if not self.sessions:
            return None
        return max(self.sessions.values(), key=_Session.key)

    def snapshot(self) -> PoseList:
        """Return the current list: usable poses, skipped positions, what was left aside."""
        cur = self.current_session()
        if cur is None:
            slots = self._by_events() if self._legacy_capture else self._by_arrival()
            return self._pose_list(None, slots, 0, 0)
        listed = cur.finished if self.recorded and cur.closed and not cur.slots else cur.slots
        slots = [self._resolve(*slot) for slot in listed]
        older = [s for s in self.sessions.values() if s is not cur]
        got = self._pose_list(cur.name, slots, sum(len(s.slots) for s in older), len(older))
        if cur.closed and listed is cur.slots:
            got.finished = len(cur.finished)
        return got

    def _resolve(self, stamp: int | None, ordinal: int, nth: int) -> int | None:
        if stamp is not None:
            same = self._by_stamp.get(stamp, ())
            if nth < len(same):
                return same[nth]
        if ordinal < len(self.stamps) and self.stamps[ordinal] is None:
            return ordinal                 # a reader that gave no stamps: by position
        return None

    def _pose_list(self, session, slots: list, dropped: int, older: int) -> PoseList:
        ordinals, positions, skipped = [], [], []
        for i, k in enumerate(slots):
            if k is None:
                skipped.append((i, NOT_RECEIVED))
            elif self.poses[k] is None:
                skipped.append((i, self.reasons[k] or 'unusable pose message'))
            else:
                ordinals.append(k)
                positions.append(i)
        return PoseList(session, len(slots), ordinals, positions, skipped, dropped, older,
                        self._unmatched if session is not None else 0,
                        self.ignored_events)

    # ----- session-less events (old logs) -------------------------------------------
    def _by_events(self) -> list[int]:
        current: list[int] = []
        taken = 0
        end = self._end_resets(by_events=True)
        for k, e in enumerate(self.events):
            if e.get('event') == 'capture':
                if taken < len(self.poses):
                    current.append(taken)
                taken += 1
            elif k < end:
                _undo(current, e)
        current += range(taken, len(self.poses))
        return current

    def _by_arrival(self) -> list[int]:
        current: list[int] = []
        end = self._end_resets(by_events=False)
        for kind, k in self.timeline:
            if kind == 'pose':
                current.append(k)
            elif k < end:
                _undo(current, self.events[k])
        return current

    def _end_resets(self, by_events: bool) -> int:
        """
        Return the number of events before the resets that end a recorded session.

        In a recorded session, the resets after its last capture and discard (and, read
        by arrival, its last pose) end the file's session: they are not applied. Live,
        or when something follows them: every event applies.
        """
        end = len(self.events)
        if not self.recorded:
            return end
        while end and self.events[end - 1].get('event') == 'reset':
            end -= 1
        if end == len(self.events):
            return end
        if not by_events:
            first = self.timeline.index(('event', end))
            if any(kind == 'pose' for kind, _ in self.timeline[first:]):
                return len(self.events)
        return end


def same_as(listed, q, tolerance, to_file) -> int | None:
    """
    Return the position of the newest pose of ``listed`` that ``q`` repeats, else None.

    Repeats: every joint within ``tolerance`` (file units: deg, mm for a prismatic
    joint; the still tolerance) of it; ``to_file`` converts q units (rad, m) to those.
    The same hold captured twice adds no information to a calibration but counts as
    two poses: the recorder warns (and keeps both).
    """
    if not len(listed):
        return None
    d = np.abs(np.asarray(listed, dtype=float) - np.asarray(q, dtype=float)) * to_file
    hits = np.flatnonzero(np.all(d <= tolerance, axis=1))
    return int(hits[-1]) if len(hits) else None


def _int(x) -> int | None:
    return x if isinstance(x, int) and not isinstance(x, bool) else None


def _undo(current: list, event: dict) -> None:
    kind = event.get('event')
    if kind == 'reset':
        current.clear()
    elif kind == 'discard':
        index = event.get('index')
        if isinstance(index, int) and not isinstance(index, bool) \
                and 0 <= index < len(current):
            del current[index]
        elif index is None and current:
            current.pop()
