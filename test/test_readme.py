"""
The README's offline commands, run in the order given in a fresh folder, as a new user would.

Every fenced block that follows a ``<!-- readme-test: offline -->`` line is run line by
line (a trailing backslash continues a line, comments are dropped) with the shell, in a
temporary folder that holds a copy of ``config/`` as a clone would, and with the venv's
``rvcal`` first on PATH. Each command must exit 0, write only under ``work/``, and the
files the README names must be there afterwards. A calibration whose verdict is not
``ok`` (``NOT MET``, ``NOT PROVEN``) is one the text before its block announces.
"""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from ros_helpers import REPO, ros_env

MARK = '<!-- readme-test: offline -->'


def readme_commands(text: str) -> list[str]:
    """Return the commands of the marked blocks, in order, continuations joined."""
    blocks = re.findall(re.escape(MARK) + r'\s*```[a-z]*\n(.*?)```', text, flags=re.S)
    assert blocks, f'no block marked {MARK} in the README'
    return [' '.join(c.split()) for block in blocks for c in shell_commands(block.splitlines())]


def shell_commands(lines: list[str]) -> list[str]:
    """Return the commands of a block's lines: comments dropped, continuations joined."""
    commands, line = [], ''
    for raw in lines:
        part = raw.split('#', 1)[0].rstrip() if not raw.lstrip().startswith('#') else ''
        if part.endswith('\\'):
            line += part[:-1] + ' '
            continue
        line += part
        if line.strip():
            commands.append(line)
        line = ''
    if line.strip():
        commands.append(line)
    return commands


def readme_intros(text: str) -> list[str]:
    """Return, per marked block, the text between the block before it and its mark."""
    parts = text.split(MARK)
    return [re.split(r'```\s*\n', before)[-1] for before in parts[:-1]]


def verdicts(output: str) -> list[str]:
    return re.findall(r'^verdict \(([^)]*)\)', output, flags=re.M)


def test_the_marked_blocks_are_found_and_joined():
    text = (f'x\n{MARK}\n```sh\nrvcal a --b \\\n    c   # note\n# only a comment\n'
            f'rvcal d\n```\n```sh\nnot marked\n```\n{MARK}\n```\nrvcal e\n```\n')
    assert readme_commands(text) == ['rvcal a --b c', 'rvcal d', 'rvcal e']


def test_the_readme_offline_commands_run_in_order_in_a_fresh_folder(tmp_path):
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    commands = readme_commands(readme)
    assert commands[0] == 'mkdir -p work' and len(commands) > 10
    home = tmp_path / 'clone'
    shutil.copytree(REPO / 'config', home / 'config')
    env = ros_env(tmp_path)
    env['PATH'] = str(Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    outputs = {}
    for cmd in commands:
        p = subprocess.run(cmd, shell=True, cwd=str(home), env=env, capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, f'{cmd}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}'
        outputs[cmd] = p.stdout + p.stderr
    # only work/ is new next to the copy of config/: nothing lands in the root
    assert sorted(x.name for x in home.iterdir()) == ['config', 'work']
    work = home / 'work'
    for name in ('session', 'truth.yaml', 'result.yaml', 'residuals.png', 'report.png',
                 'rv3aj_calibrated.urdf', 'best.yaml', 'poses.yaml', 'cells.yaml',
                 'cells_result.yaml', 'ur5.yaml', 'ur5_result.yaml', 'ur5_calibrated.urdf'):
        assert (work / name).exists(), name
    # a verdict that is not ok is one the README says beforehand
    blocks = re.findall(re.escape(MARK) + r'\s*```[a-z]*\n(.*?)```', readme, flags=re.S)
    for intro, block in zip(readme_intros(readme), blocks):
        said = [v for cmd in readme_commands(f'{MARK}\n```\n{block}```\n')
                for v in verdicts(outputs[cmd])]
        for v in said:
            assert v == 'ok' or v in intro, f'verdict ({v}) not announced before:\n{block}'
    repair = next(out for cmd, out in outputs.items() if cmd.startswith('rvcal repair'))
    assert 'complete, nothing to repair' in repair
    assert not list((work / 'session').glob('*.bak'))
    calibrated = next(out for cmd, out in outputs.items()
                      if cmd.startswith('rvcal calibrate work/session') and '--true-model' in cmd)
    assert calibrated.startswith('residual RMS') or '\nresidual RMS' in calibrated
    assert re.search(r'parameter\s+nominal\s+calibrated\s+change\s+std\s+true\s+error',
                     calibrated)
