"""
The poses of a recorded session, for a model: captured ones, or extracted.

Poses come from ``/rvcal/poses`` (minus discards on ``/rvcal/events``) when the session
has that topic; otherwise they are extracted from the still stretches of a JointState
topic (``/joint_states`` or the one named), streaming: memory does not grow with the
session's length. Joints are mapped by name; joints the model does not name are
ignored; a model joint missing from the session is an error.

More in docs/modules.md, ``rvcal_ros/poses/session.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bag import OpenedSession, open_session, read_captured_poses, read_joint_states
from ..errors import SessionError, UnsortedStream
from ..bag.captured import recorded_session
from ..bag.joint_states import JointReader, damaged_note
from ..model import Model
from .extract import StillExtractor, StillnessProbe, StillParams, extract_poses


@dataclass
class SessionPoses:
    q: np.ndarray                    # (N, J) rad, model joint order
    source: str                      # 'captured' | 'extracted'
    topic: str
    skipped: dict = field(default_factory=dict)   # reason -> count (messages, poses, chunks)
    samples: int = 0                 # JointState samples read (extracted)
    indices: list | None = None      # pose-list index of each row of q (None: 0..N-1)
    skipped_poses: list = field(default_factory=list)   # (pose-list index, reason)
    damaged: list = field(default_factory=list)   # (file, byte offset, reason)
    dropped_holds: int = 0           # holds cut by a damaged chunk, not averaged
    setups: list | None = None       # captured: the setup each row was captured in
    gaps: list = field(default_factory=list)    # extracted: (last sample before, first
    #                                   after) of each gap in the stream, s from t_first
    moving: int = 0                  # extracted: stretches that crept beyond the tolerance
    shortened: int = 0               # extracted: stretches averaged over their still part
    hint: str = ''                   # extracted, no pose: why, and what would take holds
    unfinished: list = field(default_factory=list)  # (file, bytes read, file bytes, data
    #                                   section whole) of each file without a footer
    session_id: str | None = None    # the recorder session its events name
    values: np.ndarray | None = None  # (N, k) mm: what the instrument measured, per row of
    #                                   q (a pose table, a session with measurements)
    notes: list = field(default_factory=list)   # lines for stderr (a table's limits)
    ignored: list = field(default_factory=list)  # a table's columns not read
    stamps: list | None = None       # captured: header.stamp (ns) of each row
    spans: np.ndarray | None = None  # extracted: (N, 2) start, end (s) of each averaged part
    not_poses: dict = field(default_factory=dict)  # extracted: reason -> stillstretches not
    #                                   made poses: the instrument missing or moving
    measurement_topic: str = ''      # where the measured values came from
    roles: list | None = None        # captured: the capture's role per row (calibrate |
    #                                   verify); verify rows are split off by the caller
    instrument_frames: list | None = None  # captured: the instrument's frame_id its
    #                                   capture event recorded per row (None: not recorded)
    verify: dict | None = None       # the role: verify captures split off (q, values,
    #                                   recorded setups, pose-list indices): not fitted
    approach: np.ndarray | None = None  # a table's approach.<joint> columns per row of q,
    #                                   before the verify rows are split off (None: none)

    def __post_init__(self):
        if self.indices is None:
            self.indices = list(range(len(self.q)))

    @property
    def total(self) -> int:
        """Length of the session's pose list: usable, verify and skipped poses."""
        return len(self.q) + len(self.skipped_poses) + (
            len(self.verify['q']) if self.verify is not None else 0)

    def split_verify(self, recorded: list | None) -> list | None:
        """
        Move the ``role: verify`` captures out of the rows to fit (as the live calibrator).

        ``recorded`` the setup recorded per row (or None); return it for the rows kept.
        The verify rows go to :attr:`verify` with their values, setups and pose-list
        indices. Nothing happens without verify captures.
        """
        held = ('verify', 'register')         # register: a new station's first captures
        if not self.roles or not set(held) & set(self.roles):
            return recorded
        ver = np.array([r in held for r in self.roles], dtype=bool)
        keep = ~ver

        def pick(a, m):
            return None if a is None else [x for x, k in zip(a, m) if k]
        self.verify = {'q': self.q[ver],
                       'values': None if self.values is None else self.values[ver],
                       'recorded': pick(recorded, ver), 'indices': pick(self.indices, ver),
                       'roles': pick(self.roles, ver)}
        self.q = self.q[keep]
        if self.values is not None:
            self.values = self.values[keep]
        self.indices = pick(self.indices, keep)
        self.setups = pick(self.setups, keep)
        self.stamps = pick(self.stamps, keep)
        self.roles = pick(self.roles, keep)
        return pick(recorded, keep)

    def describe(self) -> str:
        text = (f'{len(self.q)} poses from table {self.topic}' if self.source == 'table'
                else f'{len(self.q)} poses {self.source} from {self.topic}')
        if self.source == 'extracted':
            text += f' ({self.samples} samples)'
        if self.skipped_poses:
            text += (f'; skipped {len(self.skipped_poses)} of {self.total} poses: '
                     + ', '.join(f'{i} ({why})' for i, why in self.skipped_poses[:10])
                     + (', ...' if len(self.skipped_poses) > 10 else ''))
        bad = ', '.join(f'{v} {k}' for k, v in self.skipped.items()
                        if v and self.source == 'extracted' and k != 'damaged_chunk')
        if bad:
            text += f'; skipped messages: {bad}'
        if self.damaged:
            text += f'; {damaged_note(self.damaged)}'
        if self.dropped_holds:
            text += f'; {self.dropped_holds} holds cut by a damaged chunk not used'
        if len(self.gaps):
            lengths = [b - a for a, b in self.gaps]
            n = len(self.gaps)
            text += (f'; {n} gap{"s" if n != 1 else ""} in the stream ('
                     + (f'{min(lengths):.2g}-{max(lengths):.2g} s' if n > 1 else
                        f'{lengths[0]:.2g} s') + ' without a sample, the first at '
                     f'{self.gaps[0][0]:.1f} s): each ends a still stretch')
        if self.moving:
            text += (f'; {self.moving} stretch{"es" if self.moving != 1 else ""} not used: '
                     'moved beyond the still tolerance over the span averaged')
        if self.shortened:
            many = self.shortened != 1
            text += (f'; {self.shortened} stretch{"es" if many else ""} averaged over '
                     f'{"their" if many else "its"} longest part within the still tolerance '
                     'only')
        if self.measurement_topic:
            text += f'; measured values from {self.measurement_topic}'
        if self.verify is not None:
            n = len(self.verify['q'])
            text += (f'; {n} verify capture{"s" if n != 1 else ""} (role verify) kept out of '
                     'the fit')
        for why, n in self.not_poses.items():
            text += f'; {n} still stretch{"es" if n != 1 else ""} not used: {why}'
        if self.hint and not len(self.q):
            text += f'; {self.hint}'
        for f, done, size, whole in self.unfinished:
            if whole:                 # cut in its summary: every record of the data is here
                text += (f'; session file cut after its data section (no footer): all '
                         f'{self.total} poses read from {f}')
                continue
            more = 'the recorder may have captured more' if self.source == 'captured' else \
                'the recording may have gone on'
            of = f' of {size}' if size is not None else ''
            text += (f'; session unfinished (no footer): {self.total} poses up to byte '
                     f'{done}{of} in {f}; {more}')
        return text


