"""Shared test setup: DDS stays on loopback and every test gets a ROS_DOMAIN_ID of its own."""

import itertools
import os
import random

import pytest

# Set before any rclpy context exists; nodes themselves never hard-code discovery settings.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')

# Domains 1..200 keep Fast DDS ports below 65535. A random start per pytest run keeps two runs
# on one machine apart (most of the time); within a run, consecutive tests never share one.
_DOMAIN_IDS = itertools.count(random.SystemRandom().randrange(200))


@pytest.fixture
def ros_domain_id(monkeypatch):
    """Give the test its own ROS_DOMAIN_ID (1..200, distinct per test in this run)."""
    domain = 1 + next(_DOMAIN_IDS) % 200
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


@pytest.fixture(scope='session')
def kin():
    """Baxter's left arm kinematics, shared by the whole session (it is immutable)."""
    from coadapt_ros.kinematics import ArmKinematics
    return ArmKinematics.baxter_left()
