"""Shared fixtures: the example models, and DDS isolation for any test that uses ROS."""
import os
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
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# The modules whose tests run ROS node processes and judge their streams in real time
# (rates, still windows, stamps, the demos). With pytest-xdist and --dist loadgroup (as
# `make test` runs) they all go to one worker and run one at a time, as without -n, while
# the other worker takes the ROS-free tests: two of them at once on 2 cores starved the
# 250 Hz simulated arm (152 msg/s seen) and a calibrator's burst of captures.
LIVE_MODULES = {
    'test_calibrator', 'test_compensator', 'test_cups', 'test_demo', 'test_launch',
    'test_live_cli', 'test_live_instruments', 'test_live_pairing', 'test_live_parity',
    'test_recorder', 'test_replay', 'test_sim_arm', 'test_urdf_cli',
}


def pytest_collection_modifyitems(config, items):
    """Put the live ROS tests in one xdist group (one worker; no effect without -n)."""
    for item in items:
        if item.path.stem in LIVE_MODULES:
            item.add_marker(pytest.mark.xdist_group('ros'))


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
