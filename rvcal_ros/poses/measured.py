"""
The measured values of a recorded session's poses, for an instrument that measures.

A ``distance`` or ``point`` model needs, per pose, what the instrument read there.

More in docs/modules.md, ``rvcal_ros/poses/measured.py``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import SessionError
from ..bag.measurements import MEASUREMENTS_TOPIC, read_measurements, stream_topic
from ..measurement import Measurement, measurement_of
from ..model import Model
from .instrument import frames_problem

# an instrument's reading that moves more than this over a still window (mm) is not still:
# the recorder's parameter measurement_still_mm, and rvcal's --measurement-still
DEFAULT_MEASUREMENT_STILL_MM = 0.5
NO_MEASUREMENT = 'no_measurement'
TWO_MEASUREMENTS = 'two_measurements'


def measures(model: Model) -> bool:
    """Tell whether the model's instrument gives values per pose (distance, point)."""
    return bool(measurement_of(model).value_names)


def with_measurements(session, poses, model: Model, still_mm: float | None = None,
                      topic: str | None = None):
    """
    Return ``poses`` (a SessionPoses) with the measured values of each usable pose.

    ``topic``: the instrument's stream (default the model's ``measurement.topic``, or the
    one topic of its type). Poses of a model that measures nothing are returned as they are.
    """
    if not measures(model) or poses.source == 'table':
        return poses
    kind = measurement_of(model)
    if poses.source == 'captured':
        return _captured(session, poses, kind, topic or model.measurement.topic)
    still = DEFAULT_MEASUREMENT_STILL_MM if still_mm is None else float(still_mm)
    if not still > 0:
        raise SessionError(f'the measurement still tolerance must be positive, got {still}')
    name = stream_topic(session, kind, topic or model.measurement.topic)
    return _extracted(session, poses, kind, name, still)


def _captured(session, poses, kind, topic: str | None = None):
    from ..bag import session_topics
    if MEASUREMENTS_TOPIC not in session_topics(session):
        raise SessionError(f'{session}: captured poses of a {kind.name} instrument but no '
                           f'{MEASUREMENTS_TOPIC}: its captures have no measured values')
    stream = read_measurements(session, MEASUREMENTS_TOPIC, kind)
    by_stamp: dict[int, list[int]] = {}
    for i, s in enumerate(stream.stamps.tolist()):
        by_stamp.setdefault(int(s), []).append(i)
    stamps = poses.stamps or [None] * len(poses.q)
    keep, values, skipped = [], [], list(poses.skipped_poses)
    for row, (index, stamp) in enumerate(zip(poses.indices, stamps)):
        found = by_stamp.get(int(stamp), []) if stamp is not None else []
        if len(found) == 1:
            keep.append(row)
            values.append(stream.values[found[0]])
        else:
            skipped.append((index, NO_MEASUREMENT if not found else
                            f'{TWO_MEASUREMENTS} ({len(found)} for stamp {stamp})'))
    keep = np.asarray(keep, dtype=int)
    _check_capture_frames(session, poses, keep, stamps, kind, topic)
    counts = dict(poses.skipped)
    for _, why in skipped[len(poses.skipped_poses):]:
        counts[why.split()[0]] = counts.get(why.split()[0], 0) + 1
    k = stream.values.shape[1]
    return replace(poses, q=poses.q[keep], indices=[poses.indices[i] for i in keep],
                   skipped_poses=sorted(skipped), skipped=counts,
                   setups=[poses.setups[i] for i in keep] if poses.setups else poses.setups,
                   stamps=[stamps[i] for i in keep],
                   roles=[poses.roles[i] for i in keep] if poses.roles else poses.roles,
                   values=np.array(values, dtype=float).reshape(-1, k),
                   measurement_topic=MEASUREMENTS_TOPIC)


