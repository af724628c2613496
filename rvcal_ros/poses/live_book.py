"""
The live calibrator's pose book: pose messages and capture events as they arrive.

ROS-free (the calibrator node feeds it from its subscriptions): the
:class:`rvcal_ros.bag.book.PoseBook`, the setup (``header.frame_id``) and receive time of
each pose message, taken and read under one lock, and the rule that says a capture and
its pose message do not yet agree (the two come on two topics, in whatever order DDS
delivers them).
"""
from __future__ import annotations

import threading
import time

import numpy as np

from ..bag.book import NOT_RECEIVED, PoseBook, PoseList


class LiveBook:
    """The pose messages, capture events and what is known of each pose message."""

    def __init__(self, n_joints: int):
        self.n_joints = n_joints
        self.lock = threading.Lock()            # held briefly
        self.book = PoseBook()
        self.frames: list[str] = []             # header.frame_id (setup) of each pose message
        self.pose_got: list[float] = []         # monotonic receive time of each
        self.bad_poses = 0

    def add_pose(self, q, stamp_ns: int, why: str, frame_id: str,
                 got: float | None = None) -> None:
        """Add a pose message (``q`` None: skipped, ``why``), received at ``got``."""
        with self.lock:
            self.book.add_pose(q, stamp_ns, why)
            self.frames.append(frame_id)
            self.pose_got.append(time.monotonic() if got is None else got)
            self.bad_poses += q is None

    def add_event(self, event: dict) -> None:
        """Add a capture event (a JSON object)."""
        with self.lock:
            self.book.add_event(event)

    def current(self) -> tuple[PoseList, np.ndarray, list[str]]:
        """
        Return the current session's pose list, its usable poses and their setups.

        The usable poses (N, J) in radians, in list order, and the setup each was
        captured in (``header.frame_id``).
        """
        with self.lock:
            return self._current()

    def _current(self) -> tuple[PoseList, np.ndarray, list[str]]:
        poses = self.book.snapshot()
        q = np.array([self.book.poses[k] for k in poses.ordinals], dtype=float)
        frames = [self.frames[k] for k in poses.ordinals]
        return poses, q.reshape(-1, self.n_joints), frames

    def current_counted(self) -> tuple[PoseList, np.ndarray, list[str], list]:
        """Return :meth:`current` and the message counts (key, value) of the same moment."""
        with self.lock:
            poses, q, frames = self._current()
            counts = [('pose_messages', len(self.book.poses)),
                      ('event_messages', len(self.book.events)),
                      ('bad_pose_messages', self.bad_poses)]
        return poses, q, frames, counts

    def awaiting(self, poses: PoseList, since: float) -> bool:
        """Say whether a capture's pose, or the event of a pose got after ``since``, is missing."""
        if any(why == NOT_RECEIVED for _, why in poses.skipped):
            return True
        with self.lock:
            return any(self.pose_got[k] > since for k in self.book.unmatched_ordinals())

    def received(self, poses: PoseList) -> tuple[list[int], list[float], dict[int, str]]:
        """
        Return the stamps and receive times of a pose list's poses, and the roles.

        The roles: stamp_ns -> ``role`` (default calibrate) of the session's capture
        events.
        """
        with self.lock:
            stamps = [self.book.stamps[k] for k in poses.ordinals]
            got = [self.pose_got[k] for k in poses.ordinals]
            roles = {int(e['stamp_ns']): e.get('role', 'calibrate') for e in self.book.events
                     if e.get('event') == 'capture' and e.get('session') == poses.session
                     and isinstance(e.get('stamp_ns'), int)}
        return stamps, got, roles

    def held_out(self, poses: PoseList, held=('verify', 'register')) -> list[bool]:
        """Return per pose of a pose list whether its capture's role keeps it out of the fit."""
        stamps, _, roles = self.received(poses)
        return [roles.get(int(s), 'calibrate') in held for s in stamps]


def snapshot_key(poses: PoseList, frames: list[str], target) -> tuple:
    """Return what a calibration of a pose list depends on: equal keys, equal answers."""
    return (poses.session, poses.size, tuple(poses.ordinals), tuple(poses.positions),
            tuple(poses.skipped), tuple(frames), target)