def load_poses(path, model: Model, topic: str | None = None,
               still: StillParams | None = None) -> SessionPoses:
    """`path`: a bag folder, a .mcap file, or an OpenedSession already opened."""
    if not isinstance(path, OpenedSession):
        if not Path(path).exists():
            raise SessionError(f'session not found: {path}')
        path = open_session(path)             # files opened and indexed once for both reads
    unfinished = [(str(scan.path), int(scan.size), scan.file_size, scan.data_end is not None)
                  for scan in path if not scan.complete]
    if topic is None:
        captured = read_captured_poses(path, joints=model.joint_names)
        if captured is not None:
            counts: dict = {}
            for _, why in captured.skipped:
                counts[why.split()[0]] = counts.get(why.split()[0], 0) + 1
            if captured.damaged:
                counts['damaged_chunk'] = len(captured.damaged)
            return SessionPoses(captured.positions, 'captured', '/rvcal/poses', counts,
                                indices=list(captured.list_indices),
                                skipped_poses=list(captured.skipped),
                                damaged=list(captured.damaged),
                                setups=list(captured.setups), unfinished=unfinished,
                                session_id=captured.session, stamps=list(captured.stamps),
                                roles=list(captured.roles),
                                instrument_frames=list(captured.instrument_frames))
    reader = JointReader(path, topic=topic, joints=model.joint_names)
    ex = StillExtractor(still, n_joints=len(model.joint_names), prismatic=model.prismatic)
    stream = None
    try:
        for t_ns, q, gap in reader:
            if gap:
                ex.gap()
            ex.feed(t_ns / 1e9, q)
        poses, samples, dropped = ex.finish(), ex.samples, ex.dropped
    except UnsortedStream:                    # stamps out of order: sort the whole stream
        stream = read_joint_states(path, topic=topic, joints=model.joint_names)
        reader.damaged = stream.damaged
        reader.skipped = stream.skipped
        poses, samples, dropped = extract_poses(stream.t, stream.positions, still,
                                                model.prismatic), len(stream.t), 0
    skipped = dict(reader.skipped)
    if reader.damaged:
        skipped['damaged_chunk'] = len(reader.damaged)
    if samples == 0:
        raise SessionError(f'{reader.topic} in {path} has no usable JointState message'
                           + _skipped_note(reader.skipped)
                           + (f'; {damaged_note(reader.damaged)}' if reader.damaged else ''))
    hint = ''
    if not len(poses.q):
        hint = _stillness_hint(path, reader.topic, model, still, stream)
    t_first = ex.t_first if stream is None else float(stream.t[0])
    return SessionPoses(poses.q, 'extracted', reader.topic, skipped, samples,
                        damaged=list(reader.damaged), dropped_holds=dropped,
                        gaps=[(a - t_first, b - t_first) for a, b in poses.gaps.tolist()],
                        moving=poses.moving, shortened=poses.shortened, hint=hint,
                        unfinished=unfinished,
                        session_id=recorded_session(path), spans=np.asarray(poses.spans))


def _stillness_hint(path, topic, model, still, stream=None) -> str:
    """One more pass over a stream that gave no pose: how still it was (see StillnessProbe)."""
    probe = StillnessProbe(still, model.joint_names, model.prismatic)
    if stream is not None:
        probe.feed(stream.t, stream.positions)
    else:
        for t_ns, q, gap in JointReader(path, topic=topic, joints=model.joint_names):
            if gap:
                probe.gap()
            probe.feed(t_ns / 1e9, q)
    return probe.hint()


def _skipped_note(skipped: dict) -> str:
    bad = ', '.join(f'{v} {k}' for k, v in skipped.items() if v)
    return f' (skipped: {bad})' if bad else ''