def _check_capture_frames(session, poses, keep, stamps, kind, topic) -> None:
    """Refuse captures whose instrument frames differ (module text)."""
    recorded = list(poses.instrument_frames or [None] * len(poses.q))
    frames = [recorded[i] for i in keep]
    if any(f is None for f in frames):        # older logs: the stream's frame at the stamp
        try:
            stream = read_measurements(session, stream_topic(session, kind, topic), kind)
        except SessionError:                  # no stream (or no single one): not told
            stream = None
        if stream is not None and len(stream):
            order = np.argsort(stream.stamps, kind='stable')
            t_ns = stream.stamps[order]
            for k, i in enumerate(keep):
                if frames[k] is None and stamps[i] is not None:
                    j = max(int(np.searchsorted(t_ns, int(stamps[i]), side='right')) - 1, 0)
                    frames[k] = stream.frames[order[j]]
    known = [f for f in frames if f is not None]
    why = frames_problem(known, 'the captured measurements', 'captures')
    if not why:
        return
    other, frame = next((poses.indices[i], f) for f, i in zip(frames, keep)
                        if f is not None and f != known[0])
    raise SessionError(f'{session}: {why} (pose {other} the first in {frame!r}); the '
                       'instrument\'s frame changed during the session: calibrate the '
                       'captures of one frame only (a new session after re-referencing)')


def average_over(t_s: np.ndarray, values: np.ndarray, spans: np.ndarray, still_mm: float,
                 kind=None) -> tuple[np.ndarray, list[str]]:
    """
    Return the mean value (H, k) over each span and why a span is not a pose ('' if it is).

    ``t_s`` (M,) seconds, sorted; ``values`` (M, k) mm; ``spans`` (H, 2) seconds. A span
    without a sample: 'instrument missing'; one whose halves' means differ by more than
    ``still_mm``: 'instrument moved'. ``kind``: the measurement type, whose
    ``mean`` and ``motion`` average and judge its readings (None: plain values).
    """
    kind = kind or Measurement()
    spans = np.asarray(spans, dtype=float).reshape(-1, 2)
    k = values.shape[1] if values.ndim == 2 else 1
    out = np.full((len(spans), k), np.nan)
    why = []
    lo = np.searchsorted(t_s, spans[:, 0], side='left')
    hi = np.searchsorted(t_s, spans[:, 1], side='right')
    for h, (a, b) in enumerate(zip(lo, hi)):
        if b <= a:
            why.append('instrument missing over the still window')
            continue
        v = values[a:b]
        if b - a >= 2:
            if kind.motion(v)[1] > still_mm:
                why.append(f'instrument moved more than {still_mm:g} mm over the still '
                           'window')
                continue
        out[h] = kind.mean(v)
        why.append('')
    return out, why


def _extracted(session, poses, kind, topic: str, still_mm: float):
    stream = read_measurements(session, topic, kind)
    order = np.argsort(stream.stamps, kind='stable')
    t_s = stream.stamps[order] / 1e9
    vals = stream.values[order]
    spans = poses.spans if poses.spans is not None else np.zeros((0, 2))
    mean, why = average_over(t_s, vals, spans, still_mm, kind)
    keep = np.array([i for i, w in enumerate(why) if not w], dtype=int)
    if stream.frames and len(spans):          # the frames of the samples the poses average
        frames = [stream.frames[k] for k in order]
        lo = np.searchsorted(t_s, spans[:, 0], side='left')
        hi = np.searchsorted(t_s, spans[:, 1], side='right')
        used = [f for a, b in zip(lo, hi) for f in frames[a:b]]
        problem = frames_problem(used, topic)
        if problem:
            raise SessionError(f'{session}: {problem} (over the still stretches): the '
                               'measured values cannot be used (give one instrument\'s '
                               'own topic, --topic-measure, or the samples of one frame)')
    counts: dict[str, int] = {}
    for w in why:
        if w:
            counts[w] = counts.get(w, 0) + 1
    return replace(poses, q=poses.q[keep], indices=list(range(len(keep))),
                   spans=spans[keep], values=mean[keep], not_poses=counts,
                   measurement_topic=topic)
