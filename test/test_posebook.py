"""The pose-list rule shared by the calibrator node and the session reader."""
import numpy as np

from rvcal_ros.bag.book import PoseBook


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


# ----- the session protocol: session ids, poses tied to captures by stamp -------------
def _start(book, session, t):
    book.add_event({'event': 'session_start', 'session': session, 'time_ns': t})


def _capture(book, session, index, stamp, value=None, pose_first=True):
    """Add a capture event and its pose message (header stamp == stamp_ns), either order."""
    event = {'event': 'capture', 'session': session, 'index': index, 'stamp_ns': stamp,
             'time_ns': stamp}
    pose = np.array([float(stamp if value is None else value), 0.0])
    if pose_first:
        book.add_pose(pose, stamp)
        book.add_event(event)
    else:
        book.add_event(event)
        book.add_pose(pose, stamp)


def test_restarted_recorder_new_session_is_followed_and_its_discard_stays_in_it():
    b = PoseBook()
    _start(b, 'A', 100)
    for i in range(3):
        _capture(b, 'A', i, 110 + i)
    # the recorder is killed and started again: a new session, indices from 0
    _start(b, 'B', 200)
    _capture(b, 'B', 0, 210)
    _capture(b, 'B', 1, 211, pose_first=False)       # the event overtakes its pose
    b.add_event({'event': 'discard', 'session': 'B', 'index': 1, 'time_ns': 220})
    p = b.snapshot()
    assert p.session == 'B' and p.size == 1
    assert [b.poses[k][0] for k in p.ordinals] == [210.0]     # not 110, 111, 112, 211
    assert p.dropped == 3 and p.older_sessions == 1 and p.skipped == []
    assert [q[0] for q in b.current()] == [210.0]
    # the old session's own discard still applies to the old session only
    b.add_event({'event': 'discard', 'session': 'A', 'index': 0, 'time_ns': 230})
    assert b.snapshot().dropped == 2 and [q[0] for q in b.current()] == [210.0]


def test_newest_session_by_time_not_by_arrival():
    b = PoseBook()
    _start(b, 'new', 500)
    _capture(b, 'new', 0, 510)
    _start(b, 'old', 100)                # a late delivery of an older session
    _capture(b, 'old', 0, 110)
    _capture(b, 'old', 1, 111)
    p = b.snapshot()
    assert p.session == 'new' and p.size == 1 and p.dropped == 2
    # a session whose start was not seen is placed by the earliest time_ns of its events
    _capture(b, 'later', 0, 900)
    assert b.snapshot().session == 'later'


def test_reset_closes_the_session_until_the_next_starts():
    b = PoseBook()
    _start(b, 'A', 100)
    _capture(b, 'A', 0, 110)
    _capture(b, 'A', 1, 111)
    b.add_event({'event': 'reset', 'session': 'A', 'time_ns': 120})
    p = b.snapshot()
    assert p.session == 'A' and p.size == 0 and p.ordinals == []
    _start(b, 'B', 130)
    _capture(b, 'B', 0, 140)
    p = b.snapshot()
    assert p.session == 'B' and p.size == 1 and p.dropped == 0   # the reset dropped them


def test_a_recorded_session_ended_by_reset_keeps_the_list_it_finished_with():
    """A session log ends with its reset: read as recorded, its list is what it held then."""
    for recorded, want in ((True, [110.0, 112.0]), (False, [])):
        b = PoseBook(recorded=recorded)
        _start(b, 'A', 100)
        for i in range(3):
            _capture(b, 'A', i, 110 + i)
        b.add_event({'event': 'discard', 'session': 'A', 'index': 1, 'time_ns': 115})
        b.add_event({'event': 'reset', 'session': 'A', 'time_ns': 120})
        p = b.snapshot()
        assert p.session == 'A' and [b.poses[k][0] for k in p.ordinals] == want, recorded
        assert p.size == len(want) and p.positions == list(range(len(want)))
        assert p.finished == (None if recorded else 2)     # live: what the reset finished
    # a session-less log (older recorders) ending with its reset: the same
    for recorded, want in ((True, [0.0, 1.0]), (False, [])):
        b = PoseBook(recorded=recorded)
        for k in range(2):
            b.add_pose(np.array([k, 0.0]))
            b.add_event({'event': 'capture', 'index': k})
        b.add_event({'event': 'reset'})
        assert [q[0] for q in b.current()] == want, recorded
        plain = PoseBook(recorded=recorded)            # no capture events
        for k in range(2):
            plain.add_pose(np.array([k, 0.0]))
        plain.add_event({'event': 'reset'})
        assert [q[0] for q in plain.current()] == want, recorded
    # a reset with poses after it is a reset of the list, recorded or not
    b = PoseBook(recorded=True)
    b.add_pose(np.array([0.0, 0.0]))
    b.add_event({'event': 'reset'})
    b.add_pose(np.array([1.0, 0.0]))
    assert [q[0] for q in b.current()] == [1.0]


