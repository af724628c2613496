"""
An instrument's messages in a session log: its stream and the captured measurements.

A ``distance`` instrument publishes sensor_msgs/msg/Range (``range``, m), a ``point``
instrument geometry_msgs/msg/PointStamped (m, in the sensor's frame), on the model's
``measurement.topic``. A recorder's captures are on ``/rvcal/measurements`` (the same type
as the input, ``header.stamp`` equal to the pose's, ``frame_id`` the setup). Both are
read here into stamps (ns, ``header.stamp``, or the log time when the stamp is 0) and
values in mm (the model's units: converted at this boundary).

Refused in one line: a measurement topic of another type than the instrument's, a
model without a topic when the session has no single stream of the instrument's type.
Undecodable messages and non-finite values are skipped and counted.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cdr import decode_point_stamped, decode_range
from ..errors import CdrError, SessionError
from .sessions import iter_messages, session_topics

MEASUREMENTS_TOPIC = '/rvcal/measurements'
RANGE = 'sensor_msgs/msg/Range'
POINT_STAMPED = 'geometry_msgs/msg/PointStamped'
# the live message of each instrument that measures (a fixed ball-bar measures nothing)
MESSAGE_TYPES = {'distance': RANGE, 'point': POINT_STAMPED}
_DECODE = {RANGE: decode_range, POINT_STAMPED: decode_point_stamped}
M_TO_MM = 1000.0


@dataclass
class MeasurementStream:
    """The messages of one measurement topic, in log order."""

    topic: str
    stamps: np.ndarray                 # (M,) ns
    values: np.ndarray                 # (M, k) mm
    frames: list = field(default_factory=list)     # header.frame_id of each
    skipped: dict = field(default_factory=dict)    # reason -> count

    def __len__(self) -> int:
        return len(self.stamps)


def message_type(kind: str) -> str:
    """Return the message type an instrument publishes (``kind``: distance or point)."""
    return MESSAGE_TYPES[kind]


def stream_topic(session, kind: str, topic: str | None) -> str:
    """
    Return the topic of the instrument's stream in a session.

    ``topic``: the model's ``measurement.topic`` (or a command line's); None or '': the one
    topic of the instrument's type other than /rvcal/measurements. Refused in one line:
    the topic absent, of another type, or no single candidate.
    """
    want = message_type(kind)
    topics = session_topics(session)
    if topic:
        if topic not in topics:
            raise SessionError(f'{session}: no {topic} (the {kind} instrument\'s '
                               f'measurement.topic) in the session (topics: '
                               f'{", ".join(sorted(topics))})')
        check_type(topic, topics[topic][0], kind)
        return topic
    found = [t for t, (ty, _) in topics.items() if ty == want and t != MEASUREMENTS_TOPIC]
    if not found:
        raise SessionError(f'{session}: no {want} topic: no measured values for the {kind} '
                           'instrument in the session')
    if len(found) > 1:
        raise SessionError(f'{session}: {len(found)} {want} topics ({", ".join(sorted(found))})'
                           f' for the {kind} instrument: set measurement.topic in the model '
                           '(or --topic-measure)')
    return found[0]


def check_type(topic: str, type_name: str, kind: str) -> None:
    """Refuse a measurement topic of another type than the instrument publishes."""
    want = message_type(kind)
    if type_name != want:
        raise SessionError(f'measurement topic {topic} is {type_name}; a {kind} instrument '
                           f'publishes {want}')


def read_measurements(session, topic: str, kind: str) -> MeasurementStream:
    """Return every message of ``topic`` (the instrument's type, checked) as mm values."""
    topics = session_topics(session)
    k = 3 if kind == 'point' else 1
    if topic not in topics:
        return MeasurementStream(topic, np.zeros(0, dtype=np.int64), np.zeros((0, k)))
    check_type(topic, topics[topic][0], kind)
    decode = _DECODE[message_type(kind)]
    stamps, values, frames, skipped = [], [], [], {}
    for _, _, log, _, data in iter_messages(session, [topic]):
        try:
            msg = decode(data)
        except CdrError:
            skipped['undecodable'] = skipped.get('undecodable', 0) + 1
            continue
        v = np.asarray(msg.value, dtype=float)
        if not np.all(np.isfinite(v)):
            skipped['nan_or_inf'] = skipped.get('nan_or_inf', 0) + 1
            continue
        stamps.append(msg.stamp_ns if msg.stamp_ns != 0 else log)
        values.append(v * M_TO_MM)
        frames.append(msg.frame_id)
    return MeasurementStream(topic, np.array(stamps, dtype=np.int64),
                             np.array(values, dtype=float).reshape(-1, k), frames, skipped)
