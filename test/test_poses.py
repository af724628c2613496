import numpy as np
import pytest

from rvcal_ros.errors import RvcalError
from rvcal_ros.poses import StillParams, extract_poses
from rvcal_ros.simulate import simulate_session


def test_extracts_every_hold_and_averages_it(paper_model):
    sim = simulate_session(paper_model, 20, seed=1, rate_hz=100, hold_s=2.0)
    ex = extract_poses(sim.t, sim.q)
    assert len(ex.q) == 20
    # the averaged window is inside each hold: no samples from the moves
    for (t0, t1), (a, b) in zip(ex.spans, sim.holds):
        assert sim.t[a] - 0.6 <= t0 and t1 <= sim.t[b - 1] + 0.3
    err = np.degrees(np.abs(ex.q - sim.hold_means())).max()
    assert err < 0.005


def test_short_holds_and_motion_are_not_poses():
    t = np.arange(0, 10, 0.01)
    q = np.zeros((len(t), 2))
    q[:, 0] = np.where(t < 4, 0.0, np.radians(5) * np.sin(t))      # moving after 4 s
    q[(t > 6) & (t < 6.5), 0] = 0.3                                 # a 0.5 s pause
    ex = extract_poses(t, q, StillParams(min_hold_s=1.0))
    assert len(ex.q) == 1 and ex.spans[0][1] < 4.0


def test_unsorted_input_and_bad_params():
    t = np.array([0.0, 0.1])
    assert len(extract_poses(t, np.zeros((2, 3))).q) == 0
    with pytest.raises(RvcalError):
        extract_poses(t, np.zeros((2, 3)), StillParams(window_s=0))
