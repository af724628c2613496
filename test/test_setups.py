"""Several placements in one calibration: setups, sessions, bad input, null directions."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvcal_ros.bag import open_session
from rvcal_ros.cli import main as cli_main
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.estimation.identifiability import analyse
from rvcal_ros.model import ModelError, load_model, model_from_dict
from rvcal_ros.poses.setups import SessionPart, SetupError, combine, recorded_setups
from rvcal_ros.planning.reachable import sample_reachable
from rvcal_ros.poses.session import load_poses
from rvcal_ros.simulate import perturb, simulate_session, write_session

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
CELLS = ROOT / 'config' / 'rv3aj_paper_cells.yaml'


@pytest.fixture(scope='module')
def cells():
    return load_model(CELLS)


@pytest.fixture(scope='module')
def sessions(cells, tmp_path_factory):
    """One session per setup of a shared true robot, written as the recorder writes."""
    tmp = tmp_path_factory.mktemp('setups')
    truth = perturb(cells, np.random.default_rng(31))
    truth.save(tmp / 'truth.yaml')
    paths = {}
    for k, name in enumerate(cells.setup_names):
        sim = simulate_session(cells, 30, seed=40 + k, truth=truth, rate_hz=40, hold_s=0.6,
                               setups=[k])
        paths[name] = tmp / f'S{name}'
        write_session(sim, cells, paths[name], captures=True)
    return tmp, truth, paths


def test_three_setups_recover_the_truth_within_4_sigma(cells):
    rng = np.random.default_rng(5)
    truth = perturb(cells, rng)
    q, S = [], []
    for k in range(3):
        qk = sample_reachable(truth, 30, rng, setup=k)
        q.append(qk + rng.normal(0, 1, qk.shape) * cells.q_sigma)
        S.append(np.full(30, k))
    res = calibrate(cells, np.concatenate(q), setup=np.concatenate(S))
    assert res.ident.held == ['A.pivot.y']            # the gauge: pivot A's hole
    for name, sd in res.std.items():
        err = res.calibrated.get(name) - truth.get(name)
        assert abs(err) < 4 * sd, (name, err, sd)
    # the robot is shared: each setup's pivot is its own
    assert res.calibrated.get('B.pivot.x') != res.calibrated.get('C.pivot.x')


def test_sessions_record_their_setup(sessions, cells):
    tmp, truth, paths = sessions
    opened = open_session(paths['B'])
    poses = load_poses(opened, cells)
    assert poses.source == 'captured' and len(poses.q) == 30
    assert recorded_setups(opened, poses) == ['B'] * 30


def test_calibrate_sessions_in_any_order(sessions, tmp_path, capsys):
    tmp, truth, paths = sessions
    r1, r2 = tmp_path / 'r1.yaml', tmp_path / 'r2.yaml'
    assert cli_main(['calibrate', str(paths['A']), str(paths['B']), str(paths['C']),
                     '--model', str(CELLS), '--out', str(r1), '--no-advice']) == 0
    out = capsys.readouterr().out
    assert 'setups: A 30/30, B 30/30, C 30/30' in out
    assert 'predicted distance error' in out and 'verdict' in out
    assert cli_main(['calibrate', str(paths['C']), str(paths['A']), str(paths['B']),
                     '--model', str(CELLS), '--setups', 'C,A,B', '--out', str(r2),
                     '--no-advice']) == 0
    a, b = yaml.safe_load(r1.read_text()), yaml.safe_load(r2.read_text())
    for k, e in a['parameters'].items():
        assert e['calibrated'] == pytest.approx(b['parameters'][k]['calibrated'], abs=1e-9)
    assert a['setups'] == {'A': {'poses': 30, 'used': 30}, 'B': {'poses': 30, 'used': 30},
                           'C': {'poses': 30, 'used': 30}}
    assert [s['setups'] for s in b['sessions']] == [['C'], ['A'], ['B']]
    assert a['accuracy']['distance_rms_mm'] == pytest.approx(b['accuracy']['distance_rms_mm'])


def _err(capsys) -> str:
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    return err


def test_setup_bad_input(sessions, tmp_path, capsys):
    tmp, truth, paths = sessions
    A, B, C = (str(paths[k]) for k in 'ABC')
    base = ['--model', str(CELLS), '--no-advice']
    # a recorded setup that disagrees with --setups
    assert cli_main(['calibrate', A, B, C, '--setups', 'B,A,C'] + base) == 2
    assert "recorded setup 'A' for pose 0 but --setups gives 'B'" in _err(capsys)
    # a different count of --setups than sessions
    assert cli_main(['calibrate', A, B, C, '--setups', 'A,B'] + base) == 2
    assert '--setups gives 2 names for 3 sessions' in _err(capsys)
    # --setups names a setup the model lacks
    assert cli_main(['calibrate', A, '--setups', 'D'] + base) == 2
    assert "--setups: setup 'D' is not in model" in _err(capsys)
    # a setup with no poses: refused, unless asked
    assert cli_main(['calibrate', A, B] + base) == 2
    assert 'setup C has no poses (the sessions give A, B)' in _err(capsys)
    assert cli_main(['calibrate', A, B, '--allow-missing-setups'] + base) == 0
    assert 'left out: C' in _err(capsys)
    # a setup used by a capture that the model lacks
    assert cli_main(['calibrate', A, '--model', str(PAPER)]) == 2
    assert "setup 'A' used by a capture in session" in _err(capsys)
    assert cli_main(['calibrate', A, '--model', str(PAPER), '--setups', 'A']) == 2
    assert 'has one placement' in _err(capsys)


def test_old_sessions_without_a_setup(cells, tmp_path, capsys):
    """
    A session that records no setup calibrates a single-placement model as before.

    For a model with setups it needs --setups.
    """
    paper = load_model(PAPER)
    sim = simulate_session(paper, 20, seed=3, rate_hz=40, hold_s=1.5)
    write_session(sim, paper, tmp_path / 'old')
    assert cli_main(['calibrate', str(tmp_path / 'old'), '--model', str(PAPER),
                     '--no-advice']) == 0
    capsys.readouterr()
    part = SessionPart('old', sim.hold_means(), None)
    with pytest.raises(SetupError, match='session old records no setup: give --setups'):
        combine(cells, [part])
    parts = [SessionPart(f'old{k}', sim.hold_means() + k * 1e-4, None) for k in range(3)]
    got = combine(cells, parts, ['B', 'A', 'C'])
    assert list(got.setup) == [0] * 20 + [1] * 20 + [2] * 20       # model order
    # a capture naming a setup the model lacks
    with pytest.raises(SetupError, match="setup 'Z' used by a capture in session x"):
        combine(cells, [SessionPart('x', sim.hold_means()[:2], ['A', 'Z'])])


def test_model_bars_and_setups_bad_input():
    d = load_model(CELLS).to_dict()
    d['setups'][1]['bar'] = 'long'
    with pytest.raises(ModelError, match="setup B: bar 'long' is not in bars"):
        model_from_dict(d, 'm.yaml')
    d = load_model(CELLS).to_dict()
    d['bars']['long'] = 400.0
    with pytest.raises(ModelError, match="bar 'long' is used by no setup"):
        model_from_dict(d, 'm.yaml')


def test_the_two_new_null_directions_are_named(cells):
    """
    The two new null directions are named.

    Every pivot rotated together with the joint-1 offset; with the base height free,
    every pivot height together with it.
    """
    d = cells.to_dict()
    d['free'] = d['free'] + ['J1.d']
    d['uncertainty'] = {'bar.main': 0.01}
    m = model_from_dict(d)
    rng = np.random.default_rng(2)
    q = np.concatenate([sample_reachable(m, 25, rng, setup=k) for k in range(3)])
    S = np.repeat(np.arange(3), 25)
    ident = analyse(m, q, setup=S)
    assert ident.rank == len(ident.free) - 2
    labels = set(ident.labels)
    assert labels == {'every pivot rotated together with the J1 offset',
                      'every pivot height together with the base height'}, ident.describe()
    heights = next(dd for dd, lab in zip(ident.null_directions, ident.labels)
                   if 'height' in lab)
    assert {'A.pivot.z', 'B.pivot.z', 'C.pivot.z', 'J1.d'} <= set(heights)


def test_plan_setups_writes_a_loadable_plan(tmp_path, capsys):
    out, poses = tmp_path / 'plan.yaml', tmp_path / 'poses.yaml'
    assert cli_main(['plan', '--model', str(ROOT / 'config' / 'rv3aj_paper_cups.yaml'),
                     '--setups', '3', '--poses', '10', '--pivot-region',
                     '150:450:3,-150:150:2,-250:-100:2', '--out', str(out),
                     '--poses-out', str(poses)]) == 0
    text = capsys.readouterr().out
    assert 'predicted distance error' in text and 'predicted max std' in text
    m = load_model(out)
    assert m.setup_names == ['A', 'B', 'C'] and m.n_setups == 3
    assert len({tuple(m.pivot_of(k)) for k in range(3)}) == 3
    assert {'A.pivot.x', 'B.pivot.z', 'C.pivot.y', 'J2.a'} <= set(m.free)
    data = yaml.safe_load(poses.read_text())
    assert list(data) == ['A', 'B', 'C'] and all(len(v) == 10 for v in data.values())
    assert set(data['B'][0]) == set(m.joint_names)


def test_plan_and_calibrate_workspace_bad_input(tmp_path, capsys):
    cups = str(ROOT / 'config' / 'rv3aj_paper_cups.yaml')
    cases = {'unknown joint': ("[{J1: 0, J2: 0, J3: 10, J4: 0, J5: 0, J9: 1}, "
                               "{J1: 1, J2: 0, J3: 10, J4: 0, J5: 0}]",
                               "names joint 'J9', which model"),
             'missing joint': ("[{J1: 0, J2: 0, J3: 10, J4: 0}, {J1: 1, J2: 0, J3: 10, "
                               "J4: 0, J5: 0}]", "pose 0 lacks joint 'J5'"),
             'outside limits': ("[{J1: 0, J2: 0, J3: 10, J4: 0, J5: 0}, "
                                "{J1: 0, J2: 150, J3: 10, J4: 0, J5: 0}]",
                                'pose 1 J2 = 150 deg is outside its limits [-45, 135]')}
    for name, (text, words) in cases.items():
        w = tmp_path / f'{name.replace(" ", "_")}.yaml'
        w.write_text(text)
        assert cli_main(['plan', '--model', cups, '--setups', '1', '--out',
                         str(tmp_path / 'p.yaml'), '--workspace', str(w)]) == 2, name
        assert words in _err(capsys), name


def test_planned_poses_and_placements_beat_random_ones():
    """
    The plan's criterion: I-optimal poses and planned placements beat random ones.

    I-optimal poses beat random ones at one placement, and the planned placements beat
    random ones of the same region (predicted distance RMS).
    """
    from rvcal_ros.planning import placements as PL
    cups = load_model(ROOT / 'config' / 'rv3aj_paper_cups.yaml')
    rng = np.random.default_rng(12)
    cand = PL.candidates(cups, cups.pivot[None], PL.model_bars(cups), 300, rng)[0]
    crit = PL.DistanceCriterion(cups, cand.q)
    A, owner = PL.full_rows([cand], [0])

    def rms(rows):
        return PL.distance_rms(rows.T @ rows, crit.M)
    best = rms(A[PL.i_optimal(A, owner, [15], crit.M)])
    rand = [rms(A[rng.choice(len(A), 15, False)]) for _ in range(10)]
    assert best < min(rand)
    region = ((150.0, 450.0, 3), (-150.0, 150.0, 2), (-250.0, -100.0, 2))
    cands = PL.candidates(cups, PL.pivot_grid(region), PL.model_bars(cups), 80, rng)
    crit = PL.DistanceCriterion(cups, PL.workspace_sample(cands, 120, rng))
    planned = PL.plan_from(cups, cands, crit, 2, 10)
    rand = [PL.random_setups(cups, cands, 2, 10, crit.M, rng) for _ in range(10)]
    assert planned.predicted_rms_mm < np.median(rand)
    assert planned.predicted_rms_mm <= planned.random_rms_mm


# ---------------------------------------------------------------- one session twice
def test_the_same_session_twice_is_refused(sessions, tmp_path, capsys):
    """
    A session given twice, by one path or two, or a copy of it: refused, naming both.

    Before: calibrated with every pose counted twice (a predicted accuracy too good).
    """
    import shutil
    tmp, truth, paths = sessions
    A, B, C = (str(paths[k]) for k in 'ABC')
    base = ['--model', str(CELLS), '--no-advice']
    assert cli_main(['calibrate', A, A, B, C, '--setups', 'A,A,B,C'] + base) == 2
    err = _err(capsys)
    assert f'session {A} is given twice (arguments 1 and 2), recorder session SA' in err
    assert len(err.strip().splitlines()) == 1
    inner = str(paths['A'] / 'SA_0.mcap')            # the bag folder and its file
    assert cli_main(['calibrate', A, B, inner, C, '--setups', 'A,B,A,C'] + base) == 2
    assert f'sessions {A} and {inner} (arguments 1 and 3) are the same file' in _err(capsys)
    copy = tmp_path / 'SA_copy'
    shutil.copytree(paths['A'], copy)
    assert cli_main(['calibrate', A, B, C, str(copy)] + base) == 2
    assert (f'sessions {A} and {copy} (arguments 1 and 4) are one recording (both name '
            'recorder session SA)') in _err(capsys)
    # without a session id (an old log): the same poses
    q = np.arange(15.0).reshape(3, 5) * 0.01
    with pytest.raises(SetupError, match=r'sessions a and b \(arguments 1 and 2\) hold the '
                                         r'same 3 poses'):
        combine(cells_model(), [SessionPart('a', q, None), SessionPart('b', q, None)],
                ['A', 'B'])


def cells_model():
    return load_model(CELLS)


# ---------------------------------------------------------------- a setup with too few poses
@pytest.mark.parametrize('n, says', [(1, 'which 1 pose cannot determine'),
                                     (3, 'which 3 poses fit exactly, telling nothing')])
def test_a_setup_with_too_few_poses_is_named(sessions, tmp_path, capsys, n, says):
    """
    A setup with fewer poses than its placement adds parameters is named, not 'degenerate'.

    Before: "degenerate pose set ... capture poses that move every joint" for 1 pose, and
    for 3 a calibration that its poses could not inform. With --allow-missing-setups it is
    left out and its poses are listed as skipped.
    """
    tmp, truth, paths = sessions
    cells = cells_model()
    sim = simulate_session(cells, n, seed=77, truth=truth, rate_hz=40, hold_s=0.6, setups=[1])
    few = tmp_path / 'SB_few'
    write_session(sim, cells, few, captures=True)
    A, C = str(paths['A']), str(paths['C'])
    base = ['--model', str(CELLS), '--no-advice']
    assert cli_main(['calibrate', A, str(few), C] + base) == 2
    err = _err(capsys)
    assert (f"setup 'B' has {n} pose{'s' if n > 1 else ''}: its placement adds 3 parameter "
            'combinations (B.pivot.x, B.pivot.y, B.pivot.z), ' + says) in err
    assert 'capture at least 4 there, or leave it out (--allow-missing-setups' in err
    assert 'degenerate' not in err
    out = tmp_path / 'r.yaml'
    assert cli_main(['calibrate', A, str(few), C, '--allow-missing-setups', '--out', str(out)]
                    + base) == 0
    assert f"setup 'B' has {n} pose" in _err(capsys)
    r = yaml.safe_load(out.read_text())
    assert r['poses']['total'] == 60 + n and r['poses']['used'] <= 60
    assert [s['index'] for s in r['poses']['skipped']] == list(range(30, 30 + n))
    assert all("setup 'B' has" in s['reason'] for s in r['poses']['skipped'])
    assert set(r['setups']) == {'A', 'C'}
