"""
Ball-joint limits (cups): the file form, the geometry, and no pose outside a cup.

Nothing rvcal produces (simulate, plan, the sim arm) puts a pose outside a cup.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from rvcal_ros.cli import main as cli_main
from rvcal_ros.estimation.residual import residual
from rvcal_ros.model import Cup, ModelError, load_model, model_from_dict
from rvcal_ros.planning import plan
from rvcal_ros.planning.reachable import (cup_tilt_components, cup_usage, feasible,
                                          sample_reachable)
from rvcal_ros.simulate import simulate_session

from plan_helpers import cup_usages, optimal_pose_set, reachable_fraction, read_setup_poses

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
CUPS = ROOT / 'config' / 'rv3aj_paper_cups.yaml'
CELLS = ROOT / 'config' / 'rv3aj_paper_cells.yaml'


@pytest.fixture(scope='module')
def cups():
    return load_model(CUPS)


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {'x': np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            'y': np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])}[axis]


# ----- the file form ---------------------------------------------------------------------
def _with(cups_entry) -> dict:
    d = load_model(PAPER).to_dict()
    d['cups'] = cups_entry
    return d


def test_limits_deg_and_tilt_deg_and_ref_round_trip():
    m = model_from_dict(_with({'pivot': {'axis': [0, 0, 2], 'limits_deg': [20, 30],
                                         'ref': [0, 1, 0]},
                               'tool': {'axis': [0, 0, 1], 'tilt_deg': 25}}))
    p, t = m.cups['pivot'], m.cups['tool']
    assert p.limits_deg == (20.0, 30.0) and np.allclose(p.axis, [0, 0, 1])
    assert np.allclose(p.frame()[0], [0, 1, 0])           # x of the cup frame = ref
    assert t.limits_deg == (25.0, 25.0)                   # a cone: both limits equal
    back = model_from_dict(m.to_dict())
    assert back.cups['pivot'].limits_deg == (20.0, 30.0)
    assert np.allclose(back.cups['pivot'].frame(), p.frame())
    assert back.cups['tool'].limits_deg == (25.0, 25.0)


@pytest.mark.parametrize('entry, words', [
    ({'pivot': {'axis': [0, 0, 0], 'limits_deg': [25, 25]}}, 'cups.pivot.axis must not be zero'),
    ({'tool': {'axis': [0, 0, 1], 'limits_deg': [25, 0]}},
     'cups.tool.limits_deg must be two angles in (0, 180] deg, got [25, 0]'),
    ({'tool': {'axis': [0, 0, 1], 'limits_deg': [-5, 25]}}, 'cups.tool.limits_deg must be two'),
    ({'tool': {'axis': [0, 0, 1], 'limits_deg': [25]}}, 'cups.tool.limits_deg must be [a, b]'),
    ({'tool': {'axis': [0, 0, 1], 'tilt_deg': 0}}, 'cups.tool.tilt_deg must be in (0, 180]'),
    ({'tool': {'axis': [0, 0, 1], 'tilt_deg': 20, 'limits_deg': [20, 20]}},
     'give limits_deg or tilt_deg, not both'),
    ({'tool': {'axis': [0, 0, 1], 'limits_deg': [20, 20], 'ref': [0, 0, 3]}},
     'cups.tool.ref must be a direction not along the axis'),
    ({'elbow': {'axis': [0, 0, 1]}}, 'unknown key cups.elbow'),
    ({'tool': {'axis': [0, 0, 1], 'spin': 3}}, 'cups.tool takes axis'),
])
def test_bad_cups_name_the_problem(entry, words):
    with pytest.raises(ModelError) as e:
        model_from_dict(_with(entry), 'm.yaml')
    assert words in str(e.value) and str(e.value).startswith('m.yaml: ')


def test_bad_cups_in_a_file_exit_2(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CUPS.read_text().replace('limits_deg: [25, 25]}    #',
                                            'limits_deg: [25, -1]}    #'))
    assert cli_main(['plan', '--model', str(bad), '--setups', '1', '--out',
                     str(tmp_path / 'p.yaml')]) == 2
    err = capsys.readouterr().err
    assert 'cups.pivot.limits_deg must be two angles' in err and 'Traceback' not in err


# ----- the geometry ------------------------------------------------------------------------
def test_usage_is_an_ellipse_about_the_cup_frame_axes():
    cup = Cup(np.array([0.0, 0.0, 1.0]), limits=(10.0, 30.0))
    z = np.array([0.0, 0.0, 1.0])
    about_x = np.array([_rot('x', a) @ z for a in (5, 10, 20)])
    about_y = np.array([_rot('y', a) @ z for a in (5, 10, 20, 30, 35)])
    assert np.allclose(cup_usage(cup, about_x), [0.5, 1.0, 2.0])
    assert np.allclose(cup_usage(cup, about_y), np.array([5, 10, 20, 30, 35]) / 30.0)
    t = cup_tilt_components(cup, about_x[:1])
    assert np.allclose(np.degrees(t), [[5.0, 0.0]])      # a rotation about x only
    diag = _rot('x', 6) @ _rot('y', 10) @ z              # inside both limits, outside the ellipse?
    u = cup_usage(cup, diag[None])[0]
    assert 0.6 ** 2 + (10 / 30) ** 2 == pytest.approx(u ** 2, rel=0.05)
    cone = Cup(np.array([0.0, 0.0, 1.0]), tilt_deg=25.0)  # a cone: the same in every direction
    ring = np.array([[math.sin(math.radians(25)) * math.cos(a),
                      math.sin(math.radians(25)) * math.sin(a), math.cos(math.radians(25))]
                     for a in np.linspace(0, 2 * math.pi, 13)])
    assert np.allclose(cup_usage(cone, ring), 1.0)


def test_the_paper_placement_has_no_pose_within_25_deg_cups():
    """
    The reason rv3aj_paper.yaml ships without cups.

    At its pivot, no configuration closes the loop inside both 25 deg cups (the best
    uses 33 deg at the pivot).
    """
    d = load_model(CUPS).to_dict()
    d['pivot'] = {'x': 417.0, 'y': 0.0, 'z': 30.0}
    m = model_from_dict(d)
    with pytest.raises(ModelError, match='no closed-loop pose found.*cup limits 25/25'):
        sample_reachable(m, 10, np.random.default_rng(0))


def test_sampler_fills_tight_cups_where_projected_draws_do_not(cups):
    rng = np.random.default_rng(3)
    assert reachable_fraction(cups, rng, 4000) < 0.005     # what the old sampler relied on
    q = sample_reachable(cups, 400, rng)
    assert q.shape == (400, 5) and feasible(cups, q).all()
    u = cup_usages(cups, q)
    assert max(v.max() for v in u.values()) <= 1.0
    # it spreads: every joint but the roll moves over a good part of what it can
    spread = np.degrees(np.ptp(q, axis=0))
    assert spread[1] > 60 and spread[2] > 60 and spread[3] > 40 and spread[4] > 300, spread
    assert len(np.unique(np.round(q, 6), axis=0)) == 400


def test_sampler_is_uniform_enough_where_it_can_be_checked():
    """
    With loose cups the walk agrees with the projected draws (the reference).

    The walk's joint ranges and medians agree with them.
    """
    d = load_model(PAPER).to_dict()
    d['cups'] = {'pivot': {'axis': [0, 0, 1], 'limits_deg': [70, 70]}}
    m = model_from_dict(d)
    rng = np.random.default_rng(4)
    ref = sample_reachable(m, 1500, rng)                   # projected draws (wide set)
    from rvcal_ros.planning.reachable import Loop, newton_seeds, walk
    seeds = newton_seeds(m, 1500, rng, m.vector, Loop.of(m))[:1500]
    walked = walk(m, seeds, rng)
    assert feasible(m, walked).all()
    for j in range(m.n_joints):
        lo, hi = np.degrees(np.percentile(ref[:, j], [2, 98]))
        wlo, whi = np.degrees(np.percentile(walked[:, j], [2, 98]))
        span = hi - lo
        assert abs(wlo - lo) < 0.2 * span and abs(whi - hi) < 0.2 * span, (j, lo, hi, wlo, whi)


# ----- nothing outside a cup -------------------------------------------------------------
def test_simulate_never_leaves_a_cup(cups):
    sim = simulate_session(cups, 30, seed=5, rate_hz=40, hold_s=0.5)
    truth = sim.truth
    assert feasible(truth, sim.true_poses).all()
    on = sim.on_loop >= 0
    assert on.mean() > 0.7
    assert feasible(truth, sim.true_q[on], tol_mm=1e-5).all()
    both = on[1:] & on[:-1]                      # consecutive samples with the bar on
    assert np.degrees(np.abs(np.diff(sim.true_q, axis=0))[both]).max() < 5   # no jumps
    # three setups in one session: each hold within its own setup's cups
    cells = load_model(CELLS)
    sim3 = simulate_session(cells, 8, seed=6, rate_hz=40, hold_s=0.5)
    for k in range(3):
        sel = sim3.hold_setup == k
        assert sel.sum() == 8 and feasible(sim3.truth, sim3.true_poses[sel], setup=k).all()


def test_plan_never_proposes_a_pose_outside_a_cup(cups, tmp_path):
    rng = np.random.default_rng(8)
    q = optimal_pose_set(cups, 12, rng, n_candidates=600)
    assert feasible(cups, q, tol_mm=1e-5).all()
    cand = plan.prepare_candidates(cups, n=500, rng=rng)
    nxt = plan.next_targets(cups, q[:6], 4, candidates=cand)
    assert feasible(cups, nxt).all()
    out, poses = tmp_path / 'plan.yaml', tmp_path / 'poses.yaml'
    assert cli_main(['plan', '--model', str(CUPS), '--setups', '2', '--poses', '8',
                     '--pivot-region', '150:350:3,0,-200:-100:2', '--out', str(out),
                     '--poses-out', str(poses)]) == 0
    planned = load_model(out)
    for name, qs in read_setup_poses(poses, planned).items():
        k = planned.setup_index(name)
        assert len(qs) == 8 and feasible(planned, qs, tol_mm=1e-5, setup=k).all()


def test_sim_arm_holds_stay_within_the_cups(tmp_path):
    """
    The sim arm node's holds are within the cups of the true robot.

    The node publishes the simulated session: at every hold the published joint angles
    are within the cups (up to the encoder noise).
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Int32
    from rvcal_ros.bag.cdr import decode_joint_state
    from rvcal_ros.nodes.common import QOS_RESULT, QOS_STREAM
    from ros_helpers import RosClient, node_log, start_node, stop
    truth_file = tmp_path / 'truth.yaml'
    sim = start_node('rvcal_ros.nodes.sim_arm',
                     {'model_file': str(CUPS), 'rate_hz': 100.0, 'n_poses': 4, 'hold_s': 0.6,
                      'seed': 2, 'speed_deg_s': 120.0, 'truth_out': str(truth_file)},
                     tmp_path)
    try:
        with RosClient() as c:
            states = c.collect(JointState, '/joint_states', QOS_STREAM, raw=True)
            holds = c.collect(Int32, '/rvcal/hold_index', QOS_RESULT)
            assert c.spin_until(lambda: len({h.data for h in holds if h.data >= 0}) >= 3,
                                30.0), node_log(sim)
            c.spin_for(0.3)
        q = np.array([decode_joint_state(s).position for s in states])
    finally:
        stop(sim)
    truth = load_model(truth_file)
    u = cup_usages(truth, q)
    r = np.abs(residual(truth, q, jacobians=False).r)
    on = r < 0.5                       # samples on the loop (holds and moves with the bar on)
    assert on.sum() > 50
    assert max(v[on].max() for v in u.values()) <= 1.02     # encoder noise only
