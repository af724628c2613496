"""Fixture planning, D-optimal pose choice, next-pose guidance and `rvcal plan`."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvcal_ros.planning import plan, posefiles
from rvcal_ros.cli import main as cli_main
from rvcal_ros.model.kinematics import DEG
from rvcal_ros.model import ModelError, load_model
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.estimation.residual import residual

from plan_helpers import log_det, optimal_pose_set, read_pose_set, sweep_objective

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
UR = ROOT / 'config' / 'ur_like_6axis.yaml'


@pytest.fixture(scope='module')
def paper():
    return load_model(PAPER)


@pytest.fixture(scope='module')
def paper_cands(paper):
    return plan.prepare_candidates(paper, n=2000, rng=np.random.default_rng(1))


# ----- sweep objective -------------------------------------------------------------------
fractions = st.lists(st.floats(0.01, 0.9), min_size=2, max_size=7)


@settings(max_examples=60, deadline=None)
@given(fractions, st.floats(0.01, 0.1), st.floats(1.1, 4.0))
def test_objective_increases_with_every_fraction(f, step, n):
    f = np.array(f)
    assert plan.objective_from_fractions(f + step, n) > plan.objective_from_fractions(f, n)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.1, 0.5), st.integers(2, 6), st.floats(1.5, 4.0))
def test_objective_penalises_unbalanced_sweep(total_share, joints, n):
    balanced = np.full(joints, total_share)
    unbalanced = balanced.copy()
    unbalanced[0] += 0.5 * total_share          # same sum, moved from joint 1 to joint 0
    unbalanced[1] -= 0.5 * total_share
    assert plan.objective_from_fractions(balanced, n) > \
        plan.objective_from_fractions(unbalanced, n)
    # n = 1 is the plain sum: no preference
    assert plan.objective_from_fractions(balanced, 1) == \
        pytest.approx(plan.objective_from_fractions(unbalanced, 1))


def test_coverage_extremes_and_gaps(paper):
    lim = paper.limits_deg
    q = np.tile(np.mean(lim, axis=1), (200, 1))
    q[:, 1] = np.r_[np.linspace(-45, 0, 100), np.linspace(90, 135, 100)]   # two intervals
    cov = plan.coverage(paper, q * DEG)
    assert cov.low[1] == pytest.approx(-45) and cov.high[1] == pytest.approx(135)
    assert cov.sweep[1] == pytest.approx(90, abs=1e-6)       # the 90 deg gap removed
    assert cov.fraction[1] == pytest.approx(0.5)
    assert cov.fraction[0] == 0.0
    full = sample_reachable(paper, 3000, np.random.default_rng(0))
    t_full = sweep_objective(paper, full)
    assert t_full > sweep_objective(paper, full[:30])
    assert t_full <= paper.n_joints ** 2 + 1e-9


# ----- D-optimal ---------------------------------------------------------------------------
def test_d_optimal_beats_random(paper, paper_cands):
    n = 20
    idx = plan.d_optimal(paper, paper_cands, n)
    assert len(set(idx.tolist())) == n
    names, scale = paper_cands.names, paper_cands.scale
    best = log_det(paper, paper_cands.q[idx], names, scale)
    rng = np.random.default_rng(5)
    rand = [log_det(paper, paper_cands.q[rng.choice(len(paper_cands.q), n, False)],
                    names, scale) for _ in range(30)]
    assert best > max(rand)


def test_next_targets_reduce_max_std(paper, paper_cands):
    # its time (a live status calls it per pose) is bench/bench_plan.py's, not a test's
    rng = np.random.default_rng(7)
    captured = sample_reachable(paper, 15, rng)
    names = paper_cands.names
    nxt = plan.next_targets(paper, captured, 5, candidates=paper_cands)
    assert nxt.shape == (5, paper.n_joints)

    def max_std(q):
        return max(plan.cramer_rao_std(paper, q, names).values())
    before = max_std(captured)
    after = max_std(np.vstack([captured, nxt]))
    rand = [max_std(np.vstack([captured, paper_cands.q[rng.choice(2000, 5, False)]]))
            for _ in range(15)]
    assert after < before
    assert after < np.median(rand)


def test_uncovered_ranges(paper, paper_cands):
    cap = paper_cands.q[:50]
    gaps = plan.uncovered_ranges(paper, cap, paper_cands.q)
    assert len(gaps) == paper.n_joints
    # with nothing captured, everything reachable is uncovered
    none = plan.uncovered_ranges(paper, np.zeros((0, paper.n_joints)), paper_cands.q)
    lo, hi = paper.limits_deg[2]
    assert sum(b - a for a, b in none[2]) > 0.9 * (hi - lo)
    # captured poses cover their bins
    for j, iv in enumerate(gaps):
        for a, b in iv:
            assert a < b
            inside = (np.degrees(cap[:, j]) > a) & (np.degrees(cap[:, j]) < b)
            assert not inside.any()


def test_optimal_pose_set_closes_loop(paper, tmp_path):
    q = optimal_pose_set(paper, 20, np.random.default_rng(3), n_candidates=2000)
    assert q.shape == (20, paper.n_joints)
    assert np.max(np.abs(residual(paper, q, jacobians=False).r)) < 1e-6
    lim = paper.limits_deg * DEG
    assert np.all((q >= lim[:, 0]) & (q <= lim[:, 1]))
    posefiles.write_pose_set(tmp_path / 'p.yaml', paper, q)
    back = read_pose_set(tmp_path / 'p.yaml', paper)
    assert np.max(np.abs(residual(paper, back, jacobians=False).r)) < 1e-6


# ----- placement search -------------------------------------------------------------------
def test_search_ranks_by_T_and_reports_std(paper):
    calls = []
    res = plan.search_placements(paper, bars=[250.0, 307.9], pivots=np.array(
        [[417.0, 0.0, 30.0], [300.0, 0.0, 100.0], [2000.0, 0.0, 0.0]]),
        n_candidates=600, n_poses=30, rng=np.random.default_rng(0),
        progress=lambda d, t: calls.append((d, t)), n_shared=50_000)
    assert calls[-1] == (6, 6)
    Ts = [p.T for p in res]
    assert Ts == sorted(Ts, reverse=True)
    assert res[-1].T == 0.0 and res[-1].pivot[0] == 2000.0          # out of reach
    best = res[0]
    assert set(best.std) | set(best.held) == set(paper.free)
    assert np.isfinite(best.condition_number) and best.max_std < 1.0
    m = best.apply(paper)
    assert m.bar_length == best.bar_length


def test_a_near_tie_on_T_goes_to_the_lower_max_std():
    """24.987 against 24.986 is a tie: the placement with half the max std ranks first."""
    def placement(T, max_std):
        return plan.Placement(300.0, np.zeros(3), T, None, max_std, 10.0)
    a, b, c = placement(24.987, 0.04), placement(24.986, 0.02), placement(24.0, 0.001)
    assert [id(p) for p in plan.rank_placements([a, c, b])] == [id(b), id(a), id(c)]
    d = placement(24.95, 0.001)              # 0.15 % below: T decides
    assert [id(p) for p in plan.rank_placements([d, a])] == [id(a), id(d)]
    e = placement(0.0, float('inf'))         # unreachable placements stay last
    assert plan.rank_placements([e, a])[-1] is e


def test_search_bad_pivots(paper):
    with pytest.raises(ModelError):
        plan.search_placements(paper, pivots=np.zeros((3, 2)))


@pytest.mark.parametrize('path', [PAPER, UR])
def test_plan_cli(path, tmp_path, capsys):
    out, png = tmp_path / 'best.yaml', tmp_path / 'cov.png'
    rc = cli_main(['plan', '--model', str(path), '--bars', '250:400:3',
                   '--pivot-region', f'{load_model(path).pivot[0] - 50}:'
                   f'{load_model(path).pivot[0] + 50}:2,{load_model(path).pivot[1]},0:100:2',
                   '--samples', '500', '--n-poses', '30', '--out', str(out),
                   '--plot', str(png)])
    assert rc == 0
    text = capsys.readouterr()
    assert 'rank' in text.out and 'max std' in text.out
    # every column explained, and the ranking rule said
    for words in ('T: joint sweep', 'max std: the largest', 'cond: condition number',
                  'dist mm: predicted distance error', 'within 0.1 % of the best T'):
        assert words in text.out, words
    assert 'placements' in text.err
    m = load_model(out)
    assert 250 <= m.bar_length <= 400
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.parametrize('path', [PAPER, UR])
def test_plan_cli_poses(path, tmp_path):
    out = tmp_path / 'poses.yaml'
    assert cli_main(['plan', '--model', str(path), '--poses', '16', '--candidates', '1500',
                     '--out', str(out)]) == 0
    m = load_model(path)
    q = read_pose_set(out, m)
    assert q.shape == (16, m.n_joints)
    assert np.max(np.abs(residual(m, q, jacobians=False).r)) < 1e-6


def test_plan_cli_bad_input(tmp_path, capsys):
    assert cli_main(['plan', '--model', str(PAPER), '--bars', '300:200:4']) == 2
    assert cli_main(['plan', '--model', str(tmp_path / 'none.yaml')]) == 2
    holes = tmp_path / 'holes.yaml'
    holes.write_text('- [1, 2]\n')
    assert cli_main(['plan', '--model', str(PAPER), '--pivots-file', str(holes)]) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and err.count('error') == 3


def test_plan_poses_refuses_too_few_poses_to_leave_a_residual(tmp_path, capsys):
    out = tmp_path / 'poses.yaml'
    m = load_model(PAPER)           # 10 free, 10 identifiable: 11 poses at least
    assert cli_main(['plan', '--model', str(PAPER), '--poses', '10', '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'at least 11' in err and 'inf' not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert cli_main(['plan', '--model', str(PAPER), '--poses', '11', '--out', str(out)]) == 0
    assert read_pose_set(out, m).shape == (11, m.n_joints)


def test_plan_setups_refuses_too_few_poses_per_setup(tmp_path, capsys):
    out = tmp_path / 'plan.yaml'
    assert cli_main(['plan', '--model', str(PAPER), '--setups', '2', '--poses', '3',
                     '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'per setup is too few' in err and 'inf mm' not in err and not out.exists()
