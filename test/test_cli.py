"""The rvcal command line: end to end on simulated sessions, and bad input."""
import subprocess
import sys

import pytest
import yaml

from conftest import PAPER, ROOT


def rvcal(*args, check=None):
    p = subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *map(str, args)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    if check is not None:
        assert p.returncode == check, p.stderr
    return p


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp('sim')
    rvcal('simulate', '--model', PAPER, '--out', d / 'bag', '--poses', 30, '--seed', 4,
          '--truth-out', d / 'truth.yaml', '--gross', 2, '--rate', 50, check=0)
    return d


def test_calibrate_simulated_session(session):
    out = session / 'result.yaml'
    p = rvcal('calibrate', session / 'bag', '--model', PAPER, '--out', out, '--true-model',
              session / 'truth.yaml', '--plot', session / 'r.png', check=0)
    assert 'J1.theta_offset [deg]' in p.stdout
    r = yaml.safe_load(out.read_text())
    assert r['rvcal_result'] == 1 and r['identifiability']['rank'] == 10
    assert r['identifiability']['free'] == 10 and r['identifiability']['held'] == []
    assert len(r['poses']['rejected']) == 2 and r['poses']['total'] == 30
    assert (session / 'r.png').read_bytes()[:4] == b'\x89PNG'
    truth = yaml.safe_load((session / 'truth.yaml').read_text())
    j4a = next(j['a'] for j in truth['joints'] if j['name'] == 'J4')
    assert abs(r['parameters']['J4.a']['calibrated'] - j4a) < 6 * r['parameters']['J4.a']['std']


def test_strict_accepts_the_shipped_model_and_writes_nothing_when_it_exits_3(session,
                                                                             tmp_path):
    from conftest import PAPER_FREE_11
    out = tmp_path / 'ok.yaml'
    p = rvcal('calibrate', session / 'bag', '--model', PAPER, '--strict', '--out', out)
    assert p.returncode == 0 and out.exists(), p.stderr
    # the paper's own set (pivot.y free too) is not identifiable: exit 3, nothing written
    m = yaml.safe_load(PAPER.read_text())
    m['free'] = PAPER_FREE_11
    model = tmp_path / 'paper11.yaml'
    model.write_text(yaml.safe_dump(m))
    out, plot = tmp_path / 'r.yaml', tmp_path / 'r.png'
    p = rvcal('calibrate', session / 'bag', '--model', model, '--strict', '--out', out,
              '--plot', plot)
    assert p.returncode == 3, p.stderr
    assert not out.exists() and not plot.exists()
    assert 'not identifiable' in p.stderr and 'nothing written' in p.stderr
    assert 'rotation about J1 axis' in p.stdout        # the summary says why


def test_strict_accepts_free_auto_whose_holds_are_the_gauge(tmp_path):
    model, S, out = tmp_path / 'ur.yaml', tmp_path / 'S.csv', tmp_path / 'r.yaml'
    rvcal('import', ROOT / 'config' / 'ur5e.urdf', '--base', 'base_link', '--tip', 'tool0',
          '--ball', '0,0,120', '--pivot', '500,-200,80', '--bar', '400', '--out', model,
          check=0)
    rvcal('simulate', '--model', model, '--out', S, '--poses', 40, check=0)
    p = rvcal('calibrate', S, '--model', model, '--strict', '--out', out)
    assert p.returncode == 0 and out.exists(), p.stderr
    r = yaml.safe_load(out.read_text())
    assert r['identifiability']['held']          # the gauge holds, not a refusal
    assert 'act on: nothing' in p.stdout


def test_single_mcap_and_info(session, tmp_path):
    f = tmp_path / 's.mcap'
    rvcal('simulate', '--model', PAPER, '--out', f, '--poses', 15, '--rate', 50, check=0)
    p = rvcal('info', f, '--model', PAPER, check=0)
    assert '/joint_states' in p.stdout and '15 poses extracted' in p.stdout


def _one_line_error(p):
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'Traceback' not in p.stderr, p.stderr
    return lines[0]


