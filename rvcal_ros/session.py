"""The poses of a recorded session, for a model: captured ones, or extracted.

Poses come from ``/rvcal/poses`` (minus discards on ``/rvcal/events``) when the session
has that topic; otherwise they are extracted from the still stretches of a JointState
topic (``/joint_states`` or the one named). Joints are mapped by name; joints the model
does not name are ignored; a model joint missing from the session is an error.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bag import OpenedSession, SessionError, open_session, read_captured_poses, read_joint_states
from .model import Model
from .poses import StillParams, extract_poses


@dataclass
class SessionPoses:
    q: np.ndarray                    # (N, J) rad, model joint order
    source: str                      # 'captured' | 'extracted'
    topic: str
    skipped: dict = field(default_factory=dict)
    samples: int = 0                 # JointState samples read (extracted)

    def describe(self) -> str:
        bad = ', '.join(f'{v} {k}' for k, v in self.skipped.items() if v)
        text = f'{len(self.q)} poses {self.source} from {self.topic}'
        if self.source == 'extracted':
            text += f' ({self.samples} samples)'
        return text + (f'; skipped messages: {bad}' if bad else '')


def load_poses(path, model: Model, topic: str | None = None,
               still: StillParams | None = None) -> SessionPoses:
    """`path`: a bag folder, a .mcap file, or an OpenedSession already read."""
    if not isinstance(path, OpenedSession):
        if not Path(path).exists():
            raise SessionError(f'session not found: {path}')
        path = open_session(path)             # one pass over the files for both reads
    if topic is None:
        captured = read_captured_poses(path, joints=model.joint_names)
        if captured is not None:
            return SessionPoses(captured.positions, 'captured', '/rvcal/poses')
    stream = read_joint_states(path, topic=topic, joints=model.joint_names)
    if len(stream.t) == 0:
        raise SessionError(f'{stream.topic} in {path} has no usable JointState message'
                           + _skipped_note(stream.skipped))
    ex = extract_poses(stream.t, stream.positions, still)
    return SessionPoses(ex.q, 'extracted', stream.topic, dict(stream.skipped),
                        len(stream.t))


def _skipped_note(skipped: dict) -> str:
    bad = ', '.join(f'{v} {k}' for k, v in skipped.items() if v)
    return f' (skipped: {bad})' if bad else ''
