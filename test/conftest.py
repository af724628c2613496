"""Shared fixtures: the example models, and DDS isolation for any test that uses ROS."""
import inspect
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
SIX = ROOT / 'config' / 'ur_like_6axis.yaml'
# the paper's own free set (eq. 5, Table 3): the shipped model leaves out pivot.y, which
# distances cannot tell from J1.theta_offset; tests of that null direction free it again
PAPER_FREE_11 = ['J1.theta_offset', 'J2.theta_offset', 'J3.theta_offset', 'J4.theta_offset',
                 'J2.a', 'J3.a', 'J4.a', 'tool.z', 'pivot.x', 'pivot.y', 'pivot.z']


def _worker_domain() -> None:
    """
    Give each pytest-xdist worker its own DDS domain: the run's base domain + its number.

    The base is RVCAL_TEST_DOMAIN_ID when set, else one derived from the pid of the
    pytest process that started the workers (the same for all of them), so ``-n 2`` on
    base 93 runs its workers in 93 and 94. ros_helpers reads RVCAL_TEST_DOMAIN_ID when a
    test module imports it, after this file. Without ``-n`` nothing changes here.
    """
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')      # gw0, gw1, ...
    if not worker or os.environ.get('RVCAL_TEST_WORKER') == worker:
        return                          # not a worker, or this file imported again
    base = int(os.environ.get('RVCAL_TEST_DOMAIN_ID', 10 + os.getppid() % 80))
    domain = base + int(worker.removeprefix('gw'))
    if not 0 <= domain <= 101:
        raise pytest.UsageError(f'xdist worker {worker}: DDS domain {domain} (base {base}) '
                                f'is outside 0..101; set a lower RVCAL_TEST_DOMAIN_ID')
    os.environ.update(RVCAL_TEST_DOMAIN_ID=str(domain), ROS_DOMAIN_ID=str(domain),
                      RVCAL_TEST_WORKER=worker)


# Every test process gets its own DDS domain and stays on loopback.
_worker_domain()
# the planner's reachable samples are cached on disk (rvcal_ros/planning/cache.py): the
# tests' own, never the user's ~/.cache (every test computes them at least once)
if 'RVCAL_CACHE_DIR' not in os.environ:
    import tempfile
    os.environ['RVCAL_CACHE_DIR'] = tempfile.mkdtemp(prefix='rvcal-test-cache-')
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# Tests that run ROS node processes and judge their streams in real time (rates, still
# windows, stamps, the demos) carry the ``live`` marker (pytest.ini): ``pytestmark =
# pytest.mark.live`` in their module, or on the test. With pytest-xdist and --dist
# loadgroup (as `make test` runs) a module's live tests all go to one xdist group, and a
# group runs on one worker, one test at a time, in collection order: a module's tests
# share its node processes (module fixtures) and some judge against its earlier
# captures, so they must never run on two rigs at once. The live modules are split
# between two groups (LIVE_GROUPS), each on its own worker in its own DDS domain, so
# that the ROS-free tests and the two halves of the live ones end at about the same
# time on 2 cores; the demos, which drive the simulated arm in real time, are all in
# one group, so that two of them never run at once (two at once on 2 cores starved the
# 250 Hz simulated arm: 152 msg/s seen). A live module not listed goes to 'ros-b'.
# A test that starts nodes without the marker fails at collection.
LIVE_GROUPS = {
    'ros': ('test_demo', 'test_docs', 'test_live_pairing', 'test_instrument_contract',
            'test_replay', 'test_cups', 'test_launch', 'test_compensator',
            'test_urdf_cli', 'test_sim_arm'),
    'ros-b': ('test_recorder', 'test_live_instruments', 'test_calibrator',
              'test_live_register', 'test_live_parity', 'test_live_cli', 'test_remaps'),
}
DEFAULT_LIVE_GROUP = 'ros-b'                # the lighter one


def live_group(path: Path) -> str:
    """Return the xdist group of a module's live tests (its name in LIVE_GROUPS)."""
    for group, modules in LIVE_GROUPS.items():
        if path.stem in modules:
            return group
    return DEFAULT_LIVE_GROUP


STARTS_NODES = re.compile(
    r"\bstart_node\(|\bRosClient\(|\brclpy\.init\(|^\s*import rclpy\s*$"
    r"|^\s*from rclpy\.(node|context|executors) import"
    r"|['\"]rvcal_ros\.nodes\.\w+['\"]|-m rvcal_ros\.nodes\.", re.M)


def starts_nodes(source: str) -> bool:
    """Tell whether test code starts ROS nodes or a client (ros_helpers, rclpy, node -m)."""
    return bool(STARTS_NODES.search(source))


def _source(obj) -> str:
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ''


def unmarked_live(items) -> list:
    """
    Return 'module::test' of the tests that start nodes without the ``live`` marker.

    A test whose own code starts nodes needs the marker; so does a module whose helpers
    do (outside any test), unless one of its tests carries it (it marks the ones that
    use them, per test or module).
    """
    bad, modules, tests = [], {}, {}
    for item in items:
        path, fn = getattr(item, 'path', None), getattr(item, 'function', None)
        if path is None or path.suffix != '.py' or fn is None:
            continue
        live = item.get_closest_marker('live') is not None
        modules[path] = modules.get(path, False) or live
        # one parametrised test: marked for the parameters that start nodes (test_docs)
        key = (path, fn.__qualname__)
        tests[key] = (tests.get(key, (False,))[0] or live, fn, item.name)
    for (path, _), (live, fn, name) in tests.items():
        if not live and starts_nodes(_source(fn)):
            bad.append(f'{path.name}::{name.split("[")[0]}')
    for path, live in modules.items():
        if not live and starts_nodes(path.read_text()):
            bad.append(f'{path.name} (its helpers)')
    return sorted(set(bad))


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """
    Put each module's ``live`` tests in its xdist group (one worker); refuse unmarked ones.

    First: xdist's own hook reads the group marks into the node ids, and when this file
    is registered before xdist's worker plugin (as the initial conftest of ``testpaths``)
    it would run after it, and the live tests went to both workers at once.
    """
    bad = unmarked_live(items)
    if bad:
        raise pytest.UsageError(
            'these tests start ROS nodes without the live marker (add `pytestmark = '
            'pytest.mark.live` to the module, see docs/testing.md): ' + ', '.join(bad))
    for item in items:
        if item.get_closest_marker('live') is not None:
            item.add_marker(pytest.mark.xdist_group(live_group(item.path)))


@pytest.fixture(scope='session')
def paper_model():
    from rvcal_ros.model import load_model
    return load_model(PAPER)


@pytest.fixture(scope='session')
def paper11_model():
    """Return the paper's robot with the paper's own 11 free parameters (pivot.y too)."""
    from rvcal_ros.model import load_model
    m = load_model(PAPER)
    m.free = list(PAPER_FREE_11)
    return m


@pytest.fixture(scope='session')
def six_model():
    from rvcal_ros.model import load_model
    return load_model(SIX)
