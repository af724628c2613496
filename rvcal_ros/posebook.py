"""The session's pose list from pose messages and capture/discard/reset events.

One rule for the live calibrator (messages on two topics, in whatever order DDS
delivers them) and for a recorded session (messages in log order):

* with capture events (the recorder sends one per pose), the list is replayed from the
  event stream, the n-th capture taking the n-th pose message; poses whose capture event
  has not arrived yet are appended;
* without any capture event, poses and discard/reset events apply in arrival order;
* ``{"event": "discard", "index": i}`` removes position i of the current list (no index:
  the last one); ``{"event": "reset"}`` empties it.

Pose indices everywhere (capture replies, result files) are positions in this list.
"""
from __future__ import annotations

from typing import Any


class PoseBook:
    def __init__(self):
        self.poses: list[Any] = []                   # every pose message, in order
        self.events: list[dict] = []
        self.timeline: list[tuple[str, int]] = []    # ('pose', k) / ('event', k)

    def add_pose(self, pose: Any) -> None:
        """A pose message (None: one that could not be used; it keeps its slot)."""
        self.timeline.append(('pose', len(self.poses)))
        self.poses.append(pose)

    def add_event(self, event: dict) -> None:
        self.timeline.append(('event', len(self.events)))
        self.events.append(event)

    def order(self) -> list[int]:
        """Ordinals (among the pose messages) of the current pose list, in list order."""
        if any(e.get('event') == 'capture' for e in self.events):
            order = self._by_events()
        else:
            order = self._by_arrival()
        return [k for k in order if self.poses[k] is not None]

    def current(self) -> list[Any]:
        return [self.poses[k] for k in self.order()]

    def _by_events(self) -> list[int]:
        current: list[int] = []
        taken = 0
        for e in self.events:
            if e.get('event') == 'capture':
                if taken < len(self.poses):
                    current.append(taken)
                taken += 1
            else:
                _undo(current, e)
        current += range(taken, len(self.poses))
        return current

    def _by_arrival(self) -> list[int]:
        current: list[int] = []
        for kind, k in self.timeline:
            if kind == 'pose':
                current.append(k)
            else:
                _undo(current, self.events[k])
        return current


def _undo(current: list[int], event: dict) -> None:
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
