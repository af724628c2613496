"""Captured poses: /rvcal/poses minus what /rvcal/events undid."""
from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from ..cdr import CdrError, decode_joint_state, decode_string
from ..posebook import PoseBook
from .common import EVENTS_TOPIC, POSES_TOPIC, SessionError
from .sessions import _topic_types, iter_messages, open_session


# ============================================================================ captured poses
class CapturedPoses(NamedTuple):
    positions: np.ndarray  # (N, J) radians, columns in the order of joint_names
    indices: list          # 0-based position of each kept pose among /rvcal/poses messages
    joint_names: list
    t: np.ndarray          # (N,) log time of each kept pose, seconds


def read_captured_poses(path, joints=None) -> CapturedPoses | None:
    """Poses of ``/rvcal/poses`` minus those undone on ``/rvcal/events``; None without poses.

    Events (JSON) apply as :mod:`rvcal_ros.posebook` says: the same rule as the live
    calibrator's.
    """
    path = open_session(path)
    types = _topic_types(path)
    if POSES_TOPIC not in types:
        return None
    book = PoseBook()
    times: list[int] = []
    ordinal = 0
    for topic, _, log, _, data in iter_messages(path, [POSES_TOPIC, EVENTS_TOPIC]):
        if topic == POSES_TOPIC:
            try:
                msg = decode_joint_state(data)
            except CdrError as exc:
                raise SessionError(f'{POSES_TOPIC} message {ordinal}: {exc}') from None
            names = list(msg.names)
            if joints is None:
                joints = names
            missing = [j for j in joints if j not in names]
            if missing or len(msg.position) != len(names):
                raise SessionError(f'{POSES_TOPIC} message {ordinal}: '
                                   + (f'no joint {", ".join(missing)}' if missing
                                      else 'names and positions differ in length'))
            book.add_pose(msg.position[[names.index(j) for j in joints]])
            times.append(log)
            ordinal += 1
            continue
        try:
            event = json.loads(decode_string(data))
        except (CdrError, ValueError):
            continue
        if isinstance(event, dict):
            book.add_event(event)
    joints = list(joints or [])
    order = book.order()
    positions = np.array([book.poses[k] for k in order],
                         dtype=np.float64).reshape(-1, len(joints))
    return CapturedPoses(positions, order, joints,
                         np.array([times[k] for k in order], dtype=np.float64) / 1e9)
