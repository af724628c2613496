"""
Every command block of docs/*.md, run page by page as a reader would type it.

A command block is a fenced block (```sh or unlabelled) or an indented one whose first
command is one of rvcal's (``rvcal``, ``rvcal_<node>``), ``ros2``, ``make`` or ``mkdir``;
a YAML, Python or CSV block, or the code layout in method.md, is not. The blocks are
found anew on every run, so a block a page gains is run too. A block is left out only
when the line just before it (blank lines aside) says why::

    <!-- docs-test: skip: REASON -->

Each page runs in a fresh folder holding a copy of ``config/`` and the example files the
pages name for a reader's own (made with rvcal itself, once): ``robot.urdf`` (the example
UR5e), ``SESSION`` (a simulated session of it), ``result.yaml`` and ``RESULT.yaml`` (a
calibration of the same arm from another session, so that SESSION is held out),
``program.yaml`` (a controller's joint targets, three). Read as in a synopsis,
``[--...]`` parts are optional and left out, and ``SESSION...`` is one session. A line
ending in ``&``, or starting a node (``rvcal_recorder`` ...), starts a background process;
after the block's commands each of them must still run and show on the ROS graph, then
it is stopped (SIGTERM) and must exit 0. A calibration whose verdict is not ``ok``
(``NOT MET``, ``NOT PROVEN``) is one the page says beforehand (within the 12 lines
before the block). The ros2 CLI is not on PyPI: the docs' blocks use ``rvcal param`` and
``rvcal status``; a ``ros2 launch`` block is skipped (test_launch.py covers the file).
"""
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import REPO, RosClient, ros_env
from test_readme import shell_commands

SKIP = re.compile(r'<!--\s*docs-test:\s*skip:\s*(.+?)\s*-->')
COMMAND = re.compile(r'(rvcal(_\w+)?|ros2|make|mkdir)$')
NODES = re.compile(r'rvcal_(recorder|calibrator|sim_arm|compensator|replay)$')
PAGES = sorted((REPO / 'docs').glob('*.md'))

# a controller's program: joint targets (deg) planned with the nominal model, away from
# the UR5e's singularities
PROGRAM = '''\
- {name: pick, shoulder_pan_joint: 0.0, shoulder_lift_joint: -90.0, elbow_joint: 90.0,
   wrist_1_joint: -90.0, wrist_2_joint: 60.0, wrist_3_joint: 0.0}
- {name: place, shoulder_pan_joint: 45.0, shoulder_lift_joint: -70.0, elbow_joint: 80.0,
   wrist_1_joint: -100.0, wrist_2_joint: 60.0, wrist_3_joint: 30.0}
- {name: home, shoulder_pan_joint: -30.0, shoulder_lift_joint: -110.0, elbow_joint: 100.0,
   wrist_1_joint: -80.0, wrist_2_joint: 70.0, wrist_3_joint: -20.0}
'''


def command_blocks(text: str) -> list[tuple[int, str | None, list[str]]]:
    """Return (line number, skip reason or None, commands) of every command block."""
    lines = text.splitlines()
    found, i = [], 0
    while i < len(lines):
        raw, body, start = lines[i], None, i
        fence = re.match(r'```\s*([a-z]*)\s*$', raw)
        if fence:
            j = i + 1
            while j < len(lines) and not lines[j].startswith('```'):
                j += 1
            if fence.group(1) in ('', 'sh', 'bash', 'shell', 'console'):
                body = lines[i + 1:j]
            i = j + 1
        elif raw.startswith('    ') and raw.strip() and (i == 0 or not lines[i - 1].strip()):
            j = i
            while j < len(lines) and (lines[j].startswith('    ') or not lines[j].strip()):
                j += 1
            body = [x[4:] for x in lines[i:j]]
            i = j
        else:
            i += 1
            continue
        commands = join_lines(body or [])
        if not commands or not COMMAND.match(commands[0].split()[0]):
            continue
        k = start - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        skip = SKIP.search(lines[k]) if k >= 0 else None
        found.append((start + 1, skip.group(1) if skip else None, commands))
    return found


def join_lines(body: list[str]) -> list[str]:
    """Return the block's commands: continuations joined, comments and [...] parts dropped."""
    out = []
    for cmd in shell_commands(body):
        while True:                         # optional parts, nested ones too
            shorter = re.sub(r'\[--[^\[\]]*\]', '', cmd)
            if shorter == cmd:
                break
            cmd = shorter
        cmd = ' '.join(cmd.replace('SESSION...', 'SESSION').split())
        if cmd:
            out.append(cmd)
    return out


def test_blocks_are_found_joined_and_skipped_only_with_a_reason():
    text = ('x\n\n    rvcal a --b \\\n        c   # note\n    rvcal d [--e F] -p x:=[1,2]\n\n'
            '```yaml\nrvcal: 1\n```\n\n    rvcal_ros/model/   the layout\n\n'
            '<!-- docs-test: skip: needs a UR controller -->\n\n```sh\nros2 launch x y\n'
            '```\n```\nrvcal e SESSION...\n```\n')
    assert command_blocks(text) == [(3, None, ['rvcal a --b c', 'rvcal d -p x:=[1,2]']),
                                    (15, 'needs a UR controller', ['ros2 launch x y']),
                                    (18, None, ['rvcal e SESSION'])]


