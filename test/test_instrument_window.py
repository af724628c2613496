"""An instrument's still window and pairing by stamp (rvcal_ros.poses.instrument), no ROS."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvcal_ros.measurement import TYPES, Measurement
from rvcal_ros.poses.instrument import (InstrumentRefusal, frames_problem, judge_instrument,
                                        pair_by_stamp, wrong_type_problem)

motion = Measurement().motion

MS = 1_000_000
W = 500 * MS
TOPIC = '/tracker/point'
T0 = 10**18


def stream(n, period=10 * MS, t0=T0, r0=10**9, k=3, value=(100.0, 200.0, 300.0)):
    i = np.arange(n, dtype=np.int64)
    v = np.tile(np.asarray(value, dtype=float)[:k], (n, 1))
    return t0 + i * period, r0 + i * period, np.zeros(n, dtype=bool), v


def judge(t, r, zero, v, stamp=None, still=0.5, now=None, stale=500 * MS, **kw):
    stamp = int(t[-1]) if stamp is None else stamp
    now = int(r[-1]) if now is None else now
    return judge_instrument(t, r, zero, v, stamp, W, still, now, stale, TOPIC, **kw)


def refused(reason, *args, **kw):
    with pytest.raises(InstrumentRefusal) as e:
        judge(*args, **kw)
    assert e.value.reason == reason, str(e.value)
    assert '\n' not in str(e.value) and TOPIC in str(e.value)
    return str(e.value)


def test_the_mean_over_the_joints_window():
    t, r, z, v = stream(200)
    rng = np.random.default_rng(1)
    v = v + rng.normal(0, 0.05, v.shape)
    v[:100] += 50.0                                  # before the window: moving elsewhere
    stamp = int(t[-1]) - 3 * MS                      # the joints' newest stamp
    w = judge(t, r, z, v, stamp=stamp)
    inside = (t >= stamp - W) & (t <= stamp)
    assert w.samples == inside.sum() == 50
    np.testing.assert_allclose(w.mean, v[inside].mean(axis=0))
    assert w.first_ns >= stamp - W and w.last_ns <= stamp
    assert w.spread_mm < 0.5 and w.drift_mm < 0.5


def test_missing_and_stale():
    e = np.zeros(0)
    msg = refused('missing', e, e, np.zeros(0, bool), np.zeros((0, 3)), stamp=T0, now=0)
    assert 'no measurement received' in msg
    t, r, z, v = stream(100)
    msg = refused('stale', t, r, z, v, now=int(r[-1]) + 800 * MS)
    assert 'arrived 0.80 s ago' in msg


def test_an_instrument_that_stopped_before_the_pose():
    t, r, z, v = stream(100)
    # the joints went on 400 ms after the instrument's last message (not stale yet)
    msg = refused('gap', t, r, z, v, stamp=int(t[-1]) + 400 * MS)
    assert 'stamped 400 ms before the pose' in msg
    msg = refused('gap', t, r, z, v, stamp=int(t[-1]) + 5 * W)
    assert 'no measurement' in msg and 'stamped in the last' in msg


def test_a_gap_inside_the_window_and_too_few_samples():
    t, r, z, v = stream(100)
    keep = np.ones(100, bool)
    keep[-40:-10] = False                            # 300 ms lost inside the window
    msg = refused('gap', t[keep], r[keep], z[keep], v[keep], stamp=int(t[-1]))
    assert 'for 310 ms' in msg
    # 4 Hz, at the edge of the gap rule: 2 samples in the window
    t, r, z, v = stream(3, period=250 * MS)
    t = t - np.array([0, 0, 1]) * MS
    msg = refused('few', t, r, z, v, stamp=int(t[0]) + W + MS, stale=10**10)
    assert 'only 2 measurements' in msg


def test_an_instrument_that_starts_inside_the_window():
    t, r, z, v = stream(20)                          # 200 ms of data for a 500 ms window
    msg = refused('gap', t, r, z, v)
    assert 'only just started' in msg


def test_jitter_and_drift_are_not_still():
    t, r, z, v = stream(200)
    j = v.copy()
    j[::2, 0] += 2.0                                 # jumps of 2 mm every other sample
    msg = refused('moved', t, r, z, j)
    assert 'spread' in msg and 'measurement_still_mm 0.5' in msg
    d = v.copy()
    d[-20:, 1] += 0.8                                # a step of 0.8 mm late in the window
    msg = refused('moved', t, r, z, d)
    assert 'drifted' in msg
    # the same within a wider tolerance
    assert judge(t, r, z, j, still=2.0).samples == 51


def test_inconsistent_stamps_are_refused_and_named():
    t, r, z, v = stream(200)
    t = t.copy()
    t[-20:] -= 3_600 * 10**9                         # went back an hour 0.19 s ago
    msg = refused('stamps', t, r, z, v)
    assert 'went back 60.0 min' in msg
    t, r, z, v = stream(200)
    z = z.copy()
    z[-10:] = True                                   # unstamped from a second publisher
    t = t.copy()
    t[-10:] = r[-10:]
    msg = refused('stamps', t, r, z, v)
    assert 'mixed stamped and unstamped' in msg
    # an inconsistency long before the window does not matter
    t, r, z, v = stream(200)
    t = t.copy()
    t[:20] -= 10**9
    assert judge(t, r, z, v).samples == 51


def test_a_distance_instrument_has_one_value():
    t, r, z, v = stream(100, k=1, value=(512.0,))
    w = judge(t, r, z, v)
    assert w.mean.shape == (1,) and w.mean[0] == pytest.approx(512.0)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 0.05), st.integers(0, 2**31 - 1))
def test_white_noise_below_the_tolerance_is_still_and_averaged(sigma, seed):
    t, r, z, v = stream(300)
    v = v + np.random.default_rng(seed).normal(0, sigma, v.shape)
    w = judge(t, r, z, v)
    assert np.linalg.norm(w.mean - [100, 200, 300]) <= 6 * sigma / np.sqrt(w.samples) + 1e-9
    s, d = _spread_and_drift(v[-w.samples:])
    assert (w.spread_mm, w.drift_mm) == pytest.approx((s, d), rel=1e-9, abs=1e-12)


def _spread_and_drift(v):
    """Return (spread, drift) by the module text's words, sample by sample in plain Python."""
    rows = [list(map(float, row)) for row in np.atleast_2d(v)]
    n, k = len(rows), len(rows[0])
    mean = [sum(r[i] for r in rows) / n for i in range(k)]
    spread = (sum(sum((r[i] - mean[i]) ** 2 for i in range(k)) for r in rows) / n) ** 0.5
    first, second = rows[:n // 2], rows[n // 2:]
    gap = [sum(r[i] for r in first) / len(first) - sum(r[i] for r in second) / len(second)
           for i in range(k)]
    return spread, sum(g * g for g in gap) ** 0.5


def test_spread_and_drift_of_a_step_and_of_a_shake():
    """The two numbers of 'not still', on samples whose answer is known by hand."""
    step = np.array([[0.0, 0.0, 0.0]] * 50 + [[0.3, 0.4, 0.0]] * 50)   # a 0.5 mm step
    assert motion(step) == pytest.approx((0.25, 0.5))
    shake = np.array([[1.0], [-1.0]] * 50)                            # +-1 mm, no drift
    assert motion(shake) == pytest.approx((1.0, 0.0))
    assert motion(shake + 512.0) == pytest.approx((1.0, 0.0))
    rng = np.random.default_rng(7)
    for n in (3, 10, 51):                                 # odd lengths: halves n//2, rest
        v = rng.normal(0, 1, (n, 3)).cumsum(axis=0)
        assert motion(v) == pytest.approx(_spread_and_drift(v), rel=1e-12)


def test_wrong_type_named():
    assert wrong_type_problem(TOPIC, ['geometry_msgs/msg/PointStamped'], TYPES['point']) == ''
    msg = wrong_type_problem(TOPIC, ['geometry_msgs/msg/Vector3',
                                     'geometry_msgs/msg/PointStamped'], TYPES['point'])
    assert msg == (f'measurement topic {TOPIC} carries geometry_msgs/msg/Vector3; a point '
                   'instrument publishes geometry_msgs/msg/PointStamped')
    assert 'sensor_msgs/msg/Range' in wrong_type_problem('/d', ['std_msgs/msg/Float64'],
                                                         TYPES['distance'])


def test_pairing_by_stamp():
    poses = [100, 200, 300, 400]
    got = [0.0, 1.0, 2.0, 9.5]
    meas = [200, 100, 300, 300, 999]                 # out of order, a duplicate, an orphan
    p = pair_by_stamp(poses, got, meas, now=10.0, wait_s=2.0)
    assert p.pairs == [(0, 1), (1, 0)]
    assert p.duplicate == [2] and p.waiting == [3] and p.missing == [] and p.orphans == [4]
    p = pair_by_stamp(poses, got, meas, now=12.0, wait_s=2.0)
    assert p.missing == [3] and p.waiting == []
    # a late measurement pairs when it comes
    p = pair_by_stamp(poses, got, meas + [400], now=12.0, wait_s=2.0)
    assert (3, 5) in p.pairs and not p.missing


def test_the_instruments_frame_is_kept_and_a_changed_one_refused():
    t, r, z, v = stream(200)
    frames = ['tracker'] * 200
    w = judge(t, r, z, v, frames=frames)
    assert w.frame_id == 'tracker'
    assert judge(t, r, z, v, frames=frames, expect_frame='tracker').frame_id == 'tracker'
    # re-referenced: the window in another frame than the session's captures so far
    why = refused('frame', t, r, z, v, frames=['tracker_re'] * 200, expect_frame='tracker')
    assert "now in frame_id 'tracker_re', this session's captures so far in 'tracker'" in why
    with pytest.raises(InstrumentRefusal) as e:
        judge(t, r, z, v, frames=['tracker_re'] * 200, expect_frame='tracker')
    assert not e.value.wait                    # waiting does not bring the frame back
    # changed inside the window (or two instruments interleaved): waiting may help
    mixed = ['tracker'] * 180 + ['tracker_re'] * 20
    why = refused('frame', t, r, z, v, frames=mixed)
    assert "carry frame_id 'tracker' and 'tracker_re'" in why


def test_frames_problem_names_interleaved_and_changed_frames():
    assert frames_problem(['a'] * 5, '/t') == ''
    assert frames_problem([], '/t') == ''
    one = frames_problem(['a'] * 5 + ['b'] * 3, '/t', 'captures')
    assert one.startswith("/t carries 2 frame_ids ('a' 5, 'b' 3 captures), changing at "
                          'captures 5 (the instrument re-referenced?)'), one
    two = frames_problem(['a', 'b'] * 10, '/t')
    assert 'interleaved (19 changes' in two