def test_bad_inputs_exit_2_with_one_line(session, tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'\x00\x01garbage' * 100)
    folder = tmp_path / 'empty'
    folder.mkdir()
    notyaml = tmp_path / 'm.yaml'
    notyaml.write_text('joints: [oops\n')
    unknown = tmp_path / 'u.yaml'
    d = yaml.safe_load(PAPER.read_text())
    d['free'].append('J7.a')
    unknown.write_text(yaml.safe_dump(d))
    renamed = tmp_path / 'r.yaml'
    d = yaml.safe_load(PAPER.read_text())
    d['joints'][4]['name'] = 'wrist_roll'
    d['free'] = [f for f in d['free']]
    renamed.write_text(yaml.safe_dump(d))
    from rvcal_ros.bag import SessionWriter
    from rvcal_ros.bag.cdr import encode_string
    nojs = tmp_path / 'nojs'
    with SessionWriter(nojs) as w:
        w.add_topic('/rvcal/events', 'std_msgs/msg/String')
        w.write('/rvcal/events', encode_string('{}'), 1, 1)
    short = tmp_path / 'short'
    rvcal('simulate', '--model', PAPER, '--out', short, '--poses', 5, '--rate', 50, check=0)
    blind = tmp_path / 'blind.yaml'
    d = yaml.safe_load(PAPER.read_text())
    d['free'] = ['J5.theta_offset']
    blind.write_text(yaml.safe_dump(d))
    cases = [
        (('calibrate', nojs, '--model', PAPER), 'no sensor_msgs/msg/JointState'),
        (('calibrate', short, '--model', PAPER), 'too few'),
        (('calibrate', session / 'bag', '--model', blind), 'identifiable'),
        (('calibrate', tmp_path / 'missing', '--model', PAPER), 'not found'),
        (('calibrate', folder, '--model', PAPER), ''),
        (('calibrate', junk, '--model', PAPER), ''),
        (('calibrate', session / 'bag', '--model', notyaml), 'YAML'),
        (('calibrate', session / 'bag', '--model', unknown), 'J7.a'),
        (('calibrate', session / 'bag', '--model', renamed), 'wrist_roll'),
        (('calibrate', session / 'bag', '--model', tmp_path / 'nomodel.yaml'), 'not found'),
        (('simulate', '--model', PAPER, '--out', session / 'bag'), 'exists'),
    ]
    for args, words in cases:
        line = _one_line_error(rvcal(*args))
        assert words in line, line


