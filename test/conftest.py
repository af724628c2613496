"""Shared fixtures: the example models, and DDS isolation for any test that uses ROS."""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
SIX = ROOT / 'config' / 'ur_like_6axis.yaml'

# Every test process gets its own DDS domain and stays on loopback.
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


@pytest.fixture(scope='session')
def paper_model():
    from rvcal_ros.model import load_model
    return load_model(PAPER)


@pytest.fixture(scope='session')
def six_model():
    from rvcal_ros.model import load_model
    return load_model(SIX)
