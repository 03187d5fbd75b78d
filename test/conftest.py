"""Shared test setup: DDS stays on loopback and every test gets a ROS_DOMAIN_ID of its own."""

import itertools
import os
import random

import pytest

# Set before any rclpy context exists; nodes themselves never hard-code discovery settings.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')
# The test process's own writers heartbeat every 20 ms, not every 3 s: see the profile. (A
# profile of the user's own is kept; node processes run without ours, see ros_utils.node_env.)
TEST_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                            'fastdds_test_writers.xml')
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', TEST_PROFILE)

# Domains 1..200 keep Fast DDS ports below 65535. A random start per pytest run keeps two runs
# on one machine apart (most of the time); within a run, consecutive tests never share one.
# COADAPT_TEST_DOMAINS=first-last confines a run to its own range, so suites run side by side
# on one machine never hear each other.


def _domain_range():
    text = os.environ.get('COADAPT_TEST_DOMAINS', '1-200')
    try:
        first, last = (int(part) for part in text.split('-'))
    except ValueError:
        raise ValueError(f'COADAPT_TEST_DOMAINS must look like 1-200, got {text!r}') from None
    if not 1 <= first <= last <= 200:
        raise ValueError(f'COADAPT_TEST_DOMAINS must lie within 1-200, got {text!r}')
    return first, last


_FIRST_DOMAIN, _LAST_DOMAIN = _domain_range()
_N_DOMAINS = _LAST_DOMAIN - _FIRST_DOMAIN + 1
_DOMAIN_IDS = itertools.count(random.SystemRandom().randrange(_N_DOMAINS))


@pytest.fixture
def ros_domain_id(monkeypatch):
    """Give the test its own ROS_DOMAIN_ID (distinct per test in this run, within the range)."""
    domain = _FIRST_DOMAIN + next(_DOMAIN_IDS) % _N_DOMAINS
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


@pytest.fixture(scope='session')
def kin():
    """Baxter's left arm kinematics, shared by the whole session (it is immutable)."""
    from coadapt_ros.kinematics import ArmKinematics
    return ArmKinematics.baxter_left()


@pytest.fixture
def ros(ros_domain_id):
    """Give the test a private rclpy context and executor on its own domain."""
    from ros_utils import RosHarness  # imports rclpy: only for the tests that use it
    with RosHarness() as harness:
        yield harness


@pytest.fixture(scope='module')
def demos(tmp_path_factory):
    """Folder of synthetic CSV demonstrations."""
    from node_fixtures import write_demos
    return write_demos(tmp_path_factory.mktemp('demos'))