def test_calibrate_a_bag_written_by_rosbags(tmp_path, paper_model):
    """
    Calibrate a bag of an independent writer (the rosbags library).

    Another topic, joints in another order plus a gripper joint, a few NaN and
    mismatched messages.
    """
    import numpy as np
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from rvcal_ros.simulate import simulate_session
    sim = simulate_session(paper_model, 25, seed=21, rate_hz=50, hold_s=1.5)
    store = get_typestore(Stores.ROS2_JAZZY)
    JS = 'sensor_msgs/msg/JointState'
    JointState = store.types[JS]
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    names = ['gripper'] + paper_model.joint_names[::-1]
    path = tmp_path / 'rosbags_bag'
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    t0 = 1_700_000_000 * 10**9
    with writer:
        conn = writer.add_connection('/arm/joint_states', JS, typestore=store)
        for i, (t, q) in enumerate(zip(sim.t, sim.q)):
            ns = t0 + int(t * 1e9)
            pos = np.concatenate(([0.01], q[::-1]))
            if i in (10, 500):
                pos[2] = np.nan
            nm = names[:-1] if i == 700 else names
            msg = JointState(Header(Time(ns // 10**9, ns % 10**9), ''), nm, pos,
                             np.array([]), np.array([]))
            writer.write(conn, ns, store.serialize_cdr(msg, JS))
    out = tmp_path / 'r.yaml'
    p = rvcal('calibrate', path, '--model', PAPER, '--out', out, check=0)
    assert '25 poses extracted from /arm/joint_states' in p.stderr
    assert 'skipped messages' in p.stderr and 'nan_or_inf' in p.stderr
    r = yaml.safe_load(out.read_text())
    for name, e in r['parameters'].items():
        if e['status'] == 'estimated':
            assert abs(e['calibrated'] - sim.truth.get(name)) < 6 * e['std'], name


def test_plan_next_and_report_on_a_session(session, tmp_path):
    p = rvcal('plan', '--model', PAPER, '--next', session / 'bag', '-k', 3, check=0)
    assert 'uncovered' in p.stdout and 'J2' in p.stdout
    out = tmp_path / 'res.yaml'
    rvcal('calibrate', session / 'bag', '--model', PAPER, '--out', out, check=0)
    rvcal('report', out, session / 'bag', '--out', tmp_path / 'rep.png', check=0)
    assert (tmp_path / 'rep.png').read_bytes()[:4] == b'\x89PNG'


def test_a_bug_is_not_reported_as_bad_input(session, monkeypatch):
    """
    A programming error escapes the CLI's bad-input handler.

    Here a numpy shape error inside the engine: traceback and exit 1, not 'error: ...'
    and exit 2.
    """
    import numpy as np

    from rvcal_ros import cli, pipeline

    def broken(*args, **kwargs):
        return np.zeros((2, 3)) @ np.zeros((4, 5))

    monkeypatch.setattr(pipeline, 'calibrate', broken)     # the engine the CLI calls
    with pytest.raises(ValueError, match='mismatch'):
        cli.main(['calibrate', str(session / 'bag'), '--model', str(PAPER)])
    # and as a process: Python's traceback, exit 1
    code = ('import sys, numpy as np; from rvcal_ros import cli, pipeline; '
            'pipeline.calibrate = lambda *a, **k: np.zeros((2, 3)) @ np.zeros((4, 5)); '
            f'sys.exit(cli.main(["calibrate", {str(session / "bag")!r}, "--model", '
            f'{str(PAPER)!r}]))')
    p = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1 and 'Traceback' in p.stderr and 'error:' not in p.stderr


# ----- a new user's first steps ------------------------------------------------------------
@pytest.mark.parametrize('args, words', [
    (('simulate', '--model'), 'expected one argument'),
    (('simulate', '--model', PAPER), 'required: --out'),
    (('calibrate', 'S', '--model', PAPER, '--bogus'), 'unrecognized arguments: --bogus'),
    (('plan', '--model', PAPER, '--setups', 'two'), "invalid int value: 'two'"),
    (('nosuch',), "invalid choice: 'nosuch'"),
])
def test_argument_errors_are_one_line(args, words):
    line = _one_line_error(rvcal(*args))
    assert words in line and '--help' in line, line
    assert _one_line_error(rvcal('calibrate', '--model', PAPER)).endswith(
        'leave out --model to ask the running calibrator')


def test_help_shows_defaults_and_every_command_says_what_it_does():
    text = rvcal('simulate', '--help', check=0).stdout
    assert '(default: 50)' in text and '(default: 100.0)' in text and '--truth-out' in text
    assert '(default: None)' not in text
    for cmd, words in (('info', 'complete'), ('repair', 'nothing is written'),
                       ('capture', 'Exit 0 done, 3 refused'), ('calibrate', 'Without SESSION')):
        assert words in ' '.join(rvcal(cmd, '--help', check=0).stdout.split()), cmd
    listed = rvcal('--help', check=0).stdout
    for cmd in ('calibrate', 'simulate', 'info', 'repair', 'plan', 'report', 'demo', 'replay',
                'import', 'export', 'capture', 'discard', 'reset'):
        assert cmd in listed


def test_truth_out_writes_and_true_model_reads(tmp_path):
    bag, truth = tmp_path / 'bag', tmp_path / 'truth.yaml'
    p = rvcal('simulate', '--model', PAPER, '--out', bag, '--poses', 20, '--rate', 50,
              '--truth-out', truth, check=0)
    assert truth.exists() and f'truth in {truth}' in p.stdout
    for option in ('--true-model', '--truth'):           # --truth: the same option here
        p = rvcal('calibrate', bag, '--model', PAPER, option, truth, check=0)
        assert 'true' in p.stdout.split('parameter', 1)[1].splitlines()[0], option
    # the old simulate --truth still writes, and says what it is called now
    old = tmp_path / 'old.yaml'
    p = rvcal('simulate', '--model', PAPER, '--out', tmp_path / 'bag2', '--poses', 5,
              '--rate', 50, '--truth', old, check=0)
    assert old.exists() and '--truth-out' in p.stderr


def test_repair_of_a_complete_session_writes_nothing(session):
    files = {f: f.read_bytes() for f in (session / 'bag').iterdir()}
    p = rvcal('repair', session / 'bag', check=0)
    assert 'complete, nothing to repair' in p.stdout
    assert {f: f.read_bytes() for f in (session / 'bag').iterdir()} == files   # no .bak


# ---------------------------------------------------------------- hints, gaps
def _write_stream(path, names, t, q, t0=1_700_000_000_000_000_000):
    from rvcal_ros.bag import SessionWriter
    from rvcal_ros.bag.cdr import encode_joint_state
    with SessionWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState', 'best_effort')
        for ti, qi in zip(t, q):
            ns = t0 + int(round(ti * 1e9))
            w.write('/joint_states', encode_joint_state(ns, names, qi), ns, ns)
    return path


def test_no_pose_says_how_still_the_stream_was(tmp_path, paper_model):
    """
    Encoder noise above the still tolerance: the line says what tolerance takes the holds.

    Before: "no poses to calibrate from (0 poses extracted ... samples)" and no hint.
    """
    from rvcal_ros.simulate import simulate_session
    sim = simulate_session(paper_model, 20, seed=2, rate_hz=100, hold_s=2.0,
                           sample_noise_deg=0.05)
    path = _write_stream(tmp_path / 'noisy.mcap', paper_model.joint_names, sim.t, sim.q)
    line = _one_line_error(rvcal('calibrate', path, '--model', PAPER))
    assert 'no poses to calibrate from (0 poses extracted from /joint_states' in line
    assert 'no 0.5 s window was still within 0.1 deg: the stillest moved' in line
    assert 'the stream runs at about 100 Hz' in line
    tol = float(line.split('--still-tolerance ')[1].split()[0])
    holds = int(line.split(' would take ')[1].split()[0])
    assert 0.1 < tol <= 1.0 and holds == 20
    p = rvcal('calibrate', path, '--model', PAPER, '--still-tolerance', tol, check=0)
    assert '20 poses extracted from /joint_states' in p.stderr


def test_a_near_miss_joint_name_is_shown(tmp_path, paper_model):
    import numpy as np
    names = ['J1 '] + paper_model.joint_names[1:]
    t = np.arange(0, 3, 0.01)
    path = _write_stream(tmp_path / 'space.mcap', names, t, np.zeros((len(t), 5)))
    line = _one_line_error(rvcal('calibrate', path, '--model', PAPER))
    assert ("joint J1 is in no message on /joint_states (names seen: 'J1 ', J2, J3, J4, J5; "
            "nearest: 'J1' -> 'J1 ' (trailing white space)") in line
    path = _write_stream(tmp_path / 'case.mcap', ['j1'] + names[1:], t, np.zeros((len(t), 5)))
    assert "'J1' -> 'j1' (case differs)" in _one_line_error(rvcal('calibrate', path, '--model',
                                                                  PAPER))


def test_dropouts_between_holds_are_named(tmp_path, paper_model):
    """
    48 holds, the motion before every 4th lost: 48 poses, and the 11 gaps named.

    Before: 37 poses, and a refusal ("the fit moved J2.a from 115 to 5.7e-15 mm").
    """
    import numpy as np
    from rvcal_ros.simulate import simulate_session
    sim = simulate_session(paper_model, 48, seed=5, rate_hz=100, hold_s=2.0)
    keep = np.ones(len(sim.t), dtype=bool)
    for h in range(4, 48, 4):
        keep[sim.holds[h - 1][1]:sim.holds[h][0]] = False
    path = _write_stream(tmp_path / 'lossy.mcap', paper_model.joint_names, sim.t[keep],
                         sim.q[keep])
    out = tmp_path / 'r.yaml'
    p = rvcal('calibrate', path, '--model', PAPER, '--out', out, '--no-advice', check=0)
    assert '48 poses extracted from /joint_states' in p.stderr
    assert '11 gaps in the stream (' in p.stderr and 's): each ends a still stretch' in p.stderr
    gaps = yaml.safe_load(out.read_text())['poses']['gaps']
    assert len(gaps) == 11 and all(g['session'] == str(path) for g in gaps)
    first = sim.t[sim.holds[3][1] - 1]                   # the last sample before the first
    assert gaps[0]['at_s'] == pytest.approx(first, abs=1e-3)
    assert all(0.5 < g['length_s'] < 5 for g in gaps)


def rvcal_closed_stdout(*args, cwd=ROOT):
    """Run rvcal with stdout a pipe whose reader has gone (``| head`` after its lines)."""
    import os
    r, w = os.pipe()
    os.close(r)                             # every write to w: EPIPE
    try:
        return subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *map(str, args)],
                              cwd=cwd, stdout=w, stderr=subprocess.PIPE, text=True,
                              timeout=300)
    finally:
        os.close(w)