@pytest.fixture(scope='module')
def examples(tmp_path_factory):
    """
    Make a folder with config/ and the example files the pages name (with rvcal).

    Once per run: under pytest-xdist the workers share it (the run's temporary root,
    the parent of each worker's own, under a lock), as the pages live and not live
    run on both workers; each page copies it into a folder of its own.
    """
    if not os.environ.get('PYTEST_XDIST_WORKER'):
        return _make_examples(tmp_path_factory.mktemp('doc_examples'))
    import fcntl
    root = tmp_path_factory.getbasetemp().parent           # .../pytest-N, this run's
    home = root / 'doc_examples'
    with open(root / 'doc_examples.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / 'doc_examples.done').exists():
            shutil.rmtree(home, ignore_errors=True)         # a worker that failed midway
            home.mkdir()
            _make_examples(home)
            (root / 'doc_examples.done').touch()
    return home


def _make_examples(home: Path) -> Path:
    shutil.copytree(REPO / 'config', home / 'config')
    env = _env(home.parent)
    shutil.copy(home / 'config' / 'ur5e.urdf', home / 'robot.urdf')
    (home / 'work').mkdir()          # as the README's first command makes it
    for cmd in ('rvcal import config/ur5e.urdf --base base_link --tip tool0 --ball 0,0,120 '
                '--pivot 500,-200,80 --bar 400 --out ur.yaml',
                'rvcal simulate --model ur.yaml --out SESSION --poses 80 --truth-out truth.yaml',
                # the result: another day's poses of the same arm, so that SESSION is
                # held out for the pages' `rvcal verify RESULT.yaml SESSION`
                'rvcal simulate --model ur.yaml --out train --poses 80 --seed 5 '
                '--true-model truth.yaml',
                'rvcal calibrate train --model ur.yaml --out result.yaml'):
        p = subprocess.run(cmd, shell=True, cwd=str(home), env=env, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, f'{cmd}\n{p.stderr[-2000:]}'
    shutil.copy(home / 'result.yaml', home / 'RESULT.yaml')
    (home / 'program.yaml').write_text(PROGRAM)
    return home


def _env(tmp: Path) -> dict:
    env = ros_env(tmp)
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    return env


def _on_graph(c: RosClient, name: str) -> bool:
    return any(n.endswith(name) for n, _ in c.node.get_node_names_and_namespaces())


def _runnable(page: Path) -> list:
    return [(n, cmds) for n, skip, cmds in command_blocks(page.read_text(encoding='utf-8'))
            if skip is None]


WITH_BLOCKS = [p for p in PAGES if _runnable(p)]


def _starts_nodes(page: Path) -> bool:
    return any(cmd.endswith('&') or NODES.match(cmd.split()[0])
               for _, cmds in _runnable(page) for cmd in cmds)


# a page that starts nodes is a live test (one worker, one at a time: conftest.py);
# the others run beside them
PARAMS = [pytest.param(p, id=p.stem, marks=[pytest.mark.live]
                       if _starts_nodes(p) else []) for p in WITH_BLOCKS]


def test_the_pages_hold_command_blocks_to_run():
    assert {'handover', 'real-cells', 'ros-interface', 'urdf'} <= {p.stem for p in WITH_BLOCKS}


def test_the_point_and_distance_models_ship_as_the_demo_measures():
    """config/rv3aj_paper_{point,distance}.yaml: what rvcal demo --measure runs."""
    import numpy as np

    from rvcal_ros.cli.demo import instrument_variant
    from rvcal_ros.model import load_model
    paper = load_model(REPO / 'config' / 'rv3aj_paper.yaml')
    for kind in ('point', 'distance'):
        shipped = load_model(REPO / 'config' / f'rv3aj_paper_{kind}.yaml')
        demo = instrument_variant(paper, kind)
        assert shipped.free == demo.free, kind
        assert shipped.layout.names == demo.layout.names, kind
        assert np.allclose(shipped.vector, demo.vector), kind
        assert shipped.measurement == demo.measurement, kind


@pytest.mark.parametrize('page', PARAMS)
def test_the_command_blocks_of_the_page_run_in_order(page, examples, tmp_path):
    run = _runnable(page)
    home = tmp_path / 'reader'
    shutil.copytree(examples, home)
    env = _env(tmp_path)
    lines = page.read_text(encoding='utf-8').splitlines()
    for line_no, commands in run:
        where = f'{page.name}:{line_no}'
        intro = '\n'.join(lines[max(line_no - 13, 0):line_no - 1])
        background = []
        try:
            for cmd in commands:
                node = NODES.match(cmd.split()[0])
                if cmd.endswith('&') or node:
                    log = open(tmp_path / f'bg_{len(background)}.log', 'wb')
                    proc = subprocess.Popen('exec ' + cmd.rstrip('&'), shell=True, cwd=str(home),
                                            env=env, stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True)
                    log.close()
                    background.append((cmd, proc, log.name))
                    continue
                assert not cmd.startswith('ros2 launch'), \
                    f'{where}: {cmd}: no ros2 launch here; mark the block docs-test: skip'
                p = subprocess.run(cmd, shell=True, cwd=str(home), env=env,
                                   capture_output=True, text=True, timeout=600)
                assert p.returncode == 0, \
                    f'{where}: {cmd}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}'
                for v in re.findall(r'^verdict \(([^)]*)\)', p.stdout + p.stderr, flags=re.M):
                    assert v == 'ok' or v in intro, f'{where}: {cmd}: verdict ({v}) unannounced'
            if background:
                with RosClient('docs_test') as c:
                    for cmd, proc, log in background:
                        name = cmd.split()[0].removeprefix('rvcal_')
                        up = c.spin_until(lambda: proc.poll() is not None or
                                          _on_graph(c, name), 30.0)
                        assert up and proc.poll() is None, \
                            f'{where}: {cmd} is not running\n{Path(log).read_text()[-2000:]}'
        finally:
            codes = []
            for cmd, proc, log in background:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)
                try:
                    codes.append((cmd, proc.wait(20), log))
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    codes.append((cmd, proc.wait(5), log))
        for cmd, code, log in codes:
            assert code == 0, f'{where}: {cmd} exited {code}\n{Path(log).read_text()[-2000:]}'