def test_session_skipped_and_missing_poses_keep_their_index():
    b = PoseBook()
    _start(b, 'S', 100)
    _capture(b, 'S', 0, 110)
    b.add_pose(None, 111, reason='nan_or_inf J2')      # a bad message
    b.add_event({'event': 'capture', 'session': 'S', 'index': 1, 'stamp_ns': 111})
    b.add_event({'event': 'capture', 'session': 'S', 'index': 2, 'stamp_ns': 112})
    _capture(b, 'S', 3, 113)
    b.add_pose(np.array([999.0, 0.0]), 999)                   # no capture names it
    p = b.snapshot()
    assert p.size == 4 and p.positions == [0, 3]
    assert p.skipped == [(1, 'nan_or_inf J2'), (2, 'not_received')]
    assert p.unmatched == 1
    b.add_pose(np.array([112.0, 0.0]), 112)                   # it arrives after all
    p = b.snapshot()
    assert p.positions == [0, 2, 3] and p.skipped == [(1, 'nan_or_inf J2')]


def test_sessionless_events_do_not_count_once_sessions_are_used():
    b = PoseBook()
    b.add_pose(np.array([1.0, 0.0]))
    b.add_event({'event': 'capture', 'index': 0})
    assert b.snapshot().session is None and len(b.current()) == 1
    _start(b, 'S', 100)
    _capture(b, 'S', 0, 110)
    b.add_event({'event': 'reset'})                            # no session: ignored
    p = b.snapshot()
    assert p.session == 'S' and p.size == 1 and p.ignored_events == 2


def test_reader_without_stamps_ties_captures_by_position():
    """A reader that passes no header stamps (positions in log order) still works."""
    b = PoseBook()
    _start(b, 'S', 100)
    for i in range(3):
        b.add_pose(np.array([float(i), 0.0]))
        b.add_event({'event': 'capture', 'session': 'S', 'index': i, 'stamp_ns': 110 + i})
    b.add_event({'event': 'discard', 'session': 'S', 'index': 0})
    assert b.order() == [1, 2]


def test_a_stamp_seen_twice_takes_the_pose_of_its_own_capture():
    """
    The joint states' clock went back (a simulation restarted): a stamp comes again.

    The n-th capture with a stamp takes the n-th pose message with it, whichever of
    the two topics delivers first (it used to take the first pose with the stamp: the
    earlier capture's joint values), as the session reader does by position.
    """
    b = PoseBook()
    _start(b, 'S', 100)
    _capture(b, 'S', 0, 5_000, value=1.0)
    _capture(b, 'S', 1, 6_000, value=2.0)
    _capture(b, 'S', 2, 5_000, value=3.0, pose_first=False)   # the clock went back
    b.add_event({'event': 'capture', 'session': 'S', 'index': 3, 'stamp_ns': 5_000})
    p = b.snapshot()
    assert [b.poses[k][0] for k in p.ordinals] == [1.0, 2.0, 3.0]
    assert p.skipped == [(3, 'not_received')] and p.unmatched == 0
    b.add_pose(np.array([4.0, 0.0]), 5_000)
    b.add_pose(np.array([5.0, 0.0]), 5_000)                    # no capture names it
    p = b.snapshot()
    assert [b.poses[k][0] for k in p.ordinals] == [1.0, 2.0, 3.0, 4.0]
    assert p.unmatched == 1


def test_sessions_are_ordered_by_the_wall_clock_when_events_carry_it():
    """A reset after the node clock went back (use_sim_time): the new session is followed."""
    b = PoseBook()
    b.add_event({'event': 'session_start', 'session': 'A', 'time_ns': 1000 * 10**9,
                 'wall_ns': 2 * 10**18})
    _capture(b, 'A', 0, 1001 * 10**9)
    b.add_event({'event': 'reset', 'session': 'A', 'time_ns': 1002 * 10**9})
    b.add_event({'event': 'session_start', 'session': 'B', 'time_ns': 10 * 10**9,
                 'wall_ns': 2 * 10**18 + 5 * 10**9})
    _capture(b, 'B', 0, 11 * 10**9)
    p = b.snapshot()
    assert p.session == 'B' and p.size == 1


def test_unmatched_ordinals_name_the_poses_whose_capture_event_has_not_come():
    b = PoseBook()
    assert b.unmatched_ordinals() == []
    for k, stamp in enumerate((10, 20, 20, 30)):        # a stamp twice: a clock went back
        b.add_pose(np.array([float(k)]), stamp_ns=stamp)
    b.add_pose(np.array([9.0]))                          # no stamp: never awaited
    assert b.unmatched_ordinals() == [0, 1, 2, 3]        # before any event (arrival order)
    assert b.snapshot().session is None and b.snapshot().size == 5
    b.add_event({'event': 'session_start', 'session': 's', 'time_ns': 1})
    b.add_event({'event': 'capture', 'session': 's', 'stamp_ns': 20})
    assert b.unmatched_ordinals() == [0, 2, 3]           # the first pose with stamp 20
    b.add_event({'event': 'capture', 'session': 's', 'stamp_ns': 20})
    b.add_event({'event': 'capture', 'session': 's', 'stamp_ns': 40})   # its pose: later
    assert b.unmatched_ordinals() == [0, 3]
    b.add_pose(np.array([4.0]), stamp_ns=40)
    assert b.unmatched_ordinals() == [0, 3]
    assert b.snapshot().ordinals == [1, 2, 5]