def test_a_closed_stdout_loses_no_file_and_is_not_an_error(session, tmp_path):
    """
    ``rvcal calibrate ... --out R.yaml | head -2`` exited 2 and wrote nothing.

    Every command that writes files and prints: the files are written before the summary,
    and a closed stdout ends quietly, exit 0, every file complete.
    """
    bag, t = session / 'bag', tmp_path
    res, plot = t / 'R.yaml', t / 'R.png'
    cases = [
        (['calibrate', bag, '--model', PAPER, '--out', res, '--plot', plot], [res, plot]),
        (['verify', res, bag, '--allow-fitted', '--out', t / 'V.yaml'], [t / 'V.yaml']),
        (['table', bag, '--model', PAPER, '--out', t / 'P.csv'], [t / 'P.csv']),
        (['plan', '--model', PAPER, '--poses', 12, '--out', t / 'poses.yaml', '--plot',
          t / 'cov.png'], [t / 'poses.yaml', t / 'cov.png']),
        (['plan', '--model', PAPER, '--next', bag, '-k', 3, '--out', t / 'next.yaml'],
         [t / 'next.yaml']),
        (['export', res, '--out', t / 'cal.urdf'], [t / 'cal.urdf']),
        (['report', res, bag, '--out', t / 'rep.png'], [t / 'rep.png']),
        (['simulate', '--model', PAPER, '--out', t / 'sim', '--poses', 5, '--rate', 50,
          '--truth-out', t / 'truth.yaml'], [t / 'sim', t / 'truth.yaml']),
        (['info', bag, '--model', PAPER], []),
        (['export', res, '--out', '-'], []),          # the URDF itself on stdout
    ]
    for args, files in cases:
        p = rvcal_closed_stdout(*args)
        assert p.returncode == 0, (args[0], p.stderr)
        assert 'error' not in p.stderr.lower() and 'Traceback' not in p.stderr, p.stderr
        for f in files:
            assert f.exists(), (args[0], f)
    r = yaml.safe_load(res.read_text())
    assert r['rvcal_result'] == 1 and r['poses']['total'] == 30
    assert plot.read_bytes()[:4] == b'\x89PNG'
    assert yaml.safe_load((t / 'V.yaml').read_text())
    assert (t / 'cal.urdf').read_text().rstrip().endswith('</robot>')


