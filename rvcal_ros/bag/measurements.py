"""
An instrument's messages in a session log: its stream and the captured measurements.

More in docs/modules.md, ``rvcal_ros/bag/measurements.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import CdrError, SessionError
from .sessions import iter_messages, session_topics

MEASUREMENTS_TOPIC = '/rvcal/measurements'


@dataclass
class MeasurementStream:
    """The messages of one measurement topic, in log order."""

    topic: str
    stamps: np.ndarray                 # (M,) ns
    values: np.ndarray                 # (M, width) model units
    frames: list = field(default_factory=list)     # header.frame_id of each
    skipped: dict = field(default_factory=dict)    # reason -> count

    def __len__(self) -> int:
        return len(self.stamps)


def stream_topic(session, kind, topic: str | None) -> str:
    """
    Return the topic of the instrument's stream in a session.

    ``topic``: the model's ``measurement.topic`` (or a command line's); None or '': the one
    topic of the instrument's type other than /rvcal/measurements. Refused in one line:
    the topic absent, of another type, or no single candidate.
    """
    want = kind.message_type
    topics = session_topics(session)
    if topic:
        if topic not in topics:
            raise SessionError(f'{session}: no {topic} (the {kind.name} instrument\'s '
                               f'measurement.topic) in the session (topics: '
                               f'{", ".join(sorted(topics))})')
        check_type(topic, topics[topic][0], kind)
        return topic
    found = [t for t, (ty, _) in topics.items() if ty == want and t != MEASUREMENTS_TOPIC]
    if not found:
        raise SessionError(f'{session}: no {want} topic: no measured values for the '
                           f'{kind.name} instrument in the session')
    if len(found) > 1:
        raise SessionError(f'{session}: {len(found)} {want} topics ({", ".join(sorted(found))})'
                           f' for the {kind.name} instrument: set measurement.topic in the '
                           'model (or --topic-measure)')
    return found[0]


def check_type(topic: str, type_name: str, kind) -> None:
    """Refuse a measurement topic of another type than the instrument publishes."""
    want = kind.message_type
    if type_name != want:
        raise SessionError(f'measurement topic {topic} is {type_name}; a {kind.name} '
                           f'instrument publishes {want}')


def read_measurements(session, topic: str, kind) -> MeasurementStream:
    """Return every message of ``topic`` (the instrument's type, checked) in model units."""
    topics = session_topics(session)
    k = kind.width
    if topic not in topics:
        return MeasurementStream(topic, np.zeros(0, dtype=np.int64), np.zeros((0, k)))
    check_type(topic, topics[topic][0], kind)
    stamps, values, frames, skipped = [], [], [], {}
    for _, _, log, _, data in iter_messages(session, [topic]):
        try:
            msg = kind.decode(data)
        except CdrError:
            skipped['undecodable'] = skipped.get('undecodable', 0) + 1
            continue
        v = np.asarray(msg.value, dtype=float)
        if not np.all(np.isfinite(v)):
            skipped['nan_or_inf'] = skipped.get('nan_or_inf', 0) + 1
            continue
        if kind.problem(v):
            skipped['malformed'] = skipped.get('malformed', 0) + 1
            continue
        stamps.append(msg.stamp_ns if msg.stamp_ns != 0 else log)
        values.append(v)
        frames.append(msg.frame_id)
    return MeasurementStream(topic, np.array(stamps, dtype=np.int64),
                             np.array(values, dtype=float).reshape(-1, k), frames, skipped)
