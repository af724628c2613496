"""The pose-list rule shared by the calibrator node and the session reader."""
import numpy as np

from rvcal_ros.posebook import PoseBook


def test_pose_book_events_and_arrival_order():
    b = PoseBook()
    for k in range(3):
        b.add_pose(np.array([k, 0.0]))
    # capture events lag behind the poses; reset, then a discard of index 0
    b.add_event({'event': 'capture', 'index': 0})
    b.add_event({'event': 'capture', 'index': 1})
    b.add_event({'event': 'reset'})
    assert [q[0] for q in b.current()] == [2.0]          # pose 2: captured after the reset
    b.add_event({'event': 'capture', 'index': 0})
    b.add_pose(np.array([3, 0.0]))
    b.add_event({'event': 'capture', 'index': 1})
    b.add_event({'event': 'discard', 'index': 0})
    assert [q[0] for q in b.current()] == [3.0]
    plain = PoseBook()                                   # no capture events at all
    for k in range(3):
        plain.add_pose(np.array([k, 0.0]))
    plain.add_event({'event': 'discard', 'index': 1})
    plain.add_event({'event': 'discard'})                # no index: the last one
    assert [q[0] for q in plain.current()] == [0.0]


def test_unusable_pose_keeps_its_slot_and_indices_are_ordinals():
    b = PoseBook()
    b.add_pose(np.array([0.0]))
    b.add_pose(None)                       # e.g. a message lacking a model joint
    b.add_pose(np.array([2.0]))
    for i in range(3):
        b.add_event({'event': 'capture', 'index': i})
    assert b.order() == [0, 2]
    # indices are the recorder's: index 1 is the message this side could not use
    b.add_event({'event': 'discard', 'index': 1})
    assert b.order() == [0, 2]
    b.add_event({'event': 'discard', 'index': 1})
    assert b.order() == [0] and [q[0] for q in b.current()] == [0.0]