def test_info_prints_lines_for_a_person(session):
    """No Python dict or list reprs, no raw nanoseconds: times in ISO 8601 UTC and seconds."""
    p = rvcal('info', session / 'bag', check=0)
    assert '{' not in p.stdout and '[' not in p.stdout and '_ns' not in p.stdout, p.stdout
    assert '  /joint_states: ' in p.stdout and ' messages (sensor_msgs/msg/JointState)' \
        in p.stdout
    assert 'complete: yes' in p.stdout and 'metadata: rvcal_model' in p.stdout
    import re
    assert re.search(r'^start: \d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z', p.stdout, re.M), p.stdout
    assert re.search(r'^duration: \d+\.\d{3} s$', p.stdout, re.M), p.stdout


def test_report_takes_several_sessions_as_calibrate_and_verify_do(
        session, tmp_path, monkeypatch):
    """``rvcal report R.yaml S1 S2``: the coverage panel shows the poses of both."""
    import rvcal_ros.output.report as report
    from rvcal_ros.cli import main
    res = tmp_path / 'R.yaml'
    rvcal('calibrate', session / 'bag', '--model', PAPER, '--out', res, check=0)
    other = tmp_path / 'other.mcap'
    rvcal('simulate', '--model', PAPER, '--out', other, '--poses', 12, '--rate', 50,
          '--seed', 9, check=0)
    seen = []
    real = report.write_report

    def spy(data, out, session_q=None, **kw):
        seen.append(None if session_q is None else len(session_q))
        return real(data, out, session_q=session_q, **kw)
    monkeypatch.setattr(report, 'write_report', spy)
    assert main(['report', str(res), str(session / 'bag'), str(other), '--out',
                 str(tmp_path / 'rep.png')]) == 0
    assert seen == [30 + 12]
    assert (tmp_path / 'rep.png').read_bytes()[:4] == b'\x89PNG'


