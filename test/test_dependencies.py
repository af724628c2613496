"""
Every run-time import of the package is declared: package.xml for rosdep, setup.py for pip.

The imports are read from the source (every ``import``, also inside functions, of
``rvcal_ros/`` and ``launch/``); the standard library is left out. A rosdep install
(``rosdep install --from-paths src``) installs package.xml's ``exec_depend``/``depend``
keys only, so a run-time import declared as ``test_depend`` alone dies at run time (scipy
did, on the first ``frame: auto`` calibration).
"""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [ROOT / 'rvcal_ros', ROOT / 'launch']
# top-level module -> (rosdep key, pip distribution; None: a ROS package, not pip-declared)
DEPENDENCIES = {
    'numpy': ('python3-numpy', 'numpy'),
    'scipy': ('python3-scipy', 'scipy'),
    'yaml': ('python3-yaml', 'pyyaml'),
    'matplotlib': ('python3-matplotlib', 'matplotlib'),
    'lxml': ('python3-lxml', 'lxml'),
    'zstandard': ('python3-zstandard', 'zstandard'),
    'lz4': ('python3-lz4', 'lz4'),
    'urdf_parser_py': ('urdfdom_py', 'urdfdom-py'),
    # pip only (no rosdep key): package.xml says so in a comment
    'mcap': (None, 'mcap'),
    'pytransform3d': (None, 'pytransform3d'),
    'rclpy': ('rclpy', None),
    'ament_index_python': ('ament_index_python', None),
    'builtin_interfaces': ('builtin_interfaces', None),
    'rcl_interfaces': ('rcl_interfaces', None),
    'sensor_msgs': ('sensor_msgs', None),
    'std_msgs': ('std_msgs', None),
    'std_srvs': ('std_srvs', None),
    'geometry_msgs': ('geometry_msgs', None),
    'diagnostic_msgs': ('diagnostic_msgs', None),
    'visualization_msgs': ('visualization_msgs', None),
    'trajectory_msgs': ('trajectory_msgs', None),
    'launch': ('launch', None),
    'launch_ros': ('launch_ros', None),
}


def imported_modules() -> dict[str, str]:
    """Return {top-level module: the first file importing it} of the package's sources."""
    found: dict[str, str] = {}
    for src in SOURCES:
        for path in sorted(src.rglob('*.py')):
            tree = ast.parse(path.read_text(encoding='utf-8'))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split('.')[0]
                    if top not in sys.stdlib_module_names and top != 'rvcal_ros':
                        found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def run_time_keys() -> set[str]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {e.text.strip() for e in root if e.tag in ('exec_depend', 'depend')}


def install_requires() -> set[str]:
    text = (ROOT / 'setup.py').read_text(encoding='utf-8')
    block = re.search(r'install_requires=\[(.*?)\]', text, re.S).group(1)
    return {re.split(r'[<>=!~ ]', s)[0].lower()
            for s in re.findall(r"'([^']+)'", block)}


def test_every_import_is_known_here():
    unknown = {m: f for m, f in imported_modules().items() if m not in DEPENDENCIES}
    assert not unknown, (f'imports without a declared dependency: {unknown} (declare them '
                         'in package.xml and setup.py, and add them to DEPENDENCIES)')


def test_every_run_time_import_is_a_rosdep_exec_depend():
    keys = run_time_keys()
    pip_only = (ROOT / 'package.xml').read_text(encoding='utf-8')
    missing = {}
    for module, where in imported_modules().items():
        key, dist = DEPENDENCIES.get(module, (module, None))
        if key is None:
            assert re.search(rf'pip only[^>]*{re.escape(dist)}', pip_only, re.S), \
                f'{module} ({where}): package.xml should name it as pip only'
        elif key not in keys:
            missing[module] = (key, where)
    assert not missing, f'run-time imports not declared exec_depend in package.xml: {missing}'


def test_every_pip_run_time_import_is_in_install_requires():
    declared = install_requires()
    missing = {m: (DEPENDENCIES[m][1], f) for m, f in imported_modules().items()
               if m in DEPENDENCIES and DEPENDENCIES[m][1] is not None
               and DEPENDENCIES[m][1].lower() not in declared}
    assert not missing, f'run-time imports missing from setup.py install_requires: {missing}'


def test_pip_dependencies_are_pinned_for_the_venv():
    pinned = {re.split(r'[<>=!~ \[]', line)[0].lower().replace('_', '-')
              for line in (ROOT / 'constraints.txt').read_text().splitlines()
              if line and not line.startswith('#')}
    for dist in install_requires() - {'setuptools'}:
        assert dist.replace('_', '-') in pinned, f'{dist} is not pinned in constraints.txt'