def test_simulate_refuses_an_existing_session_naming_force_which_replaces_it(tmp_path):
    """Rerunning the README's offline block stopped at "work/session exists": say how."""
    out = tmp_path / 'session'
    rvcal('simulate', '--model', PAPER, '--out', out, '--poses', 4, '--rate', 50, check=0)
    before = sorted(f.name for f in out.iterdir())
    p = rvcal('simulate', '--model', PAPER, '--out', out, '--poses', 4, '--rate', 50)
    assert p.returncode == 2 and '--force' in _one_line_error(p), p.stderr
    p = rvcal('simulate', '--model', PAPER, '--out', out, '--poses', 6, '--rate', 50,
              '--force', check=0)
    assert sorted(f.name for f in out.iterdir()) == before
    p = rvcal('info', out, '--model', PAPER, check=0)
    assert '6 poses extracted' in p.stdout, p.stdout
    # not a session: refused, nothing removed
    (tmp_path / 'notes').mkdir()
    (tmp_path / 'notes' / 'thesis.tex').write_text('x')
    p = rvcal('simulate', '--model', PAPER, '--out', tmp_path / 'notes', '--force')
    assert 'sessions only' in _one_line_error(p)
    assert (tmp_path / 'notes' / 'thesis.tex').read_text() == 'x'


def test_an_output_path_that_would_lose_data_is_refused_before_any_work(session, tmp_path):
    """
    ``--out S/metadata.yaml`` overwrote the session's metadata (the session unreadable).

    A missing folder or a figure format matplotlib lacks failed only after the work (a
    traceback for ``--plot r.txt``, the result file already written): refused first.
    """
    import shutil
    bag = tmp_path / 'bag'
    shutil.copytree(session / 'bag', bag)
    meta = (bag / 'metadata.yaml').read_bytes()
    res = tmp_path / 'R.yaml'
    for args, words in (
            (['--out', bag / 'metadata.yaml'], 'is a file of session'),
            (['--out', PAPER], 'is the input'),
            (['--out', tmp_path / 'nodir' / 'R.yaml'], 'no folder'),
            (['--out', res, '--plot', tmp_path / 'r.txt'], 'a figure is written as'),
            (['--out', tmp_path / 'R.png', '--plot', tmp_path / 'R.png'], 'name the same file'),
            (['--out', tmp_path], 'is a folder')):
        p = rvcal('calibrate', bag, '--model', PAPER, *args)
        assert words in _one_line_error(p), (args, p.stderr)
        assert 'poses' not in p.stderr, p.stderr          # refused before reading it
    assert (bag / 'metadata.yaml').read_bytes() == meta and not res.exists()
    rvcal('calibrate', bag, '--model', PAPER, '--out', res, check=0)
    p = rvcal('verify', res, bag, '--out', bag / 'bag_0.mcap')
    assert 'is a file of session' in _one_line_error(p)
    p = rvcal('report', res, bag, '--out', tmp_path / 'rep.txt')
    assert 'a figure is written as' in _one_line_error(p)
    p = rvcal('table', bag, '--model', PAPER, '--out', bag / 'poses.csv')
    assert 'is a file of session' in _one_line_error(p)
    p = rvcal('export', res, '--out', res)
    assert 'is the input' in _one_line_error(p)
    assert sorted(f.name for f in bag.iterdir()) == ['bag_0.mcap', 'metadata.yaml']


def test_a_result_that_cannot_be_written_whole_leaves_the_old_one(session, tmp_path):
    """A full disk (a file size limit here) halfway: the old result file stays whole."""
    import resource
    import signal
    res, ver = tmp_path / 'R.yaml', tmp_path / 'V.yaml'
    rvcal('calibrate', session / 'bag', '--model', PAPER, '--out', res, check=0)
    rvcal('verify', res, session / 'bag', '--allow-fitted', '--out', ver, check=0)
    old = {f: f.read_bytes() for f in (res, ver)}
    for f, cmd in ((res, ['calibrate', session / 'bag', '--model', PAPER, '--out', res]),
                   (ver, ['verify', res, session / 'bag', '--allow-fitted', '--out', ver])):
        size = len(old[f]) // 2

        def limit():
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)       # EFBIG instead of a kill
            resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
        p = subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *map(str, cmd)], cwd=ROOT,
                           capture_output=True, text=True, timeout=120, preexec_fn=limit)
        assert p.returncode == 2 and 'Traceback' not in p.stderr, p.stderr
        line = p.stderr.splitlines()[-1]
        assert 'not written (File too large): the old file is kept' in line, p.stderr
        assert f.read_bytes() == old[f]
    assert sorted(f.name for f in tmp_path.iterdir()) == ['R.yaml', 'V.yaml']   # no temporary
